"""``WorldLearner``: phase 2 of Algorithm 1 for the agents — measurement log in, learned world out.

Every ``update(log)`` refits the channel network on the anchors' measurements (the first time from
scratch, later fine-tuned from the previous fit unless ``warm_start`` is off; see ``channel_net``) and
re-localizes every unknown node, then builds the learned world. Settings come as one flat mapping (the ``[learning]`` table of a training config); its keys are
the fields of ``ChannelNetConfig`` (except ``seed``: the learner's seed is used), ``LocalizeConfig``
(except ``pso``) and ``PSOConfig``. An unknown key or a bad value is a ``LearningError`` naming it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import LearningError
from .channel_net import ChannelNetConfig, LearnedChannel
from .learned_world import LearningConfig, estimated_positions, learn_channel, learned_world
from .localize import LocalizeConfig, NodeEstimate, localize_nodes

def _sections():
    return (("channel", ChannelNetConfig(), {"seed"}), ("localize", LocalizeConfig(), {"pso"}),
            ("pso", LocalizeConfig().pso, set()))


def learning_keys() -> dict[str, tuple[str, object, bool]]:
    """Flat setting name -> (section, default value, whether None is allowed)."""
    out = {}
    for section, default, skip in _sections():
        for f in dataclasses.fields(default):
            if f.name not in skip:
                out[f.name] = (section, getattr(default, f.name), "None" in str(f.type))
    return out


def learning_config_from_dict(values: dict | None, seed: int = 0) -> LearningConfig:
    """A ``LearningConfig`` from a flat mapping of settings (empty: the defaults)."""
    values = dict(values or {})
    keys = learning_keys()
    parts: dict[str, dict] = {"channel": {"seed": int(seed)}, "localize": {}, "pso": {}}
    for k, v in values.items():
        if k not in keys:
            raise LearningError(f"learning.{k}: unknown setting (known: {', '.join(sorted(keys))})")
        section, default, optional = keys[k]
        parts[section][k] = None if (optional and v is None) else _coerce(k, v, default)
    try:
        pso = dataclasses.replace(LocalizeConfig().pso, **parts["pso"])
        localize = LocalizeConfig(pso=pso, **parts["localize"])
        channel = ChannelNetConfig(**parts["channel"])
    except (TypeError, ValueError) as exc:
        raise LearningError(f"learning: {exc}") from None
    return LearningConfig(channel=channel, localize=localize)


def _coerce(key: str, v, default):
    bad = LearningError(f"learning.{key}: must be like {default!r} (got {v!r})")
    if isinstance(default, bool) or isinstance(v, bool):
        if not (isinstance(default, bool) and isinstance(v, bool)):
            raise bad
        return v
    if isinstance(default, tuple):
        if not isinstance(v, (list, tuple)) or not v:
            raise bad
        kind = type(default[0]) if default else type(v[0])
        if kind is float and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            return tuple(float(x) for x in v)
        if not all(isinstance(x, kind) and not isinstance(x, bool) for x in v):
            raise bad
        return tuple(v)
    if default is None:  # optional numbers defaulting to None (lr)
        if isinstance(v, (int, float)):
            return float(v)
        raise bad
    if isinstance(default, float):
        if isinstance(v, (int, float)):
            return float(v)
        raise bad
    if not isinstance(v, type(default)):
        raise bad
    return v


class WorldLearner:
    """Learns the channel and the unknown nodes from a measurement log; holds the latest result."""

    def __init__(self, scenario, seed: int = 0, config: dict | LearningConfig | None = None):
        self.scenario = scenario
        self.seed = int(seed)
        self.config = config if isinstance(config, LearningConfig) else learning_config_from_dict(config, self.seed)
        self.channel: LearnedChannel | None = None
        self.node_estimates: list[NodeEstimate] = []
        self.updates = 0

    @property
    def estimates(self) -> np.ndarray | None:
        """(K, 2) positions: anchors as known, unknown nodes as estimated; None before the first update."""
        if self.channel is None:
            return None
        return estimated_positions(self.scenario, self.node_estimates)

    def update(self, log):
        """Retrain the channel, re-localize, and return the learned world."""
        init = self.channel if self.config.channel.warm_start else None
        self.channel = learn_channel(log, self.scenario, self.config.channel, init=init)
        self.node_estimates = localize_nodes(log, self.scenario, self.channel, self.config.localize, seed=self.seed)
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
            "channel": None if self.channel is None else self.channel.state_dict(),
            "estimates": [{"node": e.node, "position": np.asarray(e.position, dtype=float).copy(),
                           "objective": e.objective, "measurements": e.measurements} for e in self.node_estimates],
        }

    def load_state_dict(self, d: dict) -> None:
        self.seed = int(d["seed"])
        self.updates = int(d["updates"])
        self.channel = None if d["channel"] is None else LearnedChannel.from_state_dict(d["channel"])
        self.node_estimates = [NodeEstimate(int(e["node"]), np.asarray(e["position"], dtype=float),
                                            float(e["objective"]), int(e["measurements"])) for e in d["estimates"]]
