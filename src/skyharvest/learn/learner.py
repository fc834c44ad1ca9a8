"""``WorldLearner``: phase 2 of Algorithm 1 for the agents — measurement log in, learned world out.

Every ``update(log)`` learns the channel and the unknown nodes from the whole log (jointly, ``joint``;
the channel's first fit is from scratch, later ones fine-tuned from the previous fit unless
``warm_start`` is off), then builds the learned world. The learner keeps each node's posterior and the
channel's remaining uncertainty, so a world can be drawn from them (``sample_world``, for exploration).
Settings come as one flat mapping (the ``[learning]`` table of a training config); its keys are the fields
of ``ChannelNetConfig`` (except ``seed``: the learner's seed is used), ``LocalizeConfig`` (except
``pso``), ``PSOConfig``, ``JointConfig`` and ``ChannelPrior``. An unknown key or a bad value is a
``LearningError`` naming it.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..errors import LearningError
from .channel_net import ChannelNetConfig, LearnedChannel
from .joint import JointConfig, learn_jointly
from .learned_world import estimated_positions, learned_world
from .localize import LocalizeConfig, NodeEstimate, NodePosterior
from .priors import ChannelPrior, CorrectionPrior


@dataclass(frozen=True)
class LearningConfig:
    channel: ChannelNetConfig = field(default_factory=ChannelNetConfig)
    localize: LocalizeConfig = field(default_factory=LocalizeConfig)
    joint: JointConfig = field(default_factory=JointConfig)
    prior: ChannelPrior = field(default_factory=ChannelPrior)


def _sections():
    return (("channel", ChannelNetConfig(), {"seed"}), ("localize", LocalizeConfig(), {"pso"}),
            ("pso", LocalizeConfig().pso, set()), ("joint", JointConfig(), set()), ("prior", ChannelPrior(), set()))


def learning_fields() -> dict[str, tuple[str, object, object]]:
    """Flat setting name -> (section, default value, type hint): the ``[learning]`` table's schema."""
    from .._strict import field_types

    out = {}
    for section, default, skip in _sections():
        types = field_types(type(default))
        for f in dataclasses.fields(default):
            if f.name not in skip:
                out[f.name] = (section, getattr(default, f.name), types[f.name])
    return out


def learning_model():
    """The strict model of the ``[learning]`` table (unknown keys and wrong types refused)."""
    from .._strict import model_from_fields

    return model_from_fields("learning", tuple((k, hint, d) for k, (_, d, hint) in learning_fields().items()))


def learning_ranges() -> dict[str, tuple]:
    """Setting -> (low, high): the resource limits (limits.py) the ``[learning]`` table is held to."""
    from .. import limits as L

    it, rep, metres = (0, L.MAX_ITERATIONS), (0, L.MAX_REPEATS), (0, L.MAX_CITY_EXTENT_M)
    step, db = (L.MIN_LENGTH_M, L.MAX_CITY_EXTENT_M), (-L.MAX_ABS_DB, L.MAX_ABS_DB)
    return {
        # channel network
        "hidden": (1, L.MAX_HIDDEN), "max_iter": it, "warm_iter": it, "history": rep, "inits": rep,
        "collocation": (0, L.MAX_BATCH), "threads": (1, L.MAX_THREADS),
        # localization and its swarm
        "grid_step": step, "zoom": step, "table_step": step, "posterior_step": step, "posterior_fine_step": step,
        "n_starts": rep, "start_separation": metres, "seed_spread": metres, "posterior_fine_half": metres,
        "model_error_radius_m": metres, "posterior_cells": (0, L.MAX_PARTICLES), "chunk": (1, L.MAX_BATCH),
        "n_particles": (1, L.MAX_PARTICLES), "iterations": it, "patience": it,
        # joint learning, link classes, channel prior
        "joint_rounds": rep, "class_em_rounds": rep, "confident_m": metres, "joint_tol_m": metres,
        "class_radius_m": metres, **{k: db for k in ("los_gain_100m_db", "los_gain_100m_sd", "los_slope_db",
                                                     "los_slope_sd", "nlos_gain_100m_db", "nlos_gain_100m_sd",
                                                     "nlos_slope_db", "nlos_slope_sd", "floor_level_db",
                                                     "floor_slope_db")},
    }


