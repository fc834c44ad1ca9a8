"""The safety controller (docs/model.md section 7, paper eq. 11-13): every episode ends at v_F with battery 0."""

from __future__ import annotations

import numpy as np

from .world import COST_HALF, HOVER, Lattice


class SafetyController:
    """Tables over (position, battery in half units, action) of which actions keep v_F reachable."""

    def __init__(self, lattice: Lattice, battery_half: int, penalty: float = 1.0):
        if not penalty > 0:
            raise ValueError("the safety penalty lambda must be > 0")
        self.lattice = lattice
        self.battery_half = int(battery_half)
        self.penalty = float(penalty)
        nbr = lattice.neighbor  # (P, 5)
        need = np.where(nbr >= 0, 2 * lattice.dist_to_end[np.maximum(nbr, 0)], np.iinfo(np.int32).max)
        b = np.arange(self.battery_half + 1)[None, :, None]
        self.safe = (nbr[:, None, :] >= 0) & (b - COST_HALF[None, None, :] >= need[:, None, :])  # (P, B+1, 5)
        self.fallback = self._shortest_path_first_action(lattice)

    @staticmethod
    def _shortest_path_first_action(lattice: Lattice) -> np.ndarray:
        """Hover at v_F, else move along x toward v_F while x differs, else along y."""
        d = lattice.ij[lattice.end_index] - lattice.ij  # (P, 2)
        act = np.full(lattice.n, HOVER)
        act = np.where(d[:, 1] > 0, 3, np.where(d[:, 1] < 0, 4, act))
        act = np.where(d[:, 0] > 0, 1, np.where(d[:, 0] < 0, 2, act))
        return act

    def safe_actions(self, p: int, b_half: int) -> np.ndarray:
        return self.safe[p, b_half]

    def shield(self, p: int, b_half: int, a: int) -> tuple[int, bool]:
        """The action actually flown, and whether the controller overrode the chosen one."""
        if self.safe[p, b_half, a]:
            return int(a), False
        return int(self.fallback[p]), True
