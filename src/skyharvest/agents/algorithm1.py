"""Algorithm 1 of the paper: the model-aided DQN (method ``model-aided``), top to bottom.

Each real episode: (1) fly the greedy policy in the real world, validated by the safety controller; (2)
learn the world from every measurement so far (``WorldModel``: channel network + PSO localization); (3)
train the DQN in the learned world by simulated epsilon-greedy episodes, sampling from the simulated and
the real buffers together. Only real episodes count as samples.

Beyond the paper: exploring real flights while the learned world is uncertain (``world_model``); and
simulated training until the greedy flight is within ``sim_tolerance`` of the learned world's DP optimum
(``sim_schedule = "adaptive"``; the paper's fixed I is ``"fixed"``), with that optimum's flight replayed
among the simulated episodes (``sim_demonstrations``), on simulated transitions whose rewards are
recomputed in each new learned world (``relabel``), discounted by ``model.gamma`` (near 1: a
0.99-discounted optimum can be further from the DP optimum than ``sim_tolerance``), with extra target
syncs every ``sim_sync_steps`` gradient steps. ``episode_info`` reports ``sim_gap`` and ``sim_converged``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..planner import fly, optimal_plan
from ..vector_env import VectorHarvest
from ..mdp import COST_HALF
from .buffers import ReplayBuffer
from .context import OBS_DIM, RunContext
from .dqn import DQNAgent
from .dqn_method import DQNMethod, update_from
from .evaluate import greedy_rollout
from .features import ObsEncoder
from .replanning import Replanner, in_flight_on
from .schedules import count_episode, epsilon
from .world_model import WorldModel, delegated


class ModelAidedDQN(DQNMethod):
    """Algorithm 1, line by line: a DQN (agent, real buffer B, episode count t), a learned world
    (``world_model``), a simulated buffer and the simulated world's RNG."""

    log = delegated("log")
    learner = delegated("learner")
    learned_world = delegated("learned_world")
    explore_plan = delegated("explore_plan")

    def __init__(self, ctx: RunContext):
        # Its TD targets use model.gamma (0.999), not dqn.gamma: the DP optimum it trains towards is undiscounted;
        # its gradient steps (all simulated) the model's batch size and steps per joint step.
        m = ctx.cfg.model
        super().__init__(ctx, ObsEncoder(ctx.world, ctx.cfg.obs_encoding),
                         replace(ctx.cfg.dqn, gamma=m.gamma, batch_size=m.sim_batch_size,
                                 updates_per_step=m.sim_updates_per_step))
        self.world_model = WorldModel(ctx)
        self.info: dict = {}
        self.sim_buffer = ReplayBuffer(ctx.cfg.dqn.buffer_size, OBS_DIM)
        self.sim_rng = np.random.default_rng([ctx.seed, 1])
        self.replanner = Replanner(ctx, lambda: self.log, lambda: self.learned_world) if in_flight_on(ctx, False) else None

    def real_episode(self, e: int) -> None:
        agent, m = self.agent, self.ctx.cfg.model
        if self.world_model.learns_prior_first(e):  # a prior campaign: train in its learned world first
            self._learn()
            self._simulate()
        self._tick()  # line 5 (theta does not change in phases 1-2, so syncing here or after them is the same)
        # 1) Real-world experiment: the greedy policy, validated by the safety controller (lines 7-15), or
        # an exploring flight while the learned world is uncertain.
        store, log = self._store(self.real_buffer), self.world_model.log_step(e)

        def on_step(*step):
            store(*step)
            log(*step)

        self.info = {"explored": self.explore_plan is not None and self.replanner is None}
        if self.replanner is not None:  # beyond the paper: the real flight learns and replans in flight
            self.replanner.fly(on_step)
        elif self.explore_plan is not None:
            self.ctx.fly_plan(self.explore_plan, on_step)
        elif e == 1 and m.first_flight == "random-safe":
            self.ctx.fly_random_safe(np.random.default_rng([self.ctx.seed, 2]), on_step)
        else:
            self.ctx.fly_real(lambda o: agent.greedy(self.encoder(o)[None])[0], on_step)
        # 2) Learning the environment: channel and localization (lines 16-18).
        self._learn()
        # 3) Simulated-world experiments with epsilon-greedy exploration (lines 19-38).
        self._simulate()

    def _learn(self) -> None:
        self.world_model.learn()

    def _simulate(self) -> None:
        m = self.ctx.cfg.model
        vec = VectorHarvest(self.learned_world, m.sim_parallel, self.ctx.penalty, m.sim_reward, self.sim_rng)
        if m.relabel:
            relabel(self.sim_buffer, vec)
        world = self.learned_world
        best = optimal_plan(world, vec.safety)
        value = lambda: fly(world, greedy_rollout(  # noqa: E731
            lambda o: self.agent.greedy(self.encoder(o)), world, vec.safety), vec.safety).expected_data
        if m.sim_schedule == "fixed":
            self.t = train_in_world(self.agent, vec, m.sim_episodes, self.sim_buffer, [self.real_buffer], self.t,
                                    self.encoder)
            sims, greedy = m.sim_episodes, value()
        else:
            demo = demonstration(vec, best.actions) if m.sim_demonstrations else None
            self.t, sims, greedy = train_until_near_optimal(
                self.agent, vec, self.sim_buffer, [self.real_buffer], self.t, self.encoder, value,
                best.expected_data, m.sim_min_episodes, m.sim_max_episodes, m.sim_tolerance, demo, m.sim_sync_steps)
        self.info["sim_episodes"] = int(sims)
        # How far the greedy flight is from the learned world's optimum after the simulated phase.
        self.info["sim_gap"] = sim_gap(greedy, best.expected_data)
        self.info["sim_converged"] = bool(self.info["sim_gap"] <= m.sim_tolerance)
        self._plan_exploration()

    def _plan_exploration(self) -> None:
        self.info.update(self.world_model.plan_exploration())

    def episode_info(self) -> dict:
        return dict(self.info)

    def localization_error(self):
        return self.world_model.localization_error()

    def estimated_positions(self):
        return self.world_model.estimated_positions()

    def measurement_log(self):
        return self.world_model.measurement_log()

    def state_dict(self) -> dict:
        return {**super().state_dict(), "sim_buffer": self.sim_buffer.state_dict(),
                "sim_rng": self.sim_rng.bit_generator.state, **self.world_model.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        if self.replanner is not None:
            self.replanner.reset()
        super().load_state_dict(d)
        self.sim_buffer.load_state_dict(d["sim_buffer"])
        self.sim_rng.bit_generator.state = d["sim_rng"]
        self.world_model.load_state_dict(d)


# ---- the simulated phase (lines 19-38) -----------------------------------------------------------------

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
