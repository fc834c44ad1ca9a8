"""The exact optimum (docs/model.md section 8) by dynamic programming, and the expected data of any flight.

Works on any ``World``: on the true world it gives the benchmark every method is scored against; on a
learned world it is the model-aided planner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import mdp
from .safety import SafetyController
from .world import World


@dataclass(frozen=True)
class Plan:
    """An optimal flight: its expected data, its actions and the lattice positions it visits."""

    expected_data: float
    actions: list[int]
    trajectory: np.ndarray  # (T+1, 2), start included

    def to_json(self) -> dict:
        return {
            "optimal_expected_data": float(self.expected_data),
            "actions": [int(a) for a in self.actions],
            "trajectory": [[float(x), float(y)] for x, y in self.trajectory],
        }


def value_table(world: World, safety: SafetyController) -> tuple[np.ndarray, np.ndarray]:
    """V[b, p]: best expected data from p with b half units left; and the argmax action (ties: lowest)."""
    P, B = world.lattice.n, safety.battery_half
    V = np.full((B + 1, P), -np.inf)
    V[0, world.lattice.end_index] = 0.0
    policy = np.zeros((B + 1, P), dtype=int)
    for b in range(1, B + 1):
        q = np.full((P, mdp.N_ACTIONS), -np.inf)
        for a in range(mdp.N_ACTIONS):
            if b < mdp.COST_HALF[a]:
                continue
            ok = np.flatnonzero(safety.safe[:, b, a])  # safe steps stay on the map
            nxt, nb = mdp.step(world.lattice, ok, b, a)
            q[ok, a] = world.step_data[ok, a] + V[nb, nxt]
        policy[b] = np.argmax(q, axis=1)
        V[b] = q[np.arange(P), policy[b]]
    return V, policy


def follow(lattice, policy: np.ndarray, p: int, b: int) -> list[int]:
    """The actions ``policy`` (``value_table``'s, [b, p]) flies from (p, b) until the battery is empty."""
    actions = []
    while b > 0:
        a = int(policy[b, p])
        actions.append(a)
        p, b = mdp.step(lattice, p, b, a)
    return actions


def optimal_plan(world: World, safety: SafetyController | None = None) -> Plan:
    """The maximum expected data over all safe action sequences, with one sequence that attains it."""
    safety = safety or SafetyController(world.lattice, world.battery_half)
    V, policy = value_table(world, safety)
    actions = follow(world.lattice, policy, world.lattice.start_index, safety.battery_half)
    traj = trajectory_of(world, actions)
    return Plan(float(V[safety.battery_half, world.lattice.start_index]), actions, traj)


@dataclass(frozen=True)
class Flight:
    """An action sequence as flown under the safety controller, with its expected data in ``world``."""

    expected_data: float
    executed: list[int]
    overridden: list[bool]
    trajectory: np.ndarray
    cells: np.ndarray  # lattice indices of the trajectory, the start included


def fly(world: World, actions, safety: SafetyController | None = None, ignore_extra: bool = False) -> Flight:
    """Apply the safety controller to a chosen action sequence and sum E[C] over its steps.

    The sequence must cover the whole episode (until the battery is empty); actions left over after
    that are an error unless ``ignore_extra``.
    """
    safety = safety or SafetyController(world.lattice, world.battery_half)
    p, b = world.lattice.start_index, safety.battery_half
    total, executed, over, cells = 0.0, [], [], [p]
    actions = [int(a) for a in actions]
    for n, a in enumerate(actions):
        if b == 0:
            if ignore_extra:
                break
            raise ValueError(f"action sequence is longer than the episode ({n} steps)")
        if not 0 <= a < mdp.N_ACTIONS:
            raise ValueError(f"action {a} at step {n} is not one of 0..{mdp.N_ACTIONS - 1}")
        a_exec, o = safety.shield(p, b, a)
        total += float(world.step_data[p, a_exec])
        executed.append(a_exec)
        over.append(o)
        p, b = mdp.step(world.lattice, p, b, a_exec)
        if p < 0:
            raise ValueError("trajectory leaves the lattice")
        cells.append(p)
    if b != 0:
        raise ValueError(f"action sequence ends with battery {b / 2:g} left; the episode is not over")
    cells = np.array(cells)
    return Flight(total, executed, over, world.lattice.positions[cells], cells)


def expected_data(world: World, actions, safety: SafetyController | None = None, ignore_extra: bool = False) -> float:
    """Expected data of an action sequence flown under the safety controller (``fly``)."""
    return fly(world, actions, safety, ignore_extra).expected_data


def trajectory_of(world: World, actions) -> np.ndarray:
    """Lattice positions visited by executed actions, the start included (no safety applied here)."""
    p = world.lattice.start_index
    out = [p]
    for a in actions:
        p = int(world.lattice.neighbor[p, a])
        if p < 0:
            raise ValueError("trajectory leaves the lattice")
        out.append(p)
    return world.lattice.positions[np.array(out)]
