"""Checkpoint contents are untrusted input: the whole state is checked against the run it would resume
before anything is restored, so a refused checkpoint leaves the run as built and a crafted one can neither
crash the resume nor steer it silently.

Checked: every leaf (type, size within ``limits.MAX_ARRAY_ELEMENTS``, real numbers finite and within
``limits.MAX_ABS_STATE_VALUE``), then each part against the freshly built method: networks and optimiser
against its own (shapes, dtypes, settings), replay buffers (every stored observation a lattice state, every
transition one the safety controller allows), RNG states (a valid state of the same bit generator), counters
against the episodes done, plans as complete safe flights, the curve against the true value of its actions
(the greedy flight's and the flown one's), the measurement log against the scenario's map
(``MeasurementLog.check_fits``) and the learner's estimates inside the map. One ``SkyharvestError`` line names the file and the field path.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .. import limits, mdp
from ..errors import SkyharvestError
from .evaluate import FLOWN_KEYS
from .checkpoint_fields import (Bad, array, boolean, flight_plan, integer, keys, optional, real, rng_state,
                                short, strict_equal, tensor_like)

_ARRAY = "__ndarray__"
_TOP = {"format", "version", "method", "seed", "scenario", "config", "real_episodes", "done", "curve",
        "localization_error_m", "estimated_positions", "elapsed", "runner", "env_rng", "torch_rng"}
_DTYPES = {torch.bool, torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64, torch.float16,
           torch.float32, torch.float64}


def check_data(raw, path) -> None:
    """Every leaf of a loaded checkpoint (before numpy arrays are restored): plain types, bounded sizes and
    nesting, finite real numbers. Iterative, so a deeply nested crafted file cannot exhaust the stack."""
    stack = [(raw, "", 0)]
    try:
        while stack:
            x, where, depth = stack.pop()
            if depth > limits.MAX_NESTING:
                raise Bad(where[:60] + "...", f"nested deeper than {limits.MAX_NESTING} levels")
            if isinstance(x, dict):
                if set(x) == {_ARRAY}:
                    stack.append((x[_ARRAY], where, depth + 1))
                    continue
                for k, v in x.items():
                    if isinstance(k, bool) or not isinstance(k, (str, int)):
                        raise Bad(where, f"key {short(k)} is not a name")
                    stack.append((v, f"{where}.{k}" if where else str(k), depth + 1))
            elif isinstance(x, (list, tuple)):
                stack.extend((v, f"{where}[{i}]", depth + 1) for i, v in enumerate(x))
            elif isinstance(x, torch.Tensor):
                _tensor_leaf(x, where)
            elif isinstance(x, float):
                real(x, where)
            elif not (x is None or isinstance(x, (str, int, bool))):
                raise Bad(where, f"a {type(x).__name__}, not data")
    except Bad as bad:
        raise SkyharvestError(f"{path}: {bad}") from None


def _tensor_leaf(t: torch.Tensor, where: str) -> None:
    if t.layout != torch.strided or t.is_quantized or t.dtype not in _DTYPES or t.device.type != "cpu":
        raise Bad(where, f"a tensor of an unsupported kind ({t.dtype}, {t.layout})")
    if t.numel() > limits.MAX_ARRAY_ELEMENTS:
        raise Bad(where, f"{t.numel()} elements, over the limit of {limits.MAX_ARRAY_ELEMENTS}")
    if t.dtype.is_floating_point and t.numel():
        bad = ~(t.abs() <= limits.MAX_ABS_STATE_VALUE)  # NaN compares False
        if bool(bad.any()):
            v = float(t.reshape(-1)[int(bad.reshape(-1).nonzero()[0, 0])])
            raise Bad(where, f"value {v:g} is not a finite number within +-{limits.MAX_ABS_STATE_VALUE:g}")


def check_state(state: dict, path, runner, ctx, total: int) -> None:
    """Refuse, in one line naming ``path`` and the field, a state this run could not have written."""
    try:
        _check(state, runner, ctx, total)
    except Bad as bad:
        raise SkyharvestError(f"{path}: {bad}") from None


def _check(state: dict, runner, ctx, total: int) -> None:
    keys(state, "", _TOP)
    done = state["done"]
    if isinstance(done, int) and not isinstance(done, bool) and done > total:
        raise Bad("done", f"the checkpoint already has {done} real episodes (> {total})")
    done = integer(done, "done", 1, total)  # a checkpoint is written after a real episode
    integer(state["real_episodes"], "real_episodes", done, limits.MAX_ITERATIONS)
    real(state["elapsed"], "elapsed", 0.0)
    _check_curve(state["curve"], done, ctx, _curve_fields(runner, state["curve"]))
    rng_state(state["env_rng"], "env_rng", ctx.real_env.np_random.bit_generator)
    _check_torch_rng(state["torch_rng"])
    learner = _check_runner(state["runner"], runner, ctx, done)
    _check_estimates(state, runner, ctx, learner)


def _check_torch_rng(v) -> None:
    ref = torch.get_rng_state()
    tensor_like(v, "torch_rng", ref)
    try:
        torch.Generator().set_state(v)  # a scratch generator: the run's own is untouched
    except (RuntimeError, ValueError, TypeError) as exc:
        raise Bad("torch_rng", f"not a valid generator state ({type(exc).__name__})") from None


# ---- the curve --------------------------------------------------------------------------------------------
_BASE = {"real_episodes", "score", "expected_data", "actions", "localization_error_m", *FLOWN_KEYS}


def _curve_fields(runner, curve) -> set:
    """The fields of the method's curve rows: the base ones and its ``episode_info``."""
    from .algorithm1 import ModelAidedDQN
    from .dqn_method import DQNMethod
    from .planning import ModelAidedPlanning

    if isinstance(runner, ModelAidedDQN):
        return _BASE | {"explored", "sim_episodes", "sim_gap", "sim_converged", "uncertainty_m", "radius90_m"}
    if isinstance(runner, ModelAidedPlanning):
        return _BASE | {"explored", "uncertainty_m", "radius90_m"}
    if isinstance(runner, DQNMethod):
        return _BASE
    first = curve[0] if isinstance(curve, list) and curve and isinstance(curve[0], dict) else {}
    return _BASE | set(first)  # a method registered elsewhere: its rows agree with each other


