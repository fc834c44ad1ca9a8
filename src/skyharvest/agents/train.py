"""Training runs: one method, one seed, E real episodes, scored after every real episode.

The methods are listed in ``registry``; this module runs one of them (a ``context.Method``): after each
real episode it scores the method's greedy flight (docs/model.md section 8) and the flight the episode
actually flew (``flown_*``: the actions ``RunContext.fly_real`` executed, by the same evaluation), logs
the episode (``tracking``) and checkpoints the run atomically (``checkpoint``: networks, optimiser, buffers,
measurement log, every RNG), so a killed run resumed with ``resume=True`` ends exactly where an unbroken
one does. Only real episodes count as samples.
"""

from __future__ import annotations

import operator
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from .._io import atomic_write_json
from ..errors import SkyharvestError
from .checkpoint import CHECKPOINT, RESULT, check_out_dir as _check_out_dir, load_checkpoint, save_checkpoint  # noqa: F401
from ..settings import TrainConfig
from ..limits import MAX_ITERATIONS
from .evaluate import evaluate_actions, evaluate_flown, real_episodes_to
from . import registry
from .baselines import StandardDQN  # noqa: F401 (re-exported)
from .context import Method, RunContext
from .registry import METHODS, make_method  # noqa: F401 (re-exported)
from .tracking import RunTracker

@dataclass
class RunResult:
    """One run: the score after every real episode and what the episode flew (``curve``), the optimum, the
    final estimates."""

    method: str
    seed: int
    optimum: float
    curve: list[dict] = field(default_factory=list)
    localization_error_m: list[float] | None = None
    estimated_positions: list[list[float]] | None = None  # every node; anchors at their known positions
    seconds: float = 0.0
    scenario: str = ""
    config: dict = field(default_factory=dict)
    prior_measurements: dict | None = None  # the campaign the run started from: rows, flights, sha256

    @property
    def real_episodes_to_95(self) -> int | None:
        return real_episodes_to([c["score"] for c in self.curve], 0.95)

    def to_json(self) -> dict:
        return {"method": self.method, "seed": self.seed, "scenario": self.scenario, "optimum": self.optimum,
                "real_episodes_to_95": self.real_episodes_to_95, "curve": self.curve,
                "localization_error_m": self.localization_error_m,
                "estimated_positions": self.estimated_positions, "seconds": self.seconds,
                "config": self.config, **({"prior_measurements": self.prior_measurements}
                                          if self.prior_measurements is not None else {})}


def train(scenario, method: str, seed: int, real_episodes: int, cfg: TrainConfig | None = None,
          out: str | Path | None = None, resume: bool = False, progress: bool = False,
          stop_after: int | None = None, tensorboard: bool = False, measurements=None) -> RunResult:
    """Run (or resume) one training run; ``stop_after`` ends early after that many real episodes (tests).

    ``scenario``: a ``Scenario``, a scenario file or a builtin name. With ``out``, every real episode is
    checkpointed and logged to ``out/events.jsonl``; ``tensorboard`` adds scalars under ``out/tb``.
    ``measurements``: a prior campaign (a ``MeasurementLog`` or a campaign file, docs/model.md section 11)
    that the model-aided methods' measurement log starts from; its flights are not real episodes.
    """
    if isinstance(scenario, (str, Path)):
        from ..scenario import load_scenario

        scenario = load_scenario(scenario)
    cfg = cfg or TrainConfig()
    try:
        cfg.validate()
    except ValueError as exc:
        raise SkyharvestError(f"training settings: {exc}") from None
    spec = registry.spec(method)  # refuses an unknown method
    if not isinstance(real_episodes, bool):
        try:
            real_episodes = operator.index(real_episodes)  # an int or a numpy integer; never a float
        except TypeError:
            pass
    if isinstance(real_episodes, bool) or not isinstance(real_episodes, int) or not 1 <= real_episodes <= MAX_ITERATIONS:
        raise SkyharvestError(f"`real_episodes` must be a whole number 1..{MAX_ITERATIONS:,} (got {real_episodes!r:.40})")
    if spec.fleet != scenario.is_fleet:
        raise SkyharvestError(_fleet_mismatch(spec, scenario))
    if spec.fleet:
        if measurements is not None:
            raise SkyharvestError("`measurements`: fleet methods do not read a prior campaign")
        if tensorboard:
            raise SkyharvestError("`tensorboard`: not written by fleet runs")
        from .fleet_train import train_fleet

        return train_fleet(scenario, method, seed, real_episodes, cfg, out, resume, progress, stop_after)
    prior = _prior_log(measurements, scenario, spec)
    out = Path(out) if out is not None else None
    ckpt_path = out / CHECKPOINT if out else None
    if out is not None:
        _check_out_dir(out, resume)
    torch.set_num_threads(cfg.torch_threads)
    t_start = time.perf_counter()
    ctx = RunContext(scenario, seed, cfg, prior=prior)
    torch.set_num_threads(cfg.torch_threads)  # again: a first numba parallel kernel may reset torch's pool
    runner: Method = spec.build(ctx)
    result = RunResult(method, seed, ctx.optimum, scenario=scenario.source, config=cfg.to_dict())
    if prior is not None:
        result.prior_measurements = {"rows": len(prior), "flights": prior.n_flights, "sha256": prior.digest()}
    done, elapsed0 = 0, 0.0
    if resume and ckpt_path is not None and ckpt_path.exists():
        done, elapsed0 = load_checkpoint(ckpt_path, runner, ctx, result, method, seed, real_episodes, cfg)
    tracker = RunTracker(out, method, seed, tensorboard, first_episode=done + 1, curve=result.curve)
    bar = _progress(real_episodes, done, method, seed) if progress else None
    for e in range(done + 1, real_episodes + 1):
        flights = ctx.real_flights
        runner.real_episode(e)
        flown = _flown(ctx, method, e, ctx.real_flights - flights)
        ev = evaluate_actions(ctx.world, ctx.safety, runner.evaluation_actions(), ctx.optimum)
        result.localization_error_m = runner.localization_error()
        result.estimated_positions = runner.estimated_positions()
        result.curve.append(_entry(e, ev, flown, result.localization_error_m, runner.episode_info()))
        result.seconds = elapsed0 + time.perf_counter() - t_start
        # The log row goes first: a checkpoint of episode e then always has its row, and a row without its
        # checkpoint (killed in between) is dropped on resume and written again.
        tracker.episode(result.curve[-1], result.seconds)
        if ckpt_path is not None:
            save_checkpoint(ckpt_path, runner, ctx, result, e, real_episodes)
        if bar is not None:
            bar.set_postfix(score=f"{ev.score:.3f}", flown=f"{result.curve[-1]['flown_score']:.3f}")
            bar.update(1)
        if stop_after is not None and e >= stop_after:
            break
    if bar is not None:
        bar.close()
    tracker.close()
    # A resumed finished run is reported as it was; only a result.json that a kill prevented is written.
    finished_before = done == real_episodes
    result.seconds = elapsed0 if finished_before else elapsed0 + time.perf_counter() - t_start
    if out is not None and len(result.curve) == real_episodes and not (finished_before and (out / RESULT).exists()):
        atomic_write_json(out / RESULT, result.to_json(), overwrite=True)
        log = runner.measurement_log()
        if log is not None:
            log.save(out / "measurements.npz", overwrite=True)
    return result


