"""Simulated experience (Algorithm 1, phase 3): epsilon-greedy episodes in a world, training as they go."""

from __future__ import annotations

import numpy as np

from ..planner import fly
from ..vector_env import VectorHarvest
from ..world import COST_HALF
from .buffers import ReplayBuffer, sample_union
from .dqn import DQNAgent
from .schedules import count_episode, epsilon


def update_from(agent: DQNAgent, buffers: list[ReplayBuffer], encode) -> float:
    """One gradient step on M transitions drawn uniformly from the union of the buffers.

    Buffers hold the environment's raw observations; they are encoded here, at sampling time, so a
    checkpointed buffer stays small whatever the encoder.
    """
    obs, action, reward, next_obs, terminal = sample_union(buffers, agent.cfg.batch_size, agent.rng)
    both = encode(np.concatenate([obs, next_obs]))  # one call: the encoder's cost is mostly per call
    return agent.update((both[: len(obs)], action, reward, both[len(obs):], terminal))


def relabel(buffer: ReplayBuffer, vec: VectorHarvest) -> None:
    """Recompute every stored simulated reward in ``vec``'s world: rewards with expected data are a pure
    function of (state, chosen action) there, so transitions from earlier learned worlds stay usable."""
    n = len(buffer)
    if n:
        p, b = vec.decode(buffer.obs[:n])
        buffer.reward[:n] = vec.expected_reward(p, b, buffer.action[:n])


def demonstration(vec: VectorHarvest, actions) -> tuple[np.ndarray, ...]:
    """The transitions (obs, action, reward, next_obs, terminal) of flying ``actions`` from the start in
    ``vec``'s world with expected rewards: a simulated episode, only not an epsilon-greedy one."""
    flight = fly(vec.world, actions, vec.safety)
    a = np.asarray(flight.executed, dtype=int)
    battery = vec.world.battery_half - np.r_[0, np.cumsum(COST_HALF[a])]  # before each step, and at the end
    ps, bs, nxt_p, nxt_b = flight.cells[:-1], battery[:-1], flight.cells[1:], battery[1:]
    return (vec.obs_at(ps, bs), a, vec.expected_reward(ps, bs, a),
            vec.obs_at(nxt_p, nxt_b), (nxt_b == 0).astype(np.float32))


def sim_gap(value: float, optimum: float) -> float:
    """1 - value / optimum, the greedy flight's shortfall in a world (0 when the optimum collects nothing);
    never below 0: no flight beats the exact optimum, only rounding does."""
    return max(0.0, 1.0 - value / optimum) if optimum > 0 else 0.0


def train_until_near_optimal(agent: DQNAgent, vec: VectorHarvest, sim_buffer: ReplayBuffer,
                             extra_buffers: list[ReplayBuffer], t0: int, encode, greedy_value, optimum: float,
                             min_episodes: int, max_episodes: int, tolerance: float,
                             demo: tuple[np.ndarray, ...] | None = None, sync_steps: int = 0
                             ) -> tuple[int, int, float]:
    """Simulated training in batches of ``vec.n`` episodes until the greedy flight's value in the world
    (``greedy_value()``) is within ``tolerance`` of its optimum, between ``min_episodes`` and
    ``max_episodes``. ``demo``: transitions (``demonstration``) added to the simulated buffer before every
    batch, so the optimum's path is in the replay however rarely epsilon-greedy flies it. ``sync_steps``:
    see ``train_in_world``. Returns the new t, the simulated episodes run and the value of the greedy flight
    it stopped with (measured after the last batch, also when ``max_episodes`` ends it)."""
    t, done = t0, 0
    while True:
        if done >= min_episodes or done >= max_episodes:
            value = greedy_value()
            if sim_gap(value, optimum) <= tolerance or done >= max_episodes:
                break
        if demo is not None:
            sim_buffer.add(*demo)
        n = min(vec.n, max_episodes - done)
        t = train_in_world(agent, vec, n, sim_buffer, extra_buffers, t, encode, sync_steps)
        done += n
    return t, done, float(value)


def train_in_world(agent: DQNAgent, vec: VectorHarvest, episodes: int, sim_buffer: ReplayBuffer,
                   extra_buffers: list[ReplayBuffer], t0: int, encode, sync_steps: int = 0) -> int:
    """Run ``episodes`` simulated episodes, ``vec.n`` at a time, training after every joint step.

    Each gradient step samples M transitions uniformly from the simulated buffer and the extra (real)
    buffers together. ``t`` counts episodes as in Algorithm 1: epsilon decays with it, and the target net
    is synced whenever it reaches a multiple of N_target (``schedules.count_episode``). Returns the new t.

    ``sync_steps`` > 0 also syncs the target every that many gradient steps (the agent's count, so resuming
    keeps the phase). The episodes of a batch end together, at its end, so the episode rule alone syncs in
    its last joint steps only: every TD target of a batch bootstraps from one frozen net, and the value of a
    long flight (a long hover far from where it pays) moves back about one step per batch of ``vec.n``.
    """
    cfg = agent.cfg
    t = t0
    done_episodes = 0
    buffers = [sim_buffer, *extra_buffers]
    while done_episodes < episodes:
        n = min(vec.n, episodes - done_episodes)
        obs = vec.reset()
        active = np.arange(vec.n) < n
        eps = epsilon(t, cfg.eps_start, cfg.eps_final, cfg.kappa)
        while active.any():
            a = agent.act(encode(obs), eps)
            next_obs, r, term, _, _ = vec.step(a, active)
            idx = np.flatnonzero(active)
            sim_buffer.add(obs[idx], a[idx], r[idx], next_obs[idx], term[idx])
            if sum(len(b) for b in buffers) >= cfg.learning_starts:
                for _ in range(cfg.updates_per_step):
                    update_from(agent, buffers, encode)
                    if sync_steps and agent.gradient_steps % sync_steps == 0:
                        agent.sync_target()
            for _ in range(int((active & term).sum())):
                t = count_episode(agent, t)
            active &= ~term
            obs = next_obs
        done_episodes += n
    return t