def _check_curve(curve, done: int, ctx, fields: set) -> None:
    if not isinstance(curve, list):
        raise Bad("curve", f"a {type(curve).__name__}, not a list")
    if len(curve) != done:
        raise Bad("curve", f"{len(curve)} rows for done = {done} real episodes (one row per episode)")
    n_unknown, far = int((~ctx.world.known).sum()), 2.0 * math.hypot(*ctx.scenario.city.size)
    m = ctx.cfg.model
    for i, c in enumerate(curve):
        w = f"curve[{i}]"
        keys(c, w, fields)
        integer(c["real_episodes"], f"{w}.real_episodes", i + 1, i + 1)
        _check_flight(c, w, ctx, "")  # the greedy flight after the episode
        _check_flight(c, w, ctx, "flown_")  # the flight the episode flew
        optional(_distances, c["localization_error_m"], f"{w}.localization_error_m", n_unknown, far, False)
        for k in ("uncertainty_m", "radius90_m"):
            if k in c:
                optional(_distances, c[k], f"{w}.{k}", n_unknown, far, True)
        for k in ("explored", "sim_converged"):
            if k in c:
                boolean(c[k], f"{w}.{k}")
        if "sim_episodes" in c:
            integer(c["sim_episodes"], f"{w}.sim_episodes", 0, max(m.sim_episodes, m.sim_max_episodes))
        if "sim_gap" in c:
            gap = real(c["sim_gap"], f"{w}.sim_gap", 0.0, 1.0)
            if "sim_converged" in c and c["sim_converged"] != (gap <= m.sim_tolerance):
                raise Bad(f"{w}.sim_converged", f"{c['sim_converged']} contradicts sim_gap {gap:g}")


def _check_flight(c: dict, w: str, ctx, prefix: str) -> None:
    """``{prefix}actions`` a complete safe flight, ``{prefix}expected_data`` and ``{prefix}score`` its true value."""
    from ..planner import fly

    actions = flight_plan(c[f"{prefix}actions"], f"{w}.{prefix}actions", ctx)
    value = fly(ctx.world, actions, ctx.safety).expected_data
    data = real(c[f"{prefix}expected_data"], f"{w}.{prefix}expected_data", 0.0)
    if not math.isclose(data, value, rel_tol=1e-9, abs_tol=1e-12):
        raise Bad(f"{w}.{prefix}expected_data", f"{data:g} is not the value of its actions ({value:g})")
    score = real(c[f"{prefix}score"], f"{w}.{prefix}score", 0.0)
    if not math.isclose(score, value / ctx.optimum, rel_tol=1e-9, abs_tol=1e-12):
        raise Bad(f"{w}.{prefix}score", f"{score:g} is not {prefix}expected_data / optimum ({value / ctx.optimum:g})")


