"""Fleet training runs (docs/model.md section 15): one fleet method, one seed, E real episodes.

As ``train`` for one UAV: after every real episode the method's joint flight is scored by its expected data
in the true fleet over the best-known joint plan (``fleet_planner.best_plan``: the exact optimum where it
fits), and so is the joint flight the episode flew (``flown_*``). With ``out`` every real episode is
checkpointed atomically (data only, as ``checkpoint``), and ``resume`` continues the run exactly.

The fleet's model-aided methods learn one world from all UAVs' measurements (``learn.fleet_learner``: one
measurement log per UAV, pooled into one channel and one posterior per node), and plan or train in it.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .._io import atomic_write, atomic_write_json, check_regular_file
from ..errors import SkyharvestError
from ..settings import TrainConfig
from .checkpoint import check_out_dir, from_data, to_data

FLEET_CHECKPOINT_FORMAT = "skyharvest-fleet-checkpoint"
FLEET_CHECKPOINT_VERSION = 1


def fleet_fingerprint(scenario) -> str:
    """What fixes a fleet run's measurements: every UAV's scenario fingerprint and the nodes' data."""
    from ..learn.log import scenario_fingerprint

    payload = {"uavs": [scenario_fingerprint(scenario.for_uav(u)) for u in range(len(scenario.uavs))],
               "data": [None if not np.isfinite(c) else float(c) for c in scenario.data_caps]}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


class FleetRunContext:
    """What every fleet method shares: the scenario, the true fleet (real flights, scoring), the best-known
    plan it is scored against, the seed and the settings. ``flown``: the executed actions of the latest real
    flight (one list per UAV); ``real_flights`` counts them."""

    def __init__(self, scenario, seed: int, cfg: TrainConfig, plan=None):
        from ..fleet import Fleet
        from ..fleet_env import FleetHarvestEnv
        from ..fleet_planner import best_plan

        self.scenario, self.seed, self.cfg = scenario, int(seed), cfg
        self.penalty = scenario.penalty if cfg.penalty is None else cfg.penalty
        self.fleet = Fleet.from_scenario(scenario, penalty=self.penalty)
        self.plan = plan if plan is not None else best_plan(self.fleet)
        self.optimum = self.plan.best_expected_data
        self.real_env = FleetHarvestEnv(self.fleet, penalty=self.penalty, reward="sampled")
        self.real_env.reset(seed=self.seed)
        self.flown: list[list[int]] | None = None
        self.real_flights = 0

    def fly_real(self, choose, on_step=None) -> list[list[int]]:
        """One real joint flight; ``choose(obs, env) -> {agent: action}`` for the agents still flying;
        ``on_step(obs, actions, rewards, next_obs, terminations, infos)``. Returns the executed actions."""
        env = self.real_env
        obs, _ = env.reset()
        self.flown, self.real_flights = [[] for _ in range(self.fleet.n)], self.real_flights + 1
        while env.agents:
            actions = choose(obs, env)
            next_obs, rewards, terms, truncs, infos = env.step(actions)
            for agent, info in infos.items():
                self.flown[env.possible_agents.index(agent)].append(int(info["action"]))
            if on_step is not None:
                on_step(obs, actions, rewards, next_obs, terms, infos)
            obs = next_obs
        return self.flown

    def fly_plan(self, plan: list[list[int]], on_step=None) -> list[list[int]]:
        """One real joint flight of fixed action sequences (a joint plan: safe and separated)."""
        its = [iter(p) for p in plan]
        agents = self.real_env.possible_agents
        return self.fly_real(lambda obs, env: {a: next(its[agents.index(a)]) for a in env.agents}, on_step)


class FleetWorldModel:
    """One measurement log per UAV and the fleet learner pooling them: the learned fleet to plan or train in."""

    def __init__(self, ctx: FleetRunContext):
        from ..learn.fleet_learner import FleetLearner
        from ..learn.in_flight import InFlightConfig
        from ..learn.log import MeasurementLog
        from .replanning import _prior

        self.ctx = ctx
        sc = ctx.scenario
        m = ctx.cfg.model  # the in-flight learner's settings, as for one UAV
        self.logs = [MeasurementLog.for_scenario(sc.for_uav(u)) for u in range(ctx.fleet.n)]
        self.learner = FleetLearner(sc, ctx.fleet, prior=_prior(ctx),
                                    config=InFlightConfig(m.in_flight_grid_m, m.in_flight_model_error_db,
                                                          m.in_flight_tempering))
        self.learned_fleet = None
        self.posteriors = None

    def log_step(self, e: int):
        """An ``on_step`` that logs real episode e's measurements, each UAV's in its own log."""
        agents = self.ctx.real_env.possible_agents

        def on_step(obs, actions, rewards, next_obs, terms, infos):
            for agent, info in infos.items():
                m = info.get("measurements")
                if m is not None:
                    self.logs[agents.index(agent)].add_step(m["uav_xy"], m["gain_db"], flight=e)
        return on_step

    def learn(self):
        self.learner.add_logs(self.logs)
        rates, self.posteriors = self.learner.update()
        self.learned_fleet = self.ctx.fleet.with_rates(rates)
        return self.learned_fleet

    def estimated_positions(self):
        est = self.learner.estimates()
        return [[float(x), float(y)] for x, y in est]

    def localization_error(self):
        true = self.ctx.scenario.nodes_xy
        est = np.asarray(self.learner.estimates())
        unknown = ~self.ctx.scenario.known
        return [float(d) for d in np.linalg.norm(est[unknown] - true[unknown], axis=1)]

    def state_dict(self) -> dict:
        return {"logs": [log.state_dict() for log in self.logs]}

    def load_state_dict(self, d: dict) -> None:
        from ..learn.log import MeasurementLog

        self.logs = [MeasurementLog.from_state_dict(s, f"checkpoint: logs[{u}]") for u, s in enumerate(d["logs"])]
        self.learner.reset()
        if any(len(log) for log in self.logs):
            self.learn()


