"""The learned channel tabulated for the localization search: the network is never called inside it.

The UAV altitude and the node height are fixed, so distance and elevation follow from the ground distance
alone; ``LearnedChannel.table`` evaluates the network once per class on a fine uniform ground-distance grid
and ``GainTable`` interpolates linearly (exact at the grid points, ~1e-4 dB between them at 0.05 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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

    def __call__(self, ground, los) -> np.ndarray:
        nlos, los_v = self.both(ground)
        return np.where(np.asarray(los, dtype=bool), los_v, nlos)

