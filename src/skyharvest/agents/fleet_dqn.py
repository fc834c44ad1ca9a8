"""The fleet's DQN methods (docs/model.md section 15) on ``fleet_env.FleetHarvestEnv``.

- ``FleetIQL``: independent Q-learning, one DQN per UAV, each trained on its own real transitions only
  (epsilon-greedy real flights, gradient steps after every real step): the multi-agent baseline.
- ``FleetModelAidedDQN``: Algorithm 1 for a fleet. One DQN shared by all UAVs (parameter sharing: the
  observation's one-hot says which UAV it flies), trained with centralized simulated episodes in the
  learned fleet (``learned_fleet()``, expected rewards) after every real flight, on the simulated and the
  real replay together; the real flights are greedy. The simulated budget is ``cfg.model``'s
  (``sim_schedule``: fixed ``sim_episodes``, or adaptive between ``sim_min_episodes`` and
  ``sim_max_episodes`` until the greedy joint flight is within ``sim_tolerance`` of the learned fleet's
  best plan, with that plan's flight replayed every batch when ``sim_demonstrations``).

Both see the raw 4n observation encoded per UAV block by ``features.ObsEncoder`` (``cfg.obs_encoding``:
the one-hot encodings a small MLP fits much faster), and are scored by the greedy joint flight in the TRUE
fleet (``evaluation_actions``: the executed actions, as ``Fleet.fly`` replays them).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..fleet import Fleet
from ..fleet_env import FleetHarvestEnv
from ..fleet_planner import best_plan
from .algorithm1 import sim_gap
from .buffers import ReplayBuffer
from .dqn import DQNAgent
from .dqn_method import update_from
from .features import ObsEncoder
from .schedules import count_episode, epsilon


class FleetEncoder:
    """The 4n observation as the network sees it: each UAV's [x, y, b] block encoded on its own lattice and
    battery (``ObsEncoder``), then the observing UAV's one-hot, unchanged."""

    def __init__(self, fleet: Fleet, kind: str):
        self.n = fleet.n
        self.blocks = [ObsEncoder(w, kind) for w in fleet.worlds]
        self.dim = sum(e.dim for e in self.blocks) + self.n

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        parts = [e(obs[..., 3 * u: 3 * u + 3]) for u, e in enumerate(self.blocks)]
        return np.concatenate(parts + [obs[..., 3 * self.n:]], axis=-1)


def _seed(seed: int, *key: int) -> int:
    """A derived integer seed: one independent stream per (seed, key), e.g. per UAV."""
    return int(np.random.SeedSequence([int(seed), *key]).generate_state(1)[0])


def _penalty(ctx) -> float:
    p = getattr(ctx, "penalty", None)
    if p is None:
        p = getattr(ctx.cfg, "penalty", None)
    return float(ctx.fleet.safeties[0].penalty if p is None else p)


def joint_flight(fleet: Fleet, choose, penalty: float = 1.0) -> list[list[int]]:
    """The executed actions per UAV of one joint flight through ``Fleet.step`` (expected rewards);
    ``choose(obs_dict) -> actions dict`` for the active UAVs."""
    env = FleetHarvestEnv(fleet, penalty=penalty, reward="expected")
    obs, _ = env.reset()
    executed = [[] for _ in range(fleet.n)]
    while env.agents:
        obs, _, _, _, infos = env.step(choose(obs))
        for a, info in infos.items():
            executed[env.agent_index[a]].append(info["action"])
        obs = {a: obs[a] for a in env.agents}
    return executed


def _live(obs: dict, env) -> dict:
    """The observations of the UAVs still flying (a context may also pass those that just landed)."""
    return {a: obs[a] for a in env.agents}


def _transitions(buffer_of, obs, actions, rewards, next_obs, terms) -> None:
    """Store every acting UAV's (o, chosen a, penalised r, o', done) in its buffer (``buffer_of(agent)``)."""
    for a, act in actions.items():
        buffer_of(a).add(obs[a], act, rewards[a], next_obs[a], terms[a])


class _FleetMethod:
    """What both methods share: the context, the encoder and the optional measurement log hook."""

    def __init__(self, ctx, log_step=None):
        self.ctx = ctx
        self.fleet: Fleet = ctx.fleet
        self.n = self.fleet.n
        self.penalty = _penalty(ctx)
        self.encoder = FleetEncoder(self.fleet, ctx.cfg.obs_encoding)
        self.obs_dim = 4 * self.n
        self.log_step = log_step
        self.index = {f"uav_{u}": u for u in range(self.n)}
        self.t = 0
        self.info: dict = {}

    def _on_step(self, e: int, store):
        """The on_step of real episode e: store the transitions, then the measurement log's hook (if any)."""
        log = self.log_step(e) if self.log_step is not None else None

        def on_step(obs, actions, rewards, next_obs, terms, infos):
            store(obs, actions, rewards, next_obs, terms)
            if log is not None:
                log(obs, actions, rewards, next_obs, terms, infos)
        return on_step

    def greedy_choose(self, obs: dict) -> dict:
        raise NotImplementedError

    def greedy_flight(self, fleet: Fleet) -> list[list[int]]:
        return joint_flight(fleet, self.greedy_choose, self.penalty)

    def evaluation_actions(self) -> list[list[int]]:
        """The greedy joint flight in the TRUE fleet, as executed (safety controllers and separation)."""
        return self.greedy_flight(self.fleet)

    def episode_info(self) -> dict:
        return dict(self.info)