class FleetModelAidedPlanning:
    """Fly, learn one world from every UAV's measurements, plan the best-known joint plan in it (iterated
    best response on the learned fleet); the next real flight is that plan. The first flight is the plan of
    the prior world (no measurement yet: every unknown node anywhere off the buildings)."""

    def __init__(self, ctx: FleetRunContext):
        from ..fleet_planner import best_plan

        self.ctx = ctx
        self.world_model = FleetWorldModel(ctx)
        self._best_plan = best_plan
        self.plan: list[list[int]] | None = None
        self.info: dict = {}

    def real_episode(self, e: int) -> None:
        if self.plan is None:
            self._replan()
        self.ctx.fly_plan(self.plan, self.world_model.log_step(e))
        self._replan()

    def _replan(self) -> None:
        learned = self.world_model.learn()
        p = self._best_plan(learned, exact=False, bound_iterations=0)
        self.plan = p.actions
        self.info = {"planned_expected_data": p.best_expected_data}

    def evaluation_actions(self):
        return [list(a) for a in self.plan]

    def episode_info(self) -> dict:
        return dict(self.info)

    def localization_error(self):
        return self.world_model.localization_error()

    def estimated_positions(self):
        return self.world_model.estimated_positions()

    def state_dict(self) -> dict:
        return {"plan": self.plan, "info": self.info, **self.world_model.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        self.world_model.load_state_dict(d)
        self.plan, self.info = d["plan"], dict(d["info"])


class FleetLearnedDQN:
    """Method fleet-model-aided-dqn: the shared-parameter multi-agent DQN (``fleet_dqn.FleetModelAidedDQN``)
    trained mostly in the fleet learned from every UAV's measurements (``FleetWorldModel``)."""

    def __init__(self, ctx: FleetRunContext):
        from .fleet_dqn import FleetModelAidedDQN

        self.world_model = FleetWorldModel(ctx)
        self.dqn = FleetModelAidedDQN(ctx, learned_fleet=self.world_model.learn, log_step=self.world_model.log_step)

    def real_episode(self, e: int) -> None:
        self.dqn.real_episode(e)

    def evaluation_actions(self):
        return self.dqn.evaluation_actions()

    def episode_info(self) -> dict:
        return self.dqn.episode_info()

    def localization_error(self):
        return self.world_model.localization_error()

    def estimated_positions(self):
        return self.world_model.estimated_positions()

    def state_dict(self) -> dict:
        return {"dqn": self.dqn.state_dict(), **self.world_model.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        self.world_model.load_state_dict(d)
        self.dqn.load_state_dict(d["dqn"])


@dataclass
class FleetRunResult:
    """One fleet run: the score after every real episode and what it flew; the yardstick it is scored by."""

    method: str
    seed: int
    optimum: float
    upper_bound: float
    exact: bool
    curve: list[dict] = field(default_factory=list)
    localization_error_m: list[float] | None = None
    estimated_positions: list[list[float]] | None = None
    seconds: float = 0.0
    scenario: str = ""
    config: dict = field(default_factory=dict)

    @property
    def real_episodes_to_95(self):
        from .evaluate import real_episodes_to

        return real_episodes_to([c["score"] for c in self.curve], 0.95)

    def to_json(self) -> dict:
        return {"method": self.method, "seed": self.seed, "scenario": self.scenario, "fleet": True,
                "optimum": self.optimum, "best_expected_data": self.optimum, "upper_bound": self.upper_bound,
                "exact": self.exact, "real_episodes_to_95": self.real_episodes_to_95, "curve": self.curve,
                "localization_error_m": self.localization_error_m,
                "estimated_positions": self.estimated_positions, "seconds": self.seconds, "config": self.config}


def _score(fleet, actions, optimum: float) -> dict:
    flight = fleet.fly(actions)
    return {"expected_data": flight.expected_data, "score": flight.expected_data / optimum,
            "actions": [list(map(int, a)) for a in flight.executed]}


def train_fleet(scenario, method: str, seed: int, real_episodes: int, cfg: TrainConfig | None = None,
                out: str | Path | None = None, resume: bool = False, progress: bool = False,
                stop_after: int | None = None) -> FleetRunResult:
    """Run (or resume) one fleet training run (``train`` calls this for a fleet scenario)."""
    from . import registry

    cfg = cfg or TrainConfig()
    spec = registry.spec(method)
    out = Path(out) if out is not None else None
    ckpt = out / "checkpoint.pt" if out is not None else None
    if out is not None:
        check_out_dir(out, resume)
    t0 = time.perf_counter()
    ctx = FleetRunContext(scenario, seed, cfg)
    runner = spec.build(ctx)
    torch.set_num_threads(cfg.torch_threads)  # after the fleet's first numba kernels, which reset torch's pool
    result = FleetRunResult(method, seed, ctx.optimum, ctx.plan.upper_bound, ctx.plan.exact,
                            scenario=scenario.source, config=cfg.to_dict())
    done, elapsed0 = 0, 0.0
    if resume and ckpt is not None and ckpt.exists():
        done, elapsed0 = _load(ckpt, runner, ctx, result, method, seed, cfg)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=real_episodes, initial=done, desc=f"{method} seed {seed}", unit="real ep", leave=False)
    for e in range(done + 1, real_episodes + 1):
        flights = ctx.real_flights
        runner.real_episode(e)
        if ctx.real_flights - flights != 1:
            raise RuntimeError(f"method {method} flew {ctx.real_flights - flights} real flights in real episode "
                               f"{e} (one expected): a bug in the method")
        ev = _score(ctx.fleet, runner.evaluation_actions(), ctx.optimum)
        flown = _score(ctx.fleet, ctx.flown, ctx.optimum)
        result.localization_error_m = getattr(runner, "localization_error", lambda: None)()
        result.estimated_positions = getattr(runner, "estimated_positions", lambda: None)()
        entry = {"real_episodes": e, **ev, "localization_error_m": result.localization_error_m,
                 "flown_actions": flown["actions"], "flown_expected_data": flown["expected_data"],
                 "flown_score": flown["score"]}
        result.curve.append({**entry, **{k: v for k, v in runner.episode_info().items() if k not in entry}})
        result.seconds = elapsed0 + time.perf_counter() - t0
        if ckpt is not None:
            _save(ckpt, runner, ctx, result, e, real_episodes)
        if bar is not None:
            bar.set_postfix(score=f"{ev['score']:.3f}")
            bar.update(1)
        if stop_after is not None and e >= stop_after:
            break
    if bar is not None:
        bar.close()
    finished_before = done == real_episodes
    if not finished_before:
        result.seconds = elapsed0 + time.perf_counter() - t0
    if out is not None and len(result.curve) == real_episodes and not (finished_before and (out / "result.json").exists()):
        atomic_write_json(out / "result.json", result.to_json(), overwrite=True)
    return result


def _save(path: Path, runner, ctx, result, e: int, total: int) -> None:
    state = {"format": FLEET_CHECKPOINT_FORMAT, "version": FLEET_CHECKPOINT_VERSION, "method": result.method,
             "seed": result.seed, "scenario": fleet_fingerprint(ctx.scenario), "config": result.config,
             "real_episodes": total, "done": e, "curve": result.curve,
             "localization_error_m": result.localization_error_m,
             "estimated_positions": result.estimated_positions, "elapsed": result.seconds,
             "runner": runner.state_dict(), "env_rng": ctx.real_env.rng.bit_generator.state,
             "torch_rng": torch.get_rng_state(), "real_flights": ctx.real_flights}
    data = to_data(state)
    atomic_write(path, lambda p: torch.save(data, p), overwrite=True)


def _load(path: Path, runner, ctx, result, method, seed, cfg):
    check_regular_file(path, "checkpoint")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torn or foreign: refused, the file kept
        raise SkyharvestError(f"{path}: refused, not a data-only fleet checkpoint ({type(exc).__name__})") from None
    if not isinstance(raw, dict) or raw.get("format") != FLEET_CHECKPOINT_FORMAT:
        raise SkyharvestError(f"{path}: not a skyharvest fleet run checkpoint")
    if raw.get("version") != FLEET_CHECKPOINT_VERSION:
        raise SkyharvestError(f"{path}: fleet checkpoint version {str(raw.get('version'))[:20]} "
                              f"(this skyharvest reads version {FLEET_CHECKPOINT_VERSION})")
    state = from_data(raw)
    want = {"method": method, "seed": seed, "scenario": fleet_fingerprint(ctx.scenario), "config": cfg.to_dict()}
    for k, v in want.items():
        if json.dumps(state.get(k), sort_keys=True, default=str) != json.dumps(v, sort_keys=True, default=str):
            raise SkyharvestError(f"{path}: checkpoint was made with another {k}; use another `out`")
    try:
        runner.load_state_dict(state["runner"])
        ctx.real_env.rng.bit_generator.state = state["env_rng"]
        torch.set_rng_state(state["torch_rng"])
        ctx.real_flights = int(state["real_flights"])
        result.curve = list(state["curve"])
        result.localization_error_m = state["localization_error_m"]
        result.estimated_positions = state["estimated_positions"]
        return int(state["done"]), float(state["elapsed"])
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as exc:
        raise SkyharvestError(f"{path}: corrupt fleet checkpoint ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:120]})") from None
