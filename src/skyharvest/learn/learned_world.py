"""The learned world (paper section IV-A): the world the model-aided agent and the planner fly in.

``learned_world`` builds it: the scenario's city and lattice, anchors at their true (known) positions,
unknown nodes at their estimates, the learned channel for mean gains and the known sigmas for shadowing,
LoS against the UAV's own map. It is an ordinary ``World``, so ``DataHarvestEnv`` and
``planner.optimal_plan`` run on it unchanged. The learning that produces it is ``learn.learner``
(for the agents) and ``learn.pipeline`` (fly, learn, localize, evaluate: the ``localize`` command).
"""

from __future__ import annotations

import numpy as np

from ..errors import LearningError
from ..world import World
from .channel_net import LearnedChannel


def estimated_positions(scenario, estimates) -> np.ndarray:
    """(K, 2) node positions for a learned world: anchors as known, unknown nodes from ``estimates``."""
    nodes = np.asarray(scenario.nodes_xy, dtype=float).copy()
    unknown = set(np.flatnonzero(~scenario.known).tolist())
    given = {}
    for e in estimates:
        k = int(e.node)
        if k not in unknown:
            raise LearningError(f"node {k} is an anchor or not in the scenario; only unknown nodes are estimated")
        given[k] = np.asarray(e.position, dtype=float)
    missing = sorted(unknown - set(given))
    if missing:
        raise LearningError(f"no position estimate for unknown node {missing[0]}")
    for k, xy in given.items():
        nodes[k] = xy
    return nodes


def learned_world(scenario, channel: LearnedChannel, estimates, name: str = "learned world") -> World:
    """The scenario with unknown nodes at their estimates and the learned channel (known sigmas), in the
    UAV's map (``scenario.uav_city``)."""
    return World.from_scenario(scenario, nodes_xy=estimated_positions(scenario, estimates), channel=channel,
                               name=name, uav_map=True, rates="interpolated")