def _distances(v, where: str, n: int, far: float, none_ok: bool) -> list:
    if not isinstance(v, list) or len(v) != n:
        raise Bad(where, f"{short(v)} is not a list of {n} distances (one per unknown node)")
    for i, x in enumerate(v):
        if not (none_ok and x is None):
            real(x, f"{where}[{i}]", 0.0, far)
    return v


# ---- the method's state --------------------------------------------------------------------------------
def _check_runner(d, runner, ctx, done: int):
    """The method's part; returns a scratch learner holding the checked learner state (None: no world)."""
    from .algorithm1 import ModelAidedDQN
    from .dqn_method import DQNMethod
    from .planning import ModelAidedPlanning

    keys(d, "runner", set(runner.state_dict()))
    if isinstance(runner, DQNMethod):
        _check_agent(d["agent"], "runner.agent", runner.agent)
        _check_buffer(d["real_buffer"], "runner.real_buffer", runner.real_buffer, ctx)
        if isinstance(runner, ModelAidedDQN):
            m = ctx.cfg.model
            phases = done + (runner.world_model.prior_digest is not None)
            integer(d["t"], "runner.t", done, done + phases * max(m.sim_episodes, m.sim_max_episodes))
            _check_buffer(d["sim_buffer"], "runner.sim_buffer", runner.sim_buffer, ctx)
            rng_state(d["sim_rng"], "runner.sim_rng", runner.sim_rng.bit_generator)
        else:
            integer(d["t"], "runner.t", done, done)  # one tick per real episode
    if isinstance(runner, ModelAidedPlanning):
        flight_plan(d["plan"], "runner.plan", ctx)
        rng_state(d["rng"], "runner.rng", runner.rng.bit_generator)
    if hasattr(runner, "world_model"):
        from .checkpoint_world import check_world_model

        return check_world_model(d, runner.world_model, ctx, done)
    return None


def _check_agent(a, where: str, agent) -> None:
    keys(a, where, {"q", "q_target", "optimizer", "rng", "gradient_steps"})
    for net in ("q", "q_target"):
        ref = getattr(agent, net).state_dict()
        keys(a[net], f"{where}.{net}", set(ref))
        for k, t in ref.items():
            tensor_like(a[net][k], f"{where}.{net}.{k}", t)
    steps = integer(a["gradient_steps"], f"{where}.gradient_steps", 0, 2**63 - 1)
    _check_adam(a["optimizer"], f"{where}.optimizer", agent.optimizer, steps)
    rng_state(a["rng"], f"{where}.rng", agent.rng.bit_generator)


def _check_adam(v, where: str, opt: torch.optim.Optimizer, steps: int) -> None:
    ref = opt.state_dict()
    keys(v, where, {"state", "param_groups"})
    strict_equal(v["param_groups"], ref["param_groups"], f"{where}.param_groups")  # lr, betas, ...: the settings
    params = [p for g in opt.param_groups for p in g["params"]]
    st, w = v["state"], f"{where}.state"
    if not isinstance(st, dict):
        raise Bad(w, f"a {type(st).__name__}, not a table")
    if steps == 0:
        if st:
            raise Bad(w, "holds moments, but gradient_steps is 0")
        return
    keys(st, w, set(range(len(params))))
    amsgrad = bool(opt.param_groups[0].get("amsgrad"))
    top = 0
    for i, p in enumerate(params):
        s = st[i]
        keys(s, f"{w}.{i}", {"step", "exp_avg", "exp_avg_sq"} | ({"max_exp_avg_sq"} if amsgrad else set()))
        step = s["step"]
        if not isinstance(step, torch.Tensor) or step.shape != () or not step.dtype.is_floating_point:
            raise Bad(f"{w}.{i}.step", f"{short(step)} is not a scalar float tensor")
        n = float(step)
        if not (0 <= n <= steps and n == int(n)):
            raise Bad(f"{w}.{i}.step", f"value {n:g} outside 0..{steps} (gradient_steps)")
        top = max(top, int(n))
        for k in sorted(set(s) - {"step"}):
            tensor_like(s[k], f"{w}.{i}.{k}", p.detach())
            if k != "exp_avg" and bool((s[k] < 0).any()):
                raise Bad(f"{w}.{i}.{k}", "a second moment below 0")
    if top != steps:
        raise Bad(w, f"steps reach {top}, but gradient_steps is {steps}")