def _fleet_mismatch(spec, scenario) -> str:
    if scenario.is_fleet:
        why = f"{len(scenario.uavs)} UAVs" if len(scenario.uavs) > 1 else "nodes with finite data"
        fleet = ", ".join(s.name for s in registry.specs() if s.fleet)
        return f"method {spec.name}: {scenario.source} is a fleet ({why}); choose a fleet method ({fleet})"
    return f"method {spec.name}: is a fleet method; {scenario.source} has one UAV"


def _flown(ctx: RunContext, method: str, e: int, flights: int):
    """The real flight of episode ``e``, scored; exactly one per episode (else the method has a bug)."""
    if flights != 1:
        raise RuntimeError(f"method {method} flew {flights} real flights in real episode {e} (one expected): "
                           "a bug in the method; every real episode flies once through RunContext.fly_real")
    return evaluate_flown(ctx.world, ctx.safety, ctx.flown, ctx.optimum)


def _entry(e: int, ev, flown, localization_error_m, extra: dict) -> dict:
    """One curve point: the greedy flight after episode ``e`` (``score``...), the flight it flew (``flown_*``)
    and the method's ``episode_info``, which may not reuse a base name."""
    entry = {"real_episodes": e, "score": ev.score, "expected_data": ev.expected_data, "actions": ev.actions,
             "localization_error_m": localization_error_m, "flown_actions": flown.actions,
             "flown_expected_data": flown.expected_data, "flown_score": flown.score}
    clash = sorted(set(entry) & set(extra))
    if clash:
        raise RuntimeError(f"episode_info field {clash[0]!r} reuses a curve field's name: a bug in the method")
    return {**entry, **extra}


def _prior_log(measurements, scenario, spec: registry.MethodSpec):
    """The prior campaign as a log of ``scenario`` (None without one); only methods that learn a world take one."""
    if measurements is None:
        return None
    if not spec.learns_world:
        learners = " or ".join(s.name for s in registry.specs() if s.learns_world)
        raise SkyharvestError(f"`measurements`: method {spec.name} learns no world; use {learners}")
    from ..learn.log import MeasurementLog

    if isinstance(measurements, MeasurementLog):
        log = MeasurementLog.for_scenario(scenario)
        log.extend(measurements)  # refuses a log of another scenario
        log.check_fits(scenario, "`measurements`")  # and rows this scenario cannot have produced
    else:
        from ..learn.campaign import read_campaign

        log = read_campaign(measurements, scenario, option="`measurements`")
    if len(log) == 0:
        raise SkyharvestError("`measurements`: the campaign holds no measurement")
    return log


def _progress(total: int, done: int, method: str, seed: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc=f"{method} seed {seed}", unit="real ep", leave=False)
