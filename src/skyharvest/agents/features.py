"""Observation encoders: what the Q-network sees of the environment's observation [x/Lx, y/Ly, b/b_max].

``raw`` feeds the normalised state as it is (the paper's state). ``onehot`` decodes the lattice cell from
it and feeds one-hot rows and columns plus the battery: the same information, but a representation a
small MLP fits in far fewer gradient steps (measured: see README). The mission's lattice (start, step,
map size) is known to the UAV, so the encoder uses no knowledge of the channel or the nodes.
"""

from __future__ import annotations

import numpy as np

from ..world import World


class ObsEncoder:
    def __init__(self, world: World, kind: str = "onehot"):
        if kind not in ("raw", "onehot", "onehot-battery"):
            raise ValueError(f"unknown observation encoding {kind!r} (raw, onehot, onehot-battery)")
        self.kind = kind
        lat = world.lattice
        self.size = np.asarray(world.city.size, dtype=np.float64)
        self.origin = lat.positions.min(axis=0)
        self.step = lat.step
        self.nx, self.ny = lat.shape
        self.hi = np.array([self.nx - 1, self.ny - 1])
        self.battery_half = world.battery_half
        self.dim = {"raw": 3, "onehot": self.nx + self.ny + 1,
                    "onehot-battery": self.nx + self.ny + self.battery_half + 1}[kind]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if self.kind == "raw":
            return obs
        lead = obs.shape[:-1]
        xy = obs[..., :2].astype(np.float64) * self.size
        ij = np.clip(np.rint((xy - self.origin) / self.step).astype(int), 0, self.hi)
        i, j = ij[..., 0], ij[..., 1]
        # flat fancy indexing: a few times faster than put_along_axis on the small batches of training
        out = np.zeros((i.size, self.dim), np.float32)
        rows = np.arange(i.size)
        out[rows, i.ravel()] = 1.0
        out[rows, self.nx + j.ravel()] = 1.0
        if self.kind == "onehot":
            out[:, -1] = obs[..., 2].ravel()
        else:
            b = np.rint(obs[..., 2].astype(np.float64) * self.battery_half).astype(int)
            out[rows, self.nx + self.ny + b.ravel()] = 1.0
        out = out.reshape(lead + (self.dim,))
        return out
