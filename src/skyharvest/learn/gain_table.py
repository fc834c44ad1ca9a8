"""The learned channel tabulated for the localization search: the network is never called inside it.

The UAV altitude and the node height are fixed, so distance and elevation follow from the ground distance
alone; ``LearnedChannel.table`` evaluates the network once per class on a fine uniform ground-distance grid
and ``GainTable`` interpolates linearly (exact at the grid points, ~1e-4 dB between them at 0.05 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass
class GainTable:
    """Learned mean gain per class on a uniform ground-distance grid, linearly interpolated.

    Valid for one height difference (UAV altitude minus node height). ``values[0]`` is NLoS, ``values[1]``
    LoS; ground distances beyond the grid are clamped to its ends.
    """

    step: float
    values: np.ndarray  # (2, n)
    height: float
    log_distance: np.ndarray | None = None  # (n,) log10 of the 3D distance at the grid points

    @property
    def max_ground(self) -> float:
        return self.step * (self.values.shape[1] - 1)

    def _locate(self, ground):
        x = np.clip(np.asarray(ground, dtype=float) / self.step, 0.0, self.values.shape[1] - 1.0)
        i = np.minimum(x.astype(np.int64), self.values.shape[1] - 2)
        return i, x - i

    def both(self, ground) -> tuple[np.ndarray, np.ndarray]:
        """(psi_NLoS, psi_LoS) at ground distances (any shape), sharing the index computation."""
        i, t = self._locate(ground)
        v0, v1 = self.values[:, i], self.values[:, i + 1]
        out = v0 + t * (v1 - v0)
        return out[0], out[1]

    def with_log_distance(self, ground) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(psi_NLoS, psi_LoS, log10 d) at ground distances, one index computation for the three."""
        i, t = self._locate(ground)
        rows = np.vstack([self.values, self.log_distance[None]])
        v0, v1 = rows[:, i], rows[:, i + 1]
        out = v0 + t * (v1 - v0)
        return out[0], out[1], out[2]

    def residuals(self, cands, points_xy, mean, x0: float = 0.0):
        """(mean - psi_NLoS, mean - psi_LoS, log10 d - x0), each (C, U), for candidates (C, 2) and measurement
        points (U, 2) with ``mean`` (U,): the localization's inner loop fused in one pass (no (C, U)
        temporaries). The same numbers as ``with_log_distance`` on the ground distances (its test oracle)."""
        c = np.ascontiguousarray(cands, dtype=float)
        p = np.ascontiguousarray(points_xy, dtype=float)
        logd = self.log_distance if self.log_distance is not None else np.zeros(self.values.shape[1])
        return _residuals(c[:, 0].copy(), c[:, 1].copy(), p[:, 0].copy(), p[:, 1].copy(), float(self.step),
                          np.ascontiguousarray(self.values, dtype=float), np.ascontiguousarray(logd, dtype=float),
                          np.ascontiguousarray(mean, dtype=float), float(x0))

    def __call__(self, ground, los) -> np.ndarray:
        nlos, los_v = self.both(ground)
        return np.where(np.asarray(los, dtype=bool), los_v, nlos)


@njit(cache=True)
def _residuals(cx, cy, px, py, step, values, logd, mean, x0):
    C, U, n = len(cx), len(px), values.shape[1]
    r_n, r_l, x = np.empty((C, U)), np.empty((C, U)), np.empty((C, U))
    top = n - 1.0
    for a in range(C):
        for u in range(U):
            g = math.hypot(cx[a] - px[u], cy[a] - py[u]) / step
            g = min(max(g, 0.0), top)
            i = min(int(g), n - 2)
            t = g - i
            r_n[a, u] = mean[u] - (values[0, i] + t * (values[0, i + 1] - values[0, i]))
            r_l[a, u] = mean[u] - (values[1, i] + t * (values[1, i + 1] - values[1, i]))
            x[a, u] = (logd[i] + t * (logd[i + 1] - logd[i])) - x0
    return r_n, r_l, x
