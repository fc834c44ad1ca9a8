"""Deep Q-learning (paper section III, eq. 14): online and target networks, Adam, TD targets.

Readable top to bottom: ``act`` picks actions (epsilon-greedy, or Boltzmann sampling as in Bayerlein
et al. 2020), ``td_target`` and ``update`` are one gradient step (soft target update if ``tau`` > 0),
``sync_target`` copies the online net. Buffers and the training loops live elsewhere.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .._torch_eager import eager_optimizers, step
from ..mdp import N_ACTIONS
from ..settings import DQNConfig
from .networks import QNetwork


class DQNAgent:
    def __init__(self, obs_dim: int, cfg: DQNConfig, seed: int, n_actions: int = N_ACTIONS, network=None):
        """``network()`` builds the Q-network (default: the paper's MLP on ``obs_dim`` inputs)."""
        self.cfg = cfg
        self.n_actions = n_actions
        torch.manual_seed(seed)
        network = network or (lambda: QNetwork(obs_dim, n_actions, cfg.hidden))
        self.q = network()
        self.q_target = network()
        self.q_target.load_state_dict(self.q.state_dict())
        eager_optimizers()
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=cfg.lr, amsgrad=cfg.amsgrad, fused=True)
        self._params = list(self.q.parameters())  # walked every step: a module traversal costs more than the math
        self.rng = np.random.default_rng(seed)  # exploration and replay sampling
        self.gradient_steps = 0

    @torch.no_grad()
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        return self.q(torch.as_tensor(np.asarray(obs, np.float32))).numpy()

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """argmax_a Q(s, a); ties go to the lowest action index."""
        return self.q_values(obs).argmax(axis=-1)

    def act(self, obs: np.ndarray, eps: float) -> np.ndarray:
        """Epsilon-greedy over all five actions, or softmax(Q / temperature) sampling (``eps`` unused).

        The safety controller validates the actions afterwards.
        """
        obs = np.atleast_2d(obs)
        if self.cfg.exploration == "softmax":
            q = self.q_values(obs).astype(np.float64) / self.cfg.temperature
            p = np.exp(q - q.max(axis=1, keepdims=True))
            cdf = np.cumsum(p / p.sum(axis=1, keepdims=True), axis=1)
            u = self.rng.random((len(q), 1))
            return np.minimum((u > cdf).sum(axis=1), self.n_actions - 1)
        a = self.greedy(obs)
        explore = self.rng.random(len(a)) < eps
        a[explore] = self.rng.integers(0, self.n_actions, int(explore.sum()))
        return a

    def td_target(self, reward, next_obs, terminal, q_next_online=None) -> torch.Tensor:
        """y = r if terminal, else r + gamma max_a Q_target(s', a), or with double DQN
        r + gamma Q_target(s', argmax_a Q(s', a)) (``q_next_online``: Q(s', .) if already computed)."""
        with torch.no_grad():
            q_next = self.q_target(next_obs)
            if self.cfg.double_dqn:
                q_online = self.q(next_obs) if q_next_online is None else q_next_online
                best = q_online.argmax(dim=1, keepdim=True)
                boot = q_next.gather(1, best).squeeze(1)
            else:
                boot = q_next.max(dim=1).values
            return reward + self.cfg.gamma * (1.0 - terminal) * boot

    def update(self, batch) -> float:
        """One Adam step on the mean squared TD error of a batch (obs, action, reward, next_obs, terminal)."""
        obs, action, reward, next_obs, terminal = (torch.as_tensor(x) for x in batch)
        if self.cfg.double_dqn:  # one online pass over s and s' together (fewer, larger tensor ops)
            q_all = self.q(torch.cat([obs, next_obs]))
            q_s = q_all[: len(obs)]
            y = self.td_target(reward, next_obs, terminal, q_all[len(obs):].detach())
        else:
            q_s = self.q(obs)
            y = self.td_target(reward, next_obs, terminal)
        q = q_s.gather(1, action.view(-1, 1)).squeeze(1)
        loss = F.mse_loss(q, y)
        for p in self._params:
            p.grad = None
        loss.backward()
        if self.cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(self._params, self.cfg.grad_clip)
        step(self.optimizer)
        self.gradient_steps += 1
        if self.cfg.tau > 0:
            self.soft_update(self.cfg.tau)
        return float(loss.detach())

    def sync_target(self) -> None:
        self.q_target.load_state_dict(self.q.state_dict())

    @torch.no_grad()
    def soft_update(self, tau: float) -> None:
        """theta_target <- tau theta + (1 - tau) theta_target (Bayerlein et al. 2020, after every step)."""
        for target, online in zip(self.q_target.parameters(), self.q.parameters()):
            target.lerp_(online, tau)

    def state_dict(self) -> dict:
        return {"q": self.q.state_dict(), "q_target": self.q_target.state_dict(),
                "optimizer": self.optimizer.state_dict(), "rng": self.rng.bit_generator.state,
                "gradient_steps": self.gradient_steps}

    def load_state_dict(self, d: dict) -> None:
        self.q.load_state_dict(d["q"])
        self.q_target.load_state_dict(d["q_target"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.rng.bit_generator.state = d["rng"]
        self.gradient_steps = int(d["gradient_steps"])
