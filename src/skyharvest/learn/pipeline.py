"""The learning pipeline on its own (phase 2 of Algorithm 1, as the ``localize`` command runs it).

``run_pipeline`` flies N real episodes in the true world with a seeded uniformly random *safe* policy
(uniform over ``env.safe_action_mask()``, so the safety controller never overrides), logs every
measurement, learns the channel and the unknown nodes (jointly by default, ``joint``; the paper's
anchors-only recipe with ``joint=False``) and reports estimates, their uncertainty, errors and the
channel RMSE (docs/model.md section 8). Flight f of a run with seed s draws its actions and its
shadowing from ``SeedSequence([s, f])``; flight ids continue after those of an existing log, so flights
added to a saved log are new flights, not replays.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..env import DataHarvestEnv
from ..errors import LearningError
from ..world import World
from .channel_data import anchor_training_set
from .channel_net import ChannelNetConfig, LearnedChannel, train_channel
from .joint import learn_jointly
from .learned_world import learned_world
from .learner import LearningConfig
from .localize import NodeEstimate
from .log import MeasurementLog
from .priors import ChannelPrior


def fly_random_safe(world: World, log: MeasurementLog, flights: int, seed: int, penalty: float = 1.0) -> int:
    """Fly ``flights`` real episodes choosing uniformly among the safe actions; log every step. Returns steps."""
    if flights < 0:
        raise LearningError(f"the number of flights must be >= 0 (got {flights})")
    env = DataHarvestEnv(world, penalty=penalty)
    steps = 0
    for _ in range(flights):
        fid = log.next_flight()
        act_ss, env_ss = np.random.SeedSequence([int(seed), fid]).spawn(2)
        rng = np.random.default_rng(act_ss)
        env.reset(seed=int(env_ss.generate_state(1)[0]))
        done = False
        while not done:
            safe = np.flatnonzero(env.safe_action_mask())
            if len(safe) == 0:  # cannot happen under docs/model.md section 7; refuse rather than loop
                raise LearningError(f"no safe action at state {env.state}")
            _, _, done, _, info = env.step(int(rng.choice(safe)))
            m = info["measurements"]
            log.add_step(m["uav_xy"], m["gain_db"], fid)
            steps += 1
    return steps


def learn_channel(log: MeasurementLog, scenario, config: ChannelNetConfig = ChannelNetConfig(),
                  init: LearnedChannel | None = None, prior: ChannelPrior = ChannelPrior()) -> LearnedChannel:
    """psi_theta* from the anchors' measurements in ``log`` (classified by the 3D map); ``init``: fine-tune it."""
    ch = scenario.channel
    return train_channel(anchor_training_set(log, scenario), ch.los.sigma_db, ch.nlos.sigma_db, config, init=init,
                         prior=prior)


def channel_rmse(true_world: World, channel) -> dict[str, float | None]:
    """docs/model.md section 8: RMSE (dB) of the learned against the true mean gain over every sample point of the
    lattice steps and every true node, LoS and NLoS apart (None for a class with no link)."""
    pred = np.asarray(channel.mean_gain_db(true_world.distance, true_world.elevation, true_world.los), dtype=float)
    err = pred - true_world.mean_gain_db
    out: dict[str, float | None] = {}
    for key, mask in (("los", true_world.los), ("nlos", ~true_world.los)):
        out[key] = float(np.sqrt(np.mean(err[mask] ** 2))) if mask.any() else None
    return out


@dataclass
class LocalizationReport:
    scenario: str
    estimates: list[NodeEstimate]
    channel_rmse_db: dict
    measurements: int  # rows of the log used (every node, every sample point)
    flights: int  # flights in the log
    new_flights: int  # flown by this run
    seconds: float  # wall time of learning + localization (flying and evaluation excluded)
    timings: dict = field(default_factory=dict)
    channel_info: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def errors_m(self) -> np.ndarray:
        return np.array([e.error_m for e in self.estimates], dtype=float)

    def to_json(self) -> dict:
        return {
            "scenario": self.scenario,
            "estimates": [e.to_json() for e in self.estimates],
            "channel_rmse_db": self.channel_rmse_db,
            "measurements": int(self.measurements),
            "flights": int(self.flights),
            "new_flights": int(self.new_flights),
            "seconds": float(self.seconds),
            "timings": {k: float(v) for k, v in self.timings.items()},
            "channel": {k: v for k, v in self.channel_info.items()},
            "notes": list(self.notes),
        }


@dataclass
class PipelineResult:
    report: LocalizationReport
    log: MeasurementLog
    channel: LearnedChannel
    estimates: list[NodeEstimate]
    scenario: object

    def world(self) -> World:
        return learned_world(self.scenario, self.channel, self.estimates)


def run_pipeline(scenario, flights: int, seed: int, log: MeasurementLog | None = None,
                 config: LearningConfig = LearningConfig(), true_world: World | None = None) -> PipelineResult:
    """Fly, learn the channel, localize, evaluate. ``log``: earlier measurements to extend (copied).

    ``seed`` seeds the flights, the network's initialisation and the localization alike.
    """
    if isinstance(flights, bool) or not isinstance(flights, (int, np.integer)) or flights < 0:
        raise LearningError(f"flights must be a whole number >= 0 (got {flights!r})")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise LearningError(f"seed must be a whole number >= 0 (got {seed!r})")
    t_start = time.perf_counter()
    if true_world is None:
        true_world = scenario.world()
    fresh = MeasurementLog.for_scenario(scenario)
    if log is not None:
        log.check_fits(scenario, "`log`")  # a log passed through the API is checked as a file would be
        fresh.extend(log)
    log = fresh
    fly_random_safe(true_world, log, int(flights), int(seed), penalty=scenario.penalty)
    if len(log) == 0:
        raise LearningError("no measurements: fly at least one flight or pass a log")
    t_flown = time.perf_counter()
    fit = learn_jointly(log, scenario, dataclasses.replace(config.channel, seed=int(seed)), config.localize,
                        config.joint, config.prior, seed=int(seed))
    channel, estimates = fit.channel, fit.estimates
    t_localized = time.perf_counter()
    for e in estimates:
        e.error_m = float(math.dist(e.position, scenario.nodes_xy[e.node]))
    rmse = channel_rmse(true_world, channel)
    notes = []
    anchors = anchor_training_set(log, scenario)
    for cls, n in zip(("NLoS", "LoS"), anchors.class_counts()):
        if n == 0:
            how = ("the unknown nodes' own measurements (joint learning) and the weak prior" if config.joint.joint
                   else "the weak prior alone (anchors-only recipe)")
            notes.append(f"the anchors had no {cls} measurement: the {cls} curve comes from {how}")
    t_end = time.perf_counter()
    report = LocalizationReport(
        scenario=str(scenario.source), estimates=estimates, channel_rmse_db=rmse, measurements=len(log),
        flights=log.n_flights, new_flights=int(flights), seconds=t_localized - t_flown,
        timings={"fly": t_flown - t_start, "learn_and_localize": t_localized - t_flown,
                 "evaluate": t_end - t_localized, "total": t_end - t_start},
        channel_info={**channel.info, "joint": fit.info}, notes=notes)
    return PipelineResult(report, log, channel, estimates, scenario)