class FleetIQL(_FleetMethod):
    """Independent DQN per UAV on real episodes only (``cfg.dqn``): UAV u's network, buffer and exploration
    are its own; t counts real episodes (epsilon schedule and target syncs, as ``StandardDQN``)."""

    def __init__(self, ctx, log_step=None, learned_fleet=None):
        super().__init__(ctx, log_step)  # learned_fleet: accepted for a uniform constructor, unused
        d = ctx.cfg.dqn
        self.agents = [DQNAgent(self.encoder.dim, d, _seed(ctx.seed, u)) for u in range(self.n)]
        self.buffers = [ReplayBuffer(d.buffer_size, self.obs_dim) for _ in range(self.n)]

    def _act(self, obs: dict, eps: float) -> dict:
        return {a: int(self.agents[self.index[a]].act(self.encoder(o)[None], eps)[0]) for a, o in obs.items()}

    def greedy_choose(self, obs: dict) -> dict:
        return {a: int(self.agents[self.index[a]].greedy(self.encoder(o)[None])[0]) for a, o in obs.items()}

    def real_episode(self, e: int) -> None:
        d = self.ctx.cfg.dqn
        eps = epsilon(self.t, d.eps_start, d.eps_final, d.kappa)

        def store(obs, actions, rewards, next_obs, terms):
            _transitions(lambda a: self.buffers[self.index[a]], obs, actions, rewards, next_obs, terms)
            for a in actions:
                u = self.index[a]
                if len(self.buffers[u]) >= d.learning_starts:
                    for _ in range(d.updates_per_step):
                        update_from(self.agents[u], [self.buffers[u]], self.encoder)

        self.ctx.fly_real(lambda obs, env: self._act(_live(obs, env), eps), self._on_step(e, store))
        t = self.t
        for agent in self.agents:
            self.t = count_episode(agent, t)
        self.info = {"epsilon": float(eps)}

    def state_dict(self) -> dict:
        return {"agents": [a.state_dict() for a in self.agents], "buffers": [b.state_dict() for b in self.buffers],
                "t": self.t, "info": dict(self.info)}

    def load_state_dict(self, d: dict) -> None:
        for a, s in zip(self.agents, d["agents"], strict=True):
            a.load_state_dict(s)
        for b, s in zip(self.buffers, d["buffers"], strict=True):
            b.load_state_dict(s)
        self.t, self.info = int(d["t"]), dict(d["info"])


