"""The `map-dqn-mlp` ablation's observation: the state plus crops of the mixed radio map, for an MLP.

The mixed radio map is the expected data of hovering at each lattice cell in the *true* world (perfect
knowledge of nodes and channel). The Q-network sees a UAV-centred local crop of it and a coarse global
view (block means), both scaled to [0, 1], beside the base encoding of the state.
"""

from __future__ import annotations

import numpy as np

from ..world import World
from .features import ObsEncoder


class MapObsEncoder:
    def __init__(self, true_world: World, base: ObsEncoder, crop: int = 5, coarse: tuple[int, int] = (4, 4)):
        if crop % 2 != 1:
            raise ValueError("the local crop must have an odd side")
        self.base = base
        nx, ny = true_world.lattice.shape
        radio = true_world.step_data[:, 0].reshape(nx, ny)  # lattice index p = i * ny + j
        radio = radio / max(float(radio.max()), 1e-12)
        r = crop // 2
        padded = np.pad(radio, r)  # zeros outside the map
        self.local = np.stack([padded[i : i + crop, j : j + crop].ravel()
                               for i in range(nx) for j in range(ny)]).astype(np.float32)  # (P, crop^2)
        bi = np.array_split(np.arange(nx), coarse[0])
        bj = np.array_split(np.arange(ny), coarse[1])
        self.global_view = np.array([radio[np.ix_(a, b)].mean() for a in bi for b in bj], np.float32)
        self.nx, self.ny = nx, ny
        self.dim = base.dim + self.local.shape[1] + self.global_view.size

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        lead = obs.shape[:-1]
        xy = obs[..., :2].astype(np.float64) * self.base.size
        ij = np.rint((xy - self.base.origin) / self.base.step).astype(int)
        p = np.clip(ij[..., 0], 0, self.nx - 1) * self.ny + np.clip(ij[..., 1], 0, self.ny - 1)
        glob = np.broadcast_to(self.global_view, lead + self.global_view.shape)
        return np.concatenate([self.base(obs), self.local[p], glob], axis=-1)