def _check_learning_limits(clean: dict) -> None:
    """Refuse sizes beyond the resource limits before any network, scan grid or swarm is built."""
    from .. import limits
    from .._strict import check_ranges, dense_params

    check_ranges(clean, learning_ranges(), "learning", lengths={"hidden": limits.MAX_LAYERS,
                                                                "activations": limits.MAX_LAYERS,
                                                                "zoom": limits.MAX_LAYERS})
    hidden = clean.get("hidden", ChannelNetConfig().hidden)
    n = dense_params([3, *hidden, 1])
    if n > limits.MAX_NETWORK_PARAMS:
        raise ValueError(f"learning.hidden: {list(hidden)} gives {n:,} network weights "
                         f"(at most {limits.MAX_NETWORK_PARAMS:,})")
    d = LocalizeConfig()
    half = clean.get("posterior_fine_half", d.posterior_fine_half)
    fine = clean.get("posterior_fine_step", d.posterior_fine_step)
    cells = (2 * int(half / fine) + 1) ** 2
    if cells > limits.MAX_CELLS:
        raise ValueError(f"learning.posterior_fine_half: {half:g} m at a {fine:g} m step gives {cells:,} posterior "
                         f"cells around each estimate (at most {limits.MAX_CELLS:,})")


def learning_config_from_dict(values: dict | None, seed: int = 0) -> LearningConfig:
    """A ``LearningConfig`` from a flat mapping of settings (empty: the defaults)."""
    from .._strict import validated

    try:
        clean = validated(learning_model(), dict(values or {}), "learning")
    except ValueError as exc:
        raise LearningError(str(exc)) from None
    fields_ = learning_fields()
    parts: dict[str, dict] = {"channel": {"seed": int(seed)}, "localize": {}, "pso": {}, "joint": {}, "prior": {}}
    for k, v in clean.items():
        parts[fields_[k][0]][k] = v
    try:
        pso = dataclasses.replace(LocalizeConfig().pso, **parts["pso"])
        localize = LocalizeConfig(pso=pso, **parts["localize"])
        channel = ChannelNetConfig(**parts["channel"])
        joint = JointConfig(**parts["joint"])
        prior = ChannelPrior(**parts["prior"])
    except (TypeError, ValueError) as exc:
        raise LearningError(f"learning: {exc}") from None
    try:  # after the sections' own checks (which explain a wrong sign better than a limit does)
        _check_learning_limits(clean)
    except ValueError as exc:
        raise LearningError(str(exc)) from None
    return LearningConfig(channel=channel, localize=localize, joint=joint, prior=prior)


