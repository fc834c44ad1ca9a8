"""Checkpoint validation of the learned-world part of a model-aided method (``checkpoint_check``): the
measurement log (on the scenario's map, the prior campaign first, one flight per real episode), the learner
(settings as configured, estimates and posteriors inside the map, proper correction priors) and the next
exploring flight. The learner state is tried on a scratch learner, so the run's own is restored only once
the whole checkpoint has passed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import limits
from ..errors import SkyharvestError
from .checkpoint_fields import Bad, array, flight_plan, integer, keys, optional, real, rng_state, short, strict_equal

_LEARNER = {"seed", "updates", "labelled", "channel", "correction", "estimates"}
_CHANNEL = {"config", "net", "feature_mean", "feature_scale", "target_mean", "target_scale", "sigma_los",
            "sigma_nlos", "info"}
_ESTIMATE = {"node", "position", "objective", "measurements", "uncertainty_m", "radius90_m", "tempering",
             "posterior"}


def check_world_model(d: dict, wm, ctx, done: int):
    """Check the world model's fields of a runner state; returns a scratch learner holding its learner state."""
    if d["prior_digest"] != wm.prior_digest:
        raise Bad("runner.prior_digest", "the checkpoint was made with another `measurements` campaign (or "
                  "without one); resume with the same campaign, or use another `out`")
    integer(d["flight_offset"], "runner.flight_offset", wm.flight_offset, wm.flight_offset)
    log = _check_log(d["log"], wm, ctx, done)
    learner = _check_learner(d["learner"], wm, ctx, done, log.counts_per_node())
    m = ctx.cfg.model
    explore = m.exploration == "thompson" and learner.uncertain(m.explore_uncertainty_m, m.explore_channel_db)
    if d["explore_plan"] is None and explore:
        raise Bad("runner.explore_plan", "missing, but the learned world is uncertain (an exploring flight is due)")
    if d["explore_plan"] is not None:
        if not explore:
            raise Bad("runner.explore_plan", "a plan, but the learned world is certain (no exploring flight is due)")
        flight_plan(d["explore_plan"], "runner.explore_plan", ctx)
    rng_state(d["explore_rng"], "runner.explore_rng", wm.explore_rng.bit_generator)
    return learner


def _check_log(v, wm, ctx, done: int):
    from ..learn.log import MeasurementLog, scenario_fingerprint

    if not isinstance(v, dict):
        raise Bad("runner.log", f"{short(v)}, not a table")
    try:
        log = MeasurementLog.from_state_dict(v)
    except SkyharvestError as exc:
        raise Bad("runner.log", str(exc).removeprefix("measurement log state: ")) from None
    except (TypeError, ValueError, KeyError, OverflowError) as exc:
        raise Bad("runner.log", f"corrupt ({type(exc).__name__})") from None
    if log.fingerprint != scenario_fingerprint(ctx.scenario):
        raise Bad("runner.log.fingerprint", "the log was recorded in another scenario")
    try:
        log.check_fits(ctx.scenario, "runner.log")
    except SkyharvestError as exc:
        raise Bad("", str(exc)) from None
    n0 = 0
    if ctx.prior is not None:
        n0 = len(ctx.prior)
        if len(log) < n0 or any(not np.array_equal(a[:n0], b) for a, b in zip(log.arrays, ctx.prior.arrays)):
            raise Bad("runner.log", "does not start with the `measurements` campaign's rows")
    flights = np.unique(log.flight[n0:])
    want = np.arange(wm.flight_offset + 1, wm.flight_offset + done + 1)
    if not np.array_equal(flights, want):
        got = ", ".join(map(str, flights[:4].tolist())) + (", ..." if len(flights) > 4 else "")
        raise Bad("runner.log.flight", f"flight ids [{got}] are not those of real episodes 1..{done} "
                  f"({want[0]}..{want[-1]})")
    return log


