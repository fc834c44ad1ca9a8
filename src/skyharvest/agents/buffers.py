"""Replay buffers: a ring of (s, a, r, s', terminal) and uniform sampling over the union of several."""

from __future__ import annotations

import numpy as np


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int):
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.reward = np.zeros(capacity, np.float32)
        self.terminal = np.zeros(capacity, np.float32)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, terminal) -> None:
        """Add one transition or a batch (leading axis)."""
        obs = np.asarray(obs, np.float32).reshape(-1, self.obs.shape[1])
        n = len(obs)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.next_obs[idx] = np.asarray(next_obs, np.float32).reshape(n, -1)
        self.action[idx] = np.asarray(action).reshape(n)
        self.reward[idx] = np.asarray(reward, np.float32).reshape(n)
        self.terminal[idx] = np.asarray(terminal, np.float32).reshape(n)
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def take(self, idx: np.ndarray) -> tuple[np.ndarray, ...]:
        return self.obs[idx], self.action[idx], self.reward[idx], self.next_obs[idx], self.terminal[idx]

    def state_dict(self) -> dict:
        # The ring fills from slot 0, so the filled slots are always [0, size).
        n = self.size
        return {"capacity": self.capacity, "pos": self.pos, "size": n, **{k: getattr(self, k)[:n].copy() for k in _KEYS}}

    def load_state_dict(self, d: dict) -> None:
        if int(d["capacity"]) != self.capacity:
            raise ValueError("replay buffer capacity does not match the checkpoint")
        self.pos, self.size = int(d["pos"]), int(d["size"])
        for k in _KEYS:
            getattr(self, k)[: self.size] = np.asarray(d[k])


_KEYS = ("obs", "next_obs", "action", "reward", "terminal")


def sample_union(buffers: list[ReplayBuffer], n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """n transitions drawn uniformly from the union of the buffers (Algorithm 1, line 31)."""
    sizes = np.array([len(b) for b in buffers])
    total = int(sizes.sum())
    if total == 0:
        raise ValueError("cannot sample from empty buffers")
    flat = rng.integers(0, total, size=n)
    which = np.searchsorted(np.cumsum(sizes), flat, side="right")
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    parts = [buffers[k].take(flat[which == k] - offsets[k]) for k in range(len(buffers))]
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(5))