def _check_buffer(v, where: str, buf, ctx) -> None:
    """A replay buffer: sizes within its capacity, and every transition one the true lattice and safety
    controller can produce (observations are states, actions 0..4, the next state where the action leads)."""
    keys(v, where, {"capacity", "pos", "size", "obs", "next_obs", "action", "reward", "terminal"})
    cap = integer(v["capacity"], f"{where}.capacity", buf.capacity, buf.capacity)
    n = integer(v["size"], f"{where}.size", 0, cap)
    integer(v["pos"], f"{where}.pos", *((n, n) if n < cap else (0, cap - 1)))
    dim = buf.obs.shape[1]
    obs = array(v["obs"], f"{where}.obs", np.float32, (n, dim), 0.0, 1.0)
    nxt = array(v["next_obs"], f"{where}.next_obs", np.float32, (n, dim), 0.0, 1.0)
    a = array(v["action"], f"{where}.action", np.int64, (n,), 0, mdp.N_ACTIONS - 1)
    array(v["reward"], f"{where}.reward", np.float32, (n,))
    term = array(v["terminal"], f"{where}.terminal", np.float32, (n,), 0.0, 1.0)
    if not n:
        return
    world, safety = ctx.world, ctx.safety
    p, b = _states(obs, f"{where}.obs", world, 1)
    p2, b2 = _states(nxt, f"{where}.next_obs", world, 0)
    a_exec = np.where(safety.safe[p, b, a], a, safety.fallback[p])
    want_p, want_b = mdp.step(world.lattice, p, b, a_exec)
    bad = (want_p != p2) | (want_b != b2) | (term != (b2 == 0))
    if bad.any():
        i = int(np.argmax(bad))
        raise Bad(where, f"transition {i} is not one the lattice and safety controller allow")


def _states(obs: np.ndarray, where: str, world, b_min: int):
    """Lattice index and half-unit battery of observations, refused unless each is exactly a state's."""
    lat, bh = world.lattice, world.battery_half
    ij = np.rint((obs[:, :2].astype(np.float64) * np.asarray(world.city.size) - np.asarray(lat.start))
                 / lat.step).astype(int)
    p = lat.index_ij(ij[:, 0], ij[:, 1])
    b = np.rint(obs[:, 2].astype(np.float64) * bh).astype(int)
    ok = (p >= 0) & (b >= b_min) & (b <= bh)
    if ok.all():
        ok = np.all(mdp.observation(mdp.position_obs(lat.positions, world.city.size), p, b, bh) == obs, axis=1)
    if not ok.all():
        i = int(np.argmin(ok))
        raise Bad(f"{where}[{i}]", f"{obs[i].tolist()} is not the observation of a lattice state")
    return p, b


def _check_estimates(state: dict, runner, ctx, learner) -> None:
    """The run's reported estimates and errors: the learner's (checked) ones, or None for a method without."""
    if learner is None:
        from .dqn_method import DQNMethod

        if isinstance(runner, DQNMethod):  # learns no world
            for k in ("localization_error_m", "estimated_positions"):
                if state[k] is not None:
                    raise Bad(k, f"{short(state[k])}, but the method estimates nothing")
            for i, c in enumerate(state["curve"]):
                if c["localization_error_m"] is not None:
                    raise Bad(f"curve[{i}].localization_error_m", "set, but the method estimates nothing")
        return
    est = learner.estimates
    strict_equal(state["estimated_positions"], [[float(x), float(y)] for x, y in est], "estimated_positions")
    unknown = ~ctx.world.known
    err = [float(x) for x in np.linalg.norm(est[unknown] - ctx.world.nodes_xy[unknown], axis=1)]
    last = state["curve"][-1]
    strict_equal(state["localization_error_m"], err, "localization_error_m")
    strict_equal(last["localization_error_m"], err, f"curve[{len(state['curve']) - 1}].localization_error_m")
    for k, want in (("uncertainty_m", learner.uncertainties), ("radius90_m", learner.radii90)):
        if k in last:
            strict_equal(last[k], want, f"curve[{len(state['curve']) - 1}].{k}")
