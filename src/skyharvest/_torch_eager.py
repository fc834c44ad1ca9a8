"""torch.optim without importing torch._dynamo (the compiler): 1-2.5 s saved in every process that trains.

torch 2.x marks the optimizers' methods "not to be compiled" (``torch._disable_dynamo``), and that marker
imports the whole compiler stack on its first call, even in eager mode where it does nothing: the first
``Adam`` or ``LBFGS`` of a process costs more than importing torch itself. We never compile, so
``eager_optimizers()`` gives each marked function its own marker result (the marker's cache slot, so it
calls the function as it is), and ``step(optimizer, closure)`` calls a step with the grad mode its wrapper
would set, without the wrapper's compiler graph breaks (no-ops in eager mode). Same arithmetic, same
numbers (tests/test_torch_eager.py). Where torch's internals differ from those of the pinned version, or
the compiler is already loaded, both leave torch as it is.
"""

from __future__ import annotations

import sys

_done = False
_RAW: dict = {}  # an optimizer class's step function -> its raw step (``_raw_step``)


def _marked(f):
    """The function under a ``torch._disable_dynamo`` marker, or None."""
    inner = getattr(f, "__wrapped__", None)
    code = getattr(f, "__code__", None)
    if inner is None or code is None or "disable_fn" not in code.co_varnames:
        return None
    return inner


def eager_optimizers() -> None:
    """Pre-fill the compiler markers of torch.optim's optimizers (idempotent)."""
    global _done
    if _done or "torch._dynamo" in sys.modules:
        _done = True
        return
    from torch.optim.adam import adam
    from torch.optim.optimizer import Optimizer

    fns = [getattr(Optimizer, n) for n in ("add_param_group", "zero_grad", "state_dict", "load_state_dict")]
    fns.append(adam)
    for f in fns:
        inner = _marked(f)
        if inner is not None:
            inner.__dynamo_disable = inner
    _done = True


def _hooked(optimizer) -> bool:
    """Whether some step hook is registered (then the hook wrapper must run)."""
    from torch.optim import optimizer as module

    return bool(optimizer._optimizer_step_pre_hooks or optimizer._optimizer_step_post_hooks
                or module._global_optimizer_pre_hooks or module._global_optimizer_post_hooks)


def _raw_step(step_fn):
    """The step under the hook wrapper and the grad-mode wrapper with the graph breaks, or None; cached per
    step function (a class whose ``step`` is replaced, e.g. by a test's spy, is looked at again)."""
    if step_fn not in _RAW:
        fn, raw = step_fn, None
        while fn is not None and raw is None:
            code = getattr(fn, "__code__", None)
            if code is not None and "graph_break" in code.co_names:
                raw = getattr(fn, "__wrapped__", None)
            fn = getattr(fn, "__wrapped__", None)
        _RAW[step_fn] = raw
    return _RAW[step_fn]


def step(optimizer, closure=None):
    """``optimizer.step(closure)`` without the compiler's import (see the module docstring)."""
    eager_optimizers()
    raw = _raw_step(type(optimizer).step)
    if raw is None or "torch._dynamo" in sys.modules or _hooked(optimizer):
        return optimizer.step(closure) if closure is not None else optimizer.step()
    import torch

    prev = torch.is_grad_enabled()
    try:
        torch.set_grad_enabled(optimizer.defaults["differentiable"])
        return raw(optimizer, closure) if closure is not None else raw(optimizer)
    finally:
        torch.set_grad_enabled(prev)