class WorldLearner:
    """Learns the channel and the unknown nodes from a measurement log; holds the latest result."""

    def __init__(self, scenario, seed: int = 0, config: dict | LearningConfig | None = None):
        self.scenario = scenario
        self.seed = int(seed)
        self.config = config if isinstance(config, LearningConfig) else learning_config_from_dict(config, self.seed)
        self.channel: LearnedChannel | None = None
        self.node_estimates: list[NodeEstimate] = []
        self.correction: CorrectionPrior | None = None
        self.updates = 0
        self.labelled: list[int] = []  # unknown nodes the channel was last fitted on (joint learning)
        self.info: dict = {}
        self._grid_los = None  # the scan grid's LoS to measured points, kept across updates (a cache)

    @property
    def estimates(self) -> np.ndarray | None:
        """(K, 2) positions: anchors as known, unknown nodes as estimated; None before the first update."""
        if self.channel is None:
            return None
        return estimated_positions(self.scenario, self.node_estimates)

    @property
    def uncertainties(self) -> list[float] | None:
        """Posterior RMS distance (m) of each unknown node's estimate; None before the first update."""
        if self.channel is None:
            return None
        return [float(e.uncertainty_m) for e in self.node_estimates]

    @property
    def radii90(self) -> list[float] | None:
        """Radius (m) around each unknown node's estimate holding it with 90 % posterior probability."""
        if self.channel is None:
            return None
        return [None if e.radius90_m is None else float(e.radius90_m) for e in self.node_estimates]

    def update(self, log):
        """Relearn the channel and the nodes from the whole log, and return the learned world."""
        from .localize import GridLos, scan_grid

        warm = self.config.channel.warm_start
        if self._grid_los is None:
            self._grid_los = GridLos(self.scenario, scan_grid(self.scenario, self.config.localize, self.seed))
        fit = learn_jointly(log, self.scenario, self.config.channel, self.config.localize, self.config.joint,
                            self.config.prior, seed=self.seed, init=self.channel if warm else None,
                            previous=self.node_estimates if warm else None,
                            labelled_before=self.labelled if warm else None, grid_los=self._grid_los)
        self.channel, self.node_estimates, self.correction = fit.channel, fit.estimates, fit.correction
        self.labelled = list(fit.info["labelled"])
        self.info = fit.info  # rounds, the nodes each channel fit used, warm starts (not part of the state)
        self.updates += 1
        return self.world()

    def world(self):
        if self.channel is None:
            return None
        return learned_world(self.scenario, self.channel, self.node_estimates)

    def state_dict(self) -> dict:
        return {
            "seed": self.seed,
            "updates": self.updates,
            "labelled": list(self.labelled),
            "channel": None if self.channel is None else self.channel.state_dict(),
            "correction": None if self.correction is None else self.correction.precision.copy(),
            "estimates": [{"node": e.node, "position": np.asarray(e.position, dtype=float).copy(),
                           "objective": e.objective, "measurements": e.measurements,
                           "uncertainty_m": e.uncertainty_m, "radius90_m": e.radius90_m, "tempering": e.tempering,
                           "posterior": None if e.posterior is None else e.posterior.state_dict()}
                          for e in self.node_estimates],
        }

    def load_state_dict(self, d: dict) -> None:
        self.seed = int(d["seed"])
        self.updates = int(d["updates"])
        self.labelled = [int(k) for k in d.get("labelled", [])]
        self.channel = None if d["channel"] is None else LearnedChannel.from_state_dict(d["channel"])
        self.correction = None if d.get("correction") is None else CorrectionPrior(np.asarray(d["correction"], float))
        self.node_estimates = [
            NodeEstimate(int(e["node"]), np.asarray(e["position"], dtype=float), float(e["objective"]),
                         int(e["measurements"]), uncertainty_m=e.get("uncertainty_m"), radius90_m=e.get("radius90_m"),
                         posterior=None if e.get("posterior") is None else NodePosterior.from_state_dict(e["posterior"]),
                         tempering=float(e.get("tempering", 1.0)))
            for e in d["estimates"]]

    # ---- posterior sampling (exploration) ----------------------------------------------------------
    def uncertain(self, position_m: float, channel_db: float) -> bool:
        """Whether some unknown node's position or some class's curve (at 100 m) is still uncertain."""
        if self.channel is None:
            return True
        if any(u is None or u > position_m for u in self.uncertainties):
            return True
        c = self.correction
        return c is not None and max(c.sd_at(100.0, True), c.sd_at(100.0, False)) > channel_db

    def sample_world(self, rng: np.random.Generator, base=None):
        """A world drawn from the current posterior: each unknown node from its position posterior, each
        class's curve shifted by a draw of its affine correction (both tempered as the estimates are).
        ``base``: a world of this learner (the most likely one) whose LoS the nodes that stay put reuse."""
        from ..world import World
        from .localize import FeasibleMap
        from .priors import CorrectedChannel

        if self.channel is None:
            raise LearningError("no learned world to sample from yet: update the learner first")
        fmap = FeasibleMap(self.scenario.uav_city, self.scenario.node_height)
        nodes = self.estimates.copy()
        for e in self.node_estimates:
            if e.posterior is not None:
                nodes[e.node] = e.posterior.sample(rng, fmap)[0]
        channel = self._tabulated()
        if self.correction is not None:
            cov = self.correction.covariance()
            draw = np.stack([rng.multivariate_normal(np.zeros(2), cov[z]) for z in (0, 1)])
            channel = CorrectedChannel(channel, draw)
        return World.from_scenario(self.scenario, nodes_xy=nodes, channel=channel, name="posterior sample",
                                   uav_map=True, rates="interpolated", base=base)

    def _tabulated(self):
        """The learned channel as a table (``LearnedChannel.table`` caches it per fit): what posterior draws
        read their gains from."""
        import math

        from .priors import TabulatedChannel

        sc = self.scenario
        lx, ly = sc.city.size
        return TabulatedChannel(self.channel, self.channel.table(sc.uav.altitude - sc.node_height,
                                                                 math.hypot(lx, ly) + 1.0,
                                                                 self.config.localize.table_step))

    def expected_world(self, rng: np.random.Generator, samples: int, world=None):
        """The most likely world with its step data averaged over it and ``samples`` posterior draws.

        A trajectory's expected data is a sum of step data, so the DP optimum of this world maximises the
        posterior-expected data (under the draws): a plan that does not bet on one estimate of a poorly
        seen node, whose most likely position can jump from one flight to the next. Only ``step_data``
        is averaged (all the DP reads); the rest is the most likely world's.
        """
        world = self.world() if world is None else world  # ``world``: the most likely one, if already built
        if world is None:
            raise LearningError("no learned world yet: update the learner first")
        if samples <= 0:
            return world
        total = world.step_data.copy()
        for _ in range(samples):
            total += self.sample_world(rng, base=world).step_data
        mean = copy.copy(world)
        mean.step_data = total / (samples + 1)
        mean.name = "posterior-expected world"
        return mean