class FleetModelAidedDQN(_FleetMethod):
    """One DQN for every UAV (``cfg.dqn`` with ``cfg.model.gamma``), a real buffer and a simulated one.

    Each real episode (Algorithm 1's order): fly the greedy joint policy for real (``real_epsilon``: an
    optional exploration rate for it), logging the measurements (``log_step(e)``); then ask
    ``learned_fleet()`` for the fleet learned so far (None: nothing learned yet, no simulated phase) and
    train in it. A learned fleet available before the first flight (a prior) is trained in first.
    With ``model.relabel`` the simulated buffer is emptied at each simulated phase: its expected rewards
    depend on the other UAVs' actions, which a per-UAV transition does not hold, so they cannot be
    recomputed in a new learned fleet.
    """

    def __init__(self, ctx, learned_fleet=None, log_step=None, real_epsilon: float = 0.0):
        super().__init__(ctx, log_step)
        if learned_fleet is None:
            raise ValueError("learned_fleet: FleetModelAidedDQN needs a callable returning the learned Fleet")
        if not 0 <= real_epsilon <= 1:
            raise ValueError(f"real_epsilon: must be in [0, 1] (got {real_epsilon})")
        self.learned_fleet = learned_fleet
        self.real_epsilon = float(real_epsilon)
        m, d = ctx.cfg.model, ctx.cfg.dqn
        self.agent = DQNAgent(self.encoder.dim, replace(d, gamma=m.gamma), _seed(ctx.seed, 0))
        self.real_buffer = ReplayBuffer(d.buffer_size, self.obs_dim)
        self.sim_buffer = ReplayBuffer(d.buffer_size, self.obs_dim)
        self.simulated = False  # whether any simulated phase ran (a prior is trained in before flight 1)

    def _batch_act(self, obs: dict, eps: float | None) -> dict:
        names = list(obs)
        if not names:
            return {}
        x = self.encoder(np.stack([obs[a] for a in names]))
        acts = self.agent.greedy(x) if eps is None else self.agent.act(x, eps)
        return {a: int(v) for a, v in zip(names, acts)}

    def greedy_choose(self, obs: dict) -> dict:
        return self._batch_act(obs, None)

    def real_episode(self, e: int) -> None:
        if not self.simulated:
            prior = self.learned_fleet()
            if prior is not None:
                self._simulate(prior)
        self.t = count_episode(self.agent, self.t)  # line 5
        eps = self.real_epsilon if self.real_epsilon > 0 else None
        store = lambda *step: _transitions(lambda a: self.real_buffer, *step)  # noqa: E731
        self.ctx.fly_real(lambda obs, env: self._batch_act(_live(obs, env), eps), self._on_step(e, store))
        self.info = {"learned": False}
        fleet = self.learned_fleet()
        if fleet is not None:
            self._simulate(fleet)

    # ---- the simulated phase --------------------------------------------------------------------
    def _simulate(self, fleet: Fleet) -> None:
        m = self.ctx.cfg.model
        self.simulated = True
        if m.relabel:
            self.sim_buffer.pos = self.sim_buffer.size = 0
        plan = best_plan(fleet)  # the yardstick runs score against: its plan is the demonstration
        envs = [FleetHarvestEnv(fleet, penalty=self.penalty, reward="expected") for _ in range(m.sim_parallel)]
        value = lambda: fleet.fly(self.greedy_flight(fleet)).expected_data  # noqa: E731
        if m.sim_schedule == "fixed":
            self._train(envs, m.sim_episodes, m.sim_sync_steps)
            done, greedy = m.sim_episodes, value()
        else:
            demo = self._demonstration(fleet, plan.actions) if m.sim_demonstrations else None
            done = 0
            while True:
                if done >= m.sim_min_episodes or done >= m.sim_max_episodes:
                    greedy = value()
                    if sim_gap(greedy, plan.best_expected_data) <= m.sim_tolerance or done >= m.sim_max_episodes:
                        break
                if demo is not None:
                    for step in demo:
                        _transitions(lambda a: self.sim_buffer, *step)
                n = min(len(envs), m.sim_max_episodes - done)
                self._train(envs[:n], n, m.sim_sync_steps)
                done += n
        gap = sim_gap(greedy, plan.best_expected_data)
        self.info = {"learned": True, "sim_episodes": int(done), "sim_gap": gap,
                     "sim_converged": bool(gap <= m.sim_tolerance), "learned_best": float(plan.best_expected_data)}

    def _demonstration(self, fleet: Fleet, actions) -> list[tuple]:
        """The transitions of the plan's joint flight in ``fleet`` (expected rewards): one per step."""
        env = FleetHarvestEnv(fleet, penalty=self.penalty, reward="expected")
        obs, _ = env.reset()
        steps, t = [], 0
        while env.agents:
            acts = {a: int(actions[env.agent_index[a]][t]) for a in env.agents}
            nxt, r, term, _, _ = env.step(acts)
            steps.append((obs, acts, r, nxt, term))
            obs, t = {a: nxt[a] for a in env.agents}, t + 1
        return steps

    def _train(self, envs: list[FleetHarvestEnv], episodes: int, sync_steps: int) -> None:
        """``episodes`` simulated epsilon-greedy joint episodes, ``len(envs)`` at a time, one batched action
        choice per joint step and ``updates_per_step`` gradient steps on the simulated and real replay."""
        d, agent = self.agent.cfg, self.agent
        buffers = [self.sim_buffer, self.real_buffer]
        left = episodes
        while left > 0:
            batch = envs[:min(len(envs), left)]
            obs = [env.reset()[0] for env in batch]
            eps = epsilon(self.t, d.eps_start, d.eps_final, d.kappa)
            while any(env.agents for env in batch):
                live = [k for k, env in enumerate(batch) if env.agents]
                keys = [(k, a) for k in live for a in batch[k].agents]
                x = self.encoder(np.stack([obs[k][a] for k, a in keys]))
                acts = agent.act(x, eps)
                joint = {k: {} for k in live}
                for (k, a), v in zip(keys, acts):
                    joint[k][a] = int(v)
                for k in live:
                    nxt, r, term, _, _ = batch[k].step(joint[k])
                    _transitions(lambda a: self.sim_buffer, obs[k], joint[k], r, nxt, term)
                    obs[k] = {a: nxt[a] for a in batch[k].agents}
                    if not batch[k].agents:
                        self.t = count_episode(agent, self.t)
                # learning_starts is the first warm-up only: an emptied simulated buffer (relabel) does not pause
                if agent.gradient_steps or sum(len(b) for b in buffers) >= d.learning_starts:
                    for _ in range(d.updates_per_step):
                        update_from(agent, buffers, self.encoder)
                        if sync_steps and agent.gradient_steps % sync_steps == 0:
                            agent.sync_target()
            left -= len(batch)

    def state_dict(self) -> dict:
        return {"agent": self.agent.state_dict(), "real_buffer": self.real_buffer.state_dict(),
                "sim_buffer": self.sim_buffer.state_dict(), "t": self.t, "simulated": self.simulated,
                "info": dict(self.info)}

    def load_state_dict(self, d: dict) -> None:
        self.agent.load_state_dict(d["agent"])
        self.real_buffer.load_state_dict(d["real_buffer"])
        self.sim_buffer.load_state_dict(d["sim_buffer"])
        self.t, self.simulated, self.info = int(d["t"]), bool(d["simulated"]), dict(d["info"])

