"""Scoring (docs/model.md section 8): the trajectory a greedy policy flies, by expected data in the true world,
and the same for the flight a real episode flew."""

from __future__ import annotations

from dataclasses import dataclass

from .. import mdp
from ..planner import fly
from ..safety import SafetyController
from ..world import World

# What a curve point holds of the flight its real episode flew (docs/model.md section 8).
FLOWN_KEYS = ("flown_actions", "flown_expected_data", "flown_score")


@dataclass(frozen=True)
class Evaluation:
    score: float
    expected_data: float
    actions: list[int]  # as executed, after the safety controller


def greedy_rollout(policy, world: World, safety: SafetyController, observe=None) -> list[int]:
    """Actions chosen by a deterministic policy(obs) -> action from the start until the battery is empty."""
    obs_xy = mdp.position_obs(world.lattice.positions, world.city.size)
    p, b, chosen = world.lattice.start_index, world.battery_half, []
    while b > 0:
        o = mdp.observation(obs_xy, p, b, world.battery_half) if observe is None else observe(p, b)
        a = int(policy(o[None])[0])
        chosen.append(a)
        a_exec, _ = safety.shield(p, b, a)
        p, b = mdp.step(world.lattice, p, b, a_exec)
    return chosen


def evaluate_actions(true_world: World, safety: SafetyController, chosen, optimum: float) -> Evaluation:
    f = fly(true_world, chosen, safety)
    return Evaluation(f.expected_data / optimum, f.expected_data, f.executed)


def evaluate_flown(true_world: World, safety: SafetyController, flown, optimum: float) -> Evaluation:
    """A real flight's executed actions scored as ``evaluate_actions`` scores a greedy flight. They were
    executed already, so the safety controller overriding one (or the flight not ending) is a bug."""
    try:
        ev = evaluate_actions(true_world, safety, flown, optimum)
    except ValueError as exc:
        raise RuntimeError(f"the real flight's executed actions are not a whole flight ({exc})") from None
    if ev.actions != list(flown):
        raise RuntimeError("the safety controller overrides an action the real flight executed")
    return ev


def real_episodes_to(curve_scores, threshold: float = 0.95) -> int | None:
    """Smallest e (1-based) with score >= threshold at e and at every later evaluation."""
    e_star = None
    for e in range(len(curve_scores), 0, -1):
        if curve_scores[e - 1] >= threshold:
            e_star = e
        else:
            break
    return e_star