def _check_learner(v, wm, ctx, done: int, counts: np.ndarray):
    from ..learn.learner import WorldLearner

    w = "runner.learner"
    keys(v, w, _LEARNER)
    integer(v["seed"], f"{w}.seed", wm.learner.seed, wm.learner.seed)
    want = done + (wm.prior_digest is not None)  # one update per real episode, one before them with a campaign
    integer(v["updates"], f"{w}.updates", want, want)
    unknown = [int(k) for k in np.flatnonzero(~ctx.scenario.known)]
    lab = v["labelled"]
    if not isinstance(lab, list) or len(set(map(repr, lab))) != len(lab):
        raise Bad(f"{w}.labelled", f"{short(lab)} is not a list of distinct unknown nodes")
    for i, k in enumerate(lab):
        integer(k, f"{w}.labelled[{i}]", 0, len(ctx.scenario.known) - 1)
        if k not in unknown:
            raise Bad(f"{w}.labelled[{i}]", f"node {k} is an anchor, not an unknown node")
    _check_channel(v["channel"], f"{w}.channel", wm)
    corr = optional(array, v["correction"], f"{w}.correction", np.float64, (2, 2, 2))
    if corr is not None:
        for z in range(2):
            c = corr[z]
            if not (np.abs(c - c.T).max() <= 1e-9 * np.abs(c).max() and np.linalg.eigvalsh(c).min() > 0):
                raise Bad(f"{w}.correction[{z}]", "not a symmetric positive-definite precision matrix")
    est = v["estimates"]
    if not isinstance(est, list) or len(est) != len(unknown):
        raise Bad(f"{w}.estimates", f"{short(est)} is not a list of {len(unknown)} estimates (one per unknown node)")
    size = np.asarray(ctx.scenario.city.size, dtype=float)
    far = 2.0 * math.hypot(*size)
    for i, (e, k) in enumerate(zip(est, unknown)):
        we = f"{w}.estimates[{i}]"
        keys(e, we, _ESTIMATE)
        integer(e["node"], f"{we}.node", k, k)
        _inside(array(e["position"], f"{we}.position", np.float64, (2,)).reshape(1, 2), f"{we}.position", size)
        real(e["objective"], f"{we}.objective")
        integer(e["measurements"], f"{we}.measurements", int(counts[k]), int(counts[k]))  # the node's rows
        real(e["tempering"], f"{we}.tempering", 1.0)  # T >= 1 (localize)
        post = _check_posterior(e["posterior"], f"{we}.posterior", size)
        # what the localizer derives from the posterior at the estimate (``localize.Localizer``)
        for name, value in (("uncertainty_m", lambda: post.rms_distance(e["position"])),
                            ("radius90_m", lambda: post.radius(e["position"], 0.9))):
            got, want = real(e[name], f"{we}.{name}", 0.0, far), value()
            if not math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-9):
                raise Bad(f"{we}.{name}", f"{got:g} is not the posterior's ({want:g})")
    scratch = WorldLearner(ctx.scenario, seed=wm.learner.seed, config=wm.learner.config)
    try:
        scratch.load_state_dict(v)
        scratch.estimates  # noqa: B018 - every unknown node has an estimate
    except Exception as exc:  # noqa: BLE001 - whatever the learner's own loader refuses is a corrupt field
        raise Bad(w, f"corrupt ({type(exc).__name__}: {' '.join(str(exc).split())[:100]})") from None
    return scratch


def _check_channel(v, w: str, wm) -> None:
    keys(v, w, _CHANNEL)
    strict_equal(v["config"], dataclasses.asdict(wm.learner.config.channel), f"{w}.config")
    if not isinstance(v["net"], dict) or not v["net"]:
        raise Bad(f"{w}.net", f"{short(v['net'])}, not a table of weights")
    for k, a in v["net"].items():
        if not isinstance(a, np.ndarray) or a.dtype != np.float64:
            raise Bad(f"{w}.net.{k}", f"{short(a)}, not an array of float64")
    array(v["feature_mean"], f"{w}.feature_mean", np.float64, (None,))
    array(v["feature_scale"], f"{w}.feature_scale", np.float64, (None,))
    if not (v["feature_scale"] > 0).all() or v["feature_scale"].shape != v["feature_mean"].shape:
        raise Bad(f"{w}.feature_scale", "must be positive, one per feature")
    real(v["target_mean"], f"{w}.target_mean", -limits.MAX_ABS_DB, limits.MAX_ABS_DB)
    real(v["target_scale"], f"{w}.target_scale", 0.0, limits.MAX_ABS_DB, above=True)
    for k in ("sigma_los", "sigma_nlos"):
        real(v[k], f"{w}.{k}", 0.0, limits.MAX_SIGMA_DB, above=True)
    if not isinstance(v["info"], dict):
        raise Bad(f"{w}.info", f"{short(v['info'])}, not a table")


def _check_posterior(v, w: str, size: np.ndarray):
    from ..learn.posterior import NodePosterior

    keys(v, w, {"points", "weights", "half"})
    pts = array(v["points"], f"{w}.points", np.float64, (None, 2))
    n = len(pts)
    if n == 0:
        raise Bad(f"{w}.points", "no points")
    _inside(pts, f"{w}.points", size)
    wts = array(v["weights"], f"{w}.weights", np.float64, (n,), 0.0, 1.0)
    if abs(float(wts.sum()) - 1.0) > 1e-6:
        raise Bad(f"{w}.weights", f"sum to {float(wts.sum()):g}, not 1")
    half = array(v["half"], f"{w}.half", np.float64, (n,), 0.0, float(size.max()))
    if not (half > 0).all():
        raise Bad(f"{w}.half", "cell half-sides must be positive")
    return NodePosterior(pts, wts, half)


def _inside(xy: np.ndarray, where: str, size: np.ndarray) -> None:
    """Positions on the scenario's map [0, Lx] x [0, Ly] (a node estimate is always searched there)."""
    tol = 1e-6 * float(size.max())
    ok = np.all((xy >= -tol) & (xy <= size + tol), axis=1)
    if not ok.all():
        i = int(np.argmin(ok))
        raise Bad(where, f"({xy[i, 0]:g}, {xy[i, 1]:g}) m is off the map [0, {size[0]:g}] x [0, {size[1]:g}] m")
