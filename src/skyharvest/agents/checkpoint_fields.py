"""The field checks of checkpoint validation (``checkpoint_check``): one value against its type and range,
each refusal a ``Bad(field path, what)`` that becomes one error line naming the file."""

from __future__ import annotations

import math

import numpy as np
import torch

from .. import limits, mdp


class Bad(Exception):
    """A refused field: ``where`` is its path in the checkpoint (``runner.real_buffer.action``)."""

    def __init__(self, where: str, what: str):
        super().__init__(f"{where}: {what}" if where else what)


def short(v) -> str:
    """A value as a short one-line text for a message."""
    text = f"a {type(v).__name__}" if isinstance(v, (dict, list, tuple, np.ndarray, torch.Tensor)) else repr(v)
    text = " ".join(text.split())
    return text if len(text) <= 40 else text[:37] + "..."


def keys(d, where: str, required: set, optional_keys: set = frozenset()) -> dict:
    if not isinstance(d, dict):
        raise Bad(where, f"{short(d)}, not a table")
    missing = sorted(map(str, required - set(d)))
    if missing:
        raise Bad(where, f"missing field {missing[0]!r}")
    extra = sorted(map(str, set(d) - required - set(optional_keys)))
    if extra:
        raise Bad(where, f"unknown field {extra[0]!r}")
    return d


def integer(v, where: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise Bad(where, f"{short(v)} is not an integer")
    if not lo <= v <= hi:
        raise Bad(where, f"value {short(v)} outside {lo}..{hi}")
    return v


def real(v, where: str, lo: float = -limits.MAX_ABS_STATE_VALUE, hi: float = limits.MAX_ABS_STATE_VALUE,
         *, above: bool = False) -> float:
    """A finite number in [lo, hi] (in (lo, hi] with ``above``); ints are accepted as numbers."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise Bad(where, f"{short(v)} is not a number")
    x = float(v) if abs(v) < 1e308 else math.inf  # a huge int is not a number of this run either
    if not math.isfinite(x):
        raise Bad(where, f"value {short(v)} is not a finite number")
    if not ((lo < x if above else lo <= x) and x <= hi):
        raise Bad(where, f"value {short(v)} outside {'(' if above else '['}{lo:g}, {hi:g}]")
    return x


def boolean(v, where: str) -> bool:
    if not isinstance(v, bool):
        raise Bad(where, f"{short(v)} is not true or false")
    return v


def optional(check, v, where: str, *args):
    return None if v is None else check(v, where, *args)


def array(v, where: str, dtype, shape: tuple, lo=None, hi=None) -> np.ndarray:
    """An array of ``dtype`` and ``shape`` (None: any length on that axis), values in [lo, hi]."""
    if not isinstance(v, np.ndarray):
        raise Bad(where, f"{short(v)}, not an array")
    if v.dtype != np.dtype(dtype):
        raise Bad(where, f"an array of {v.dtype}, expected {np.dtype(dtype)}")
    if v.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, v.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise Bad(where, f"shape {v.shape}, expected {want}")
    if v.size and (lo is not None or hi is not None):
        with np.errstate(invalid="ignore"):
            bad = ~((v >= (-np.inf if lo is None else lo)) & (v <= (np.inf if hi is None else hi)))
        if bad.any():
            x = v.reshape(-1)[int(np.argmax(bad.reshape(-1)))]
            raise Bad(where, f"value {x.item()!r} outside {lo:g}..{hi:g}" if v.dtype.kind in "iu"
                      else f"value {x.item():g} outside [{lo:g}, {hi:g}]")
    return v


def tensor_like(v, where: str, ref: torch.Tensor) -> torch.Tensor:
    """A tensor of ``ref``'s dtype and shape."""
    if not isinstance(v, torch.Tensor):
        raise Bad(where, f"{short(v)}, not a tensor")
    if v.dtype != ref.dtype or v.shape != ref.shape:
        raise Bad(where, f"a {v.dtype} tensor of shape {tuple(v.shape)}, expected {ref.dtype} {tuple(ref.shape)}")
    return v


def strict_equal(v, want, where: str) -> None:
    """``v`` equals ``want`` with the same types all the way down (1 is not 1.0, a list not a tuple)."""
    if type(v) is not type(want):
        raise Bad(where, f"{short(v)}, expected {short(want)}")
    if isinstance(want, dict):
        keys(v, where, set(want))
        for k in want:
            strict_equal(v[k], want[k], f"{where}.{k}")
    elif isinstance(want, (list, tuple)):
        if len(v) != len(want):
            raise Bad(where, f"{len(v)} entries, expected {len(want)}")
        for i, (x, y) in enumerate(zip(v, want)):
            strict_equal(x, y, f"{where}[{i}]")
    elif v != want:
        raise Bad(where, f"{short(v)}, expected {short(want)}")


def rng_state(v, where: str, live) -> dict:
    """A numpy ``bit_generator.state`` of the same bit generator as ``live``, tried on a scratch one."""
    name = type(live).__name__
    keys(v, where, set(live.state))
    if v["bit_generator"] != name:
        raise Bad(f"{where}.bit_generator", f"{short(v['bit_generator'])}, expected {name!r}")
    if name == "PCG64":
        keys(v["state"], f"{where}.state", {"state", "inc"})
        for k in ("state", "inc"):
            integer(v["state"][k], f"{where}.state.{k}", 0, 2**128 - 1)
        integer(v["has_uint32"], f"{where}.has_uint32", 0, 1)
        integer(v["uinteger"], f"{where}.uinteger", 0, 2**32 - 1)
    scratch = type(live)()
    try:
        scratch.state = v
    except (TypeError, ValueError, OverflowError, KeyError) as exc:
        raise Bad(where, f"not a valid {name} state ({type(exc).__name__})") from None
    if scratch.state != v:
        raise Bad(where, f"not a valid {name} state")
    return v


def flight_plan(v, where: str, ctx) -> list[int]:
    """Actions 0..4 that fly one whole episode in the true world and that the safety controller never
    overrides: a stored DP plan, or the executed actions of a curve entry."""
    from ..planner import fly

    if not isinstance(v, list) or len(v) > ctx.world.battery_half:
        raise Bad(where, f"{short(v)} is not a list of at most {ctx.world.battery_half} actions")
    for i, a in enumerate(v):
        integer(a, f"{where}[{i}]", 0, mdp.N_ACTIONS - 1)
    try:
        flight = fly(ctx.world, v, ctx.safety)
    except ValueError as exc:
        raise Bad(where, f"not a whole flight ({exc})") from None
    if flight.executed != v:
        i = next(i for i, (a, b) in enumerate(zip(v, flight.executed)) if a != b)
        raise Bad(f"{where}[{i}]", f"action {v[i]} is overridden by the safety controller")
    return v
