"""The MDP of docs/model.md section 6, written once: actions, battery cost, observation and one step.

The state is (p, b): a lattice index and the battery in half units (hover costs 0.5, a move 1, so every
battery level is an integer). The environment, its vectorised twin, the planner and the evaluation all
step through ``step`` and observe through ``observation``, so they cannot drift apart; both functions
take Python ints or numpy arrays alike.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Action(IntEnum):
    """The actions in the order of docs/model.md section 6 (the order is the action's integer code)."""

    HOVER = 0
    RIGHT = 1
    LEFT = 2
    UP = 3
    DOWN = 4


N_ACTIONS = len(Action)
ACTION_NAMES = tuple(a.name.lower() for a in Action)
HOVER = int(Action.HOVER)

# Lattice offsets (di, dj) of each action, indexed by the action's code.
ACTIONS = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=int)
# Battery cost of each action in half units: hovering costs 0.5, a move 1.
COST_HALF = np.array([1, 2, 2, 2, 2], dtype=int)
for _table in (ACTIONS, COST_HALF):
    _table.setflags(write=False)  # shared by every module: nobody may change the model in place
del _table


def step(lattice, p, b, a):
    """The next state (p', b') after flying action ``a`` from lattice index ``p`` with ``b`` half units.

    No safety check: ``a`` is the action flown (after the safety controller), so p' is -1 only if the caller
    moved off the map. Python ints in give Python ints out; arrays (broadcast together) give arrays.
    """
    nxt = lattice.neighbor[p, a]
    nb = b - COST_HALF[a]
    return (int(nxt) if np.ndim(nxt) == 0 else nxt), (int(nb) if np.ndim(nb) == 0 else nb)


def position_obs(positions: np.ndarray, size) -> np.ndarray:
    """The position part [x / Lx, y / Ly] of the observation of every lattice position, (P, 2) float32.

    Tabulated once per world, so observing is a lookup; ``size`` is the map's (Lx, Ly).
    """
    pos = np.asarray(positions)
    lx, ly = size
    return np.column_stack([pos[:, 0] / lx, pos[:, 1] / ly]).astype(np.float32)


def observation(xy: np.ndarray, p, b, battery_half: int) -> np.ndarray:
    """The observation [x / Lx, y / Ly, b / b_max] (float32) of lattice index ``p`` and battery ``b`` (half
    units); ``xy`` is ``position_obs`` of the lattice. Scalars give shape (3,), arrays shape (..., 3)."""
    p, b = np.asarray(p), np.asarray(b)
    out = np.empty(np.broadcast_shapes(p.shape, b.shape) + (3,), dtype=np.float32)
    out[..., :2] = xy[p]
    out[..., 2] = b / battery_half
    return out
