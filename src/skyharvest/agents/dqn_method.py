"""The part every DQN-based method shares: an agent, an observation encoder, the real buffer B and the
gradient step on samples from several buffers (Algorithm 1, lines 31-35)."""

from __future__ import annotations

import numpy as np

from .buffers import ReplayBuffer, sample_union
from ..settings import DQNConfig
from .context import OBS_DIM, RunContext
from .dqn import DQNAgent
from .evaluate import greedy_rollout
from .schedules import count_episode


def update_from(agent: DQNAgent, buffers: list[ReplayBuffer], encode) -> float:
    """One gradient step on M transitions drawn uniformly from the union of the buffers.

    Buffers hold the environment's raw observations; they are encoded here, at sampling time, so a
    checkpointed buffer stays small whatever the encoder.
    """
    obs, action, reward, next_obs, terminal = sample_union(buffers, agent.cfg.batch_size, agent.rng)
    both = encode(np.concatenate([obs, next_obs]))  # one call: the encoder's cost is mostly per call
    return agent.update((both[: len(obs)], action, reward, both[len(obs):], terminal))


class DQNMethod:
    """An agent, an encoder and the real buffer B; ``t`` counts episodes (real and simulated) as in
    Algorithm 1. Learns no world: no estimates, no measurement log, no extra curve fields."""

    def __init__(self, ctx: RunContext, encoder, dqn: DQNConfig | None = None, network=None):
        self.ctx = ctx
        self.encoder = encoder
        d = dqn or ctx.cfg.dqn
        self.agent = DQNAgent(encoder.dim, d, ctx.seed, network=network)
        self.real_buffer = ReplayBuffer(d.buffer_size, OBS_DIM)  # raw observations, encoded when sampled
        self.t = 0

    def greedy_chosen(self) -> list[int]:
        return greedy_rollout(lambda o: self.agent.greedy(self.encoder(o)), self.ctx.world, self.ctx.safety)

    def evaluation_actions(self) -> list[int]:
        return self.greedy_chosen()

    def _store(self, buffer: ReplayBuffer):
        def on_step(obs, a, r, next_obs, term, info):
            # The agent's chosen action and the penalised reward, even when the controller overrode it.
            buffer.add(obs, a, r, next_obs, term)
        return on_step

    def _tick(self) -> None:
        self.t = count_episode(self.agent, self.t)

    def episode_info(self) -> dict:
        return {}

    def localization_error(self):
        return None

    def estimated_positions(self):
        return None

    def measurement_log(self):
        return None

    def state_dict(self) -> dict:
        return {"agent": self.agent.state_dict(), "real_buffer": self.real_buffer.state_dict(), "t": self.t}

    def load_state_dict(self, d: dict) -> None:
        self.agent.load_state_dict(d["agent"])
        self.real_buffer.load_state_dict(d["real_buffer"])
        self.t = int(d["t"])
