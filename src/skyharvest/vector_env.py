"""Many episodes of one world stepped at once in numpy: the fast path for simulated experience.

It is the batched twin of ``env.DataHarvestEnv`` (same observation, safety controller and rewards) with
no Gymnasium overhead; the tests hold the two to the same transitions.
"""

from __future__ import annotations

import numpy as np

from . import mdp
from .channel import rate_from_snr_db
from .mdp import HOVER
from .mdp import observation as obs_of  # noqa: F401  (tests/test_map_dqn.py imports it from here)
from .safety import SafetyController
from .world import World


class VectorHarvest:
    def __init__(self, world: World, n: int, penalty: float = 1.0, reward: str = "expected",
                 rng: np.random.Generator | None = None):
        if reward not in ("sampled", "expected"):
            raise ValueError("reward must be 'sampled' or 'expected'")
        self.world = world
        self.n = int(n)
        self.safety = SafetyController(world.lattice, world.battery_half, penalty)
        self.reward = reward
        self.rng = rng if rng is not None else np.random.default_rng()
        self._obs_xy = mdp.position_obs(world.lattice.positions, world.city.size)
        self.p = np.full(self.n, world.lattice.start_index)
        self.b = np.full(self.n, world.battery_half)

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        mask = np.ones(self.n, bool) if mask is None else mask
        self.p[mask] = self.world.lattice.start_index
        self.b[mask] = self.world.battery_half
        return self.obs()

    def obs(self) -> np.ndarray:
        return self.obs_at(self.p, self.b)

    def obs_at(self, p, b) -> np.ndarray:
        """The observations of lattice indices ``p`` and half-unit batteries ``b``."""
        return mdp.observation(self._obs_xy, p, b, self.world.battery_half)

    def safe_mask(self) -> np.ndarray:
        return self.safety.safe[self.p, self.b]

    def step(self, actions: np.ndarray, active: np.ndarray | None = None):
        """Step every episode, or only those ``active`` (the others stay put, reward 0, no battery).

        Returns obs, reward, terminated, executed action, overridden.
        """
        act = np.ones(self.n, bool) if active is None else np.asarray(active, dtype=bool)
        a = np.where(act, np.asarray(actions, dtype=int), HOVER)
        ok, a_exec = self.shield(self.p, self.b, a)
        ok |= ~act
        a_exec = np.where(act, a_exec, HOVER)
        if self.reward == "expected":
            data = self.world.step_data[self.p, a_exec]
        else:
            w = self.world
            idx = w.point_index[self.p, a_exec]  # (n, S)
            g = w.mean_gain_db[idx] + w.sigma_db[idx] * self.rng.standard_normal(idx.shape + (w.n_nodes,))
            data = rate_from_snr_db(w.radio.snr_db(g)).mean(axis=(1, 2))
        reward = np.where(act, data - self.safety.penalty * ~ok, 0.0)
        p, b = mdp.step(self.world.lattice, self.p, self.b, a_exec)
        self.p, self.b = p, np.where(act, b, self.b)  # inactive episodes hover in place at no cost
        return self.obs(), reward, self.b == 0, a_exec, ~ok


    def shield(self, p, b, a) -> tuple[np.ndarray, np.ndarray]:
        """Whether each chosen action is safe, and the action flown (the safety controller's, where not)."""
        ok = self.safety.safe[p, b, a]
        return ok, np.where(ok, a, self.safety.fallback[p])

    def expected_reward(self, p, b, a) -> np.ndarray:
        """The reward of choosing a at (p, b) in this world with expected data: E[C] minus the penalty."""
        ok, a_exec = self.shield(p, b, a)
        return self.world.step_data[p, a_exec] - self.safety.penalty * ~ok

    def decode(self, obs) -> tuple[np.ndarray, np.ndarray]:
        """Lattice index and half-unit battery of observations (the inverse of ``obs``)."""
        obs = np.asarray(obs)
        lat = self.world.lattice
        ij = np.rint((obs[:, :2].astype(np.float64) * np.asarray(self.world.city.size) - np.asarray(lat.start))
                     / lat.step).astype(int)
        b = np.rint(obs[:, 2].astype(np.float64) * self.world.battery_half).astype(int)
        return lat.index_ij(ij[:, 0], ij[:, 1]), b
