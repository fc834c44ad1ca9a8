"""The methods a training run can use; each flies one real episode at a time and says what to score.

- ``model-aided``: Algorithm 1 of the paper — a real flight, learn the world from the measurement log
  (channel network + PSO localization), then simulated epsilon-greedy episodes in the learned world,
  training on samples from the real and simulated buffers together.
- ``dqn``: the standard DQN baseline (paper section III), trained only by real episodes, on our one-hot
  encoding of the state (``obs_encoding``): the strong baseline.
- ``dqn-raw``: the same on the raw state (x / Lx, y / Ly, b / b_max): the paper-faithful baseline.
- ``map-dqn``: the map-based baseline as the paper compares it (Bayerlein et al. 2020): double DQN with
  conv layers on UAV-centred global and local maps holding the true mixed radio map (perfect knowledge).
- ``map-dqn-mlp``: ablation — the one-hot state plus crops of the radio map, fed to the DQN's MLP.
- ``model-aided-dp``: beyond the paper — after each real flight, plan the exact optimum of the learned
  world by dynamic programming and fly it next.

A method has ``real_episode(e)``, ``evaluation_actions()``, ``state_dict()`` / ``load_state_dict()``
and optionally ``localization_error()`` / ``estimated_positions()``; ``train`` does the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..env import DataHarvestEnv
from ..errors import SkyharvestError
from ..planner import optimal_plan
from ..safety import SafetyController
from ..vector_env import VectorHarvest
from .buffers import ReplayBuffer
from .cnn import MapQNetwork
from .config import DQNConfig, TrainConfig
from .dqn import DQNAgent
from .evaluate import greedy_rollout
from .features import ObsEncoder
from .map_features import MapObsEncoder
from .map_obs import MapObservation, known_city
from .schedules import epsilon
from .simulate import train_in_world, update_from

METHODS = ("model-aided", "dqn", "dqn-raw", "map-dqn", "map-dqn-mlp", "model-aided-dp")
OBS_DIM = 3  # the environment's observation [x/Lx, y/Ly, b/b_max]


@dataclass
class RunContext:
    """What every method shares: the scenario, the true world (real flights, scoring) and the seed."""

    scenario: object
    seed: int
    cfg: TrainConfig

    def __post_init__(self):
        self.world = self.scenario.world()
        self.penalty = self.scenario.penalty if self.cfg.penalty is None else self.cfg.penalty
        self.safety = SafetyController(self.world.lattice, self.world.battery_half, self.penalty)
        self.optimum = optimal_plan(self.world, self.safety).expected_data
        self.real_env = DataHarvestEnv(self.world, penalty=self.penalty, reward="sampled")
        self.real_env.reset(seed=self.seed)

    def fly_real(self, choose, on_step=None) -> list[int]:
        """One real-world episode; ``choose(obs) -> action``; ``on_step(obs, a, r, next_obs, term, info)``."""
        obs, _ = self.real_env.reset()
        chosen, term = [], False
        while not term:
            a = int(choose(obs))
            next_obs, r, term, _, info = self.real_env.step(a)
            if on_step is not None:
                on_step(obs, a, r, next_obs, term, info)
            chosen.append(a)
            obs = next_obs
        return chosen


class _DQNMethod:
    """The shared part of every DQN-based method: an agent, an encoder and the real buffer B."""

    def __init__(self, ctx: RunContext, encoder, dqn: DQNConfig | None = None, network=None):
        self.ctx = ctx
        self.encoder = encoder
        d = dqn or ctx.cfg.dqn
        self.agent = DQNAgent(encoder.dim, d, ctx.seed, network=network)
        self.real_buffer = ReplayBuffer(d.buffer_size, OBS_DIM)  # raw observations, encoded when sampled
        self.t = 0  # episodes so far (real and simulated), as in Algorithm 1

    def greedy_chosen(self) -> list[int]:
        return greedy_rollout(lambda o: self.agent.greedy(self.encoder(o)), self.ctx.world, self.ctx.safety)

    def _store(self, buffer: ReplayBuffer):
        def on_step(obs, a, r, next_obs, term, info):
            # The agent's chosen action and the penalised reward, even when the controller overrode it.
            buffer.add(obs, a, r, next_obs, term)
        return on_step

    def _tick(self) -> None:
        self.t += 1
        if self.agent.cfg.tau == 0 and self.t % self.agent.cfg.target_sync == 0:
            self.agent.sync_target()

    def localization_error(self):
        return None

    def estimated_positions(self):
        return None

    def state_dict(self) -> dict:
        return {"agent": self.agent.state_dict(), "real_buffer": self.real_buffer.state_dict(), "t": self.t}

    def load_state_dict(self, d: dict) -> None:
        self.agent.load_state_dict(d["agent"])
        self.real_buffer.load_state_dict(d["real_buffer"])
        self.t = int(d["t"])


class StandardDQN(_DQNMethod):
    """Trained only by real episodes: exploring flights, gradient steps on B after every step.

    ``encoding`` overrides the config's ``obs_encoding`` (``dqn-raw``); ``map_crops`` appends the radio
    map crops of ``map_features`` (``map-dqn-mlp``).
    """

    def __init__(self, ctx: RunContext, encoding: str | None = None, map_crops: bool = False):
        base = ObsEncoder(ctx.world, encoding or ctx.cfg.obs_encoding)
        super().__init__(ctx, MapObsEncoder(ctx.world, base) if map_crops else base)

    def real_episode(self, e: int) -> None:
        cfg, agent = self.agent.cfg, self.agent
        eps = epsilon(self.t, cfg.eps_start, cfg.eps_final, cfg.kappa)
        store = self._store(self.real_buffer)

        def on_step(obs, a, r, next_obs, term, info):
            store(obs, a, r, next_obs, term, info)
            if len(self.real_buffer) >= cfg.learning_starts:
                for _ in range(cfg.updates_per_step):
                    update_from(agent, [self.real_buffer], self.encoder)

        self.ctx.fly_real(lambda o: agent.act(self.encoder(o), eps)[0], on_step)
        self._tick()

    def evaluation_actions(self) -> list[int]:
        return self.greedy_chosen()


class MapDQN(StandardDQN):
    """Bayerlein et al. 2020 on our MDP: DDQN, soft target updates, softmax exploration, map CNN.

    Its settings are ``cfg.map_dqn``; its maps are built once from the true world (perfect knowledge)
    and the city map the UAV is given (``known_city``).
    """

    def __init__(self, ctx: RunContext):
        m = ctx.cfg.map_dqn
        maps = MapObservation(ctx.world, known_city(ctx.scenario), m.layers, m.local_size, m.global_scaling)
        local = torch.from_numpy(maps.local) if m.local_map else None  # one tensor, shared by both nets
        glob = torch.from_numpy(maps.global_) if m.global_map else None
        net = lambda: MapQNetwork(local, glob, n_scalars=1, conv_layers=m.conv_layers,  # noqa: E731
                                  conv_kernels=m.conv_kernels, kernel_size=m.conv_kernel_size, hidden=m.hidden)
        _DQNMethod.__init__(self, ctx, maps, m, net)

    def evaluation_actions(self) -> list[int]:
        if self.agent.cfg.deployed == "online":
            return self.greedy_chosen()
        target = self.agent.q_target

        def policy(o):
            with torch.no_grad():
                return target(torch.as_tensor(self.encoder(o))).argmax(dim=-1).numpy()

        return greedy_rollout(policy, self.ctx.world, self.ctx.safety)


class _ModelAided:
    """The learned world: the measurement log of every real flight and the learner that reads it."""

    def _init_learning(self, ctx: RunContext) -> None:
        from ..learn.learner import WorldLearner
        from ..learn.log import MeasurementLog

        self.log = MeasurementLog.for_scenario(ctx.scenario)
        self.learner = WorldLearner(ctx.scenario, seed=ctx.seed, config=ctx.cfg.learning)
        self.learned_world = None

    def _log_step(self, e: int):
        def on_step(obs, a, r, next_obs, term, info):
            m = info["measurements"]
            self.log.add_step(m["uav_xy"], m["gain_db"], flight=e)
        return on_step

    def _learn(self) -> None:
        self.learned_world = self.learner.update(self.log)

    def estimated_positions(self):
        est = self.learner.estimates
        return None if est is None else [[float(x), float(y)] for x, y in est]

    def localization_error(self):
        est = self.learner.estimates
        if est is None:
            return None
        unknown = ~self.ctx.world.known
        err = np.linalg.norm(est[unknown] - self.ctx.world.nodes_xy[unknown], axis=1)
        return [float(x) for x in err]

    def _learning_state(self) -> dict:
        return {"log": self.log.state_dict(), "learner": self.learner.state_dict()}

    def _load_learning_state(self, d: dict) -> None:
        from ..learn.log import MeasurementLog

        self.log = MeasurementLog.from_state_dict(d["log"])
        self.learner.load_state_dict(d["learner"])
        self.learned_world = self.learner.world()


class ModelAidedDQN(_ModelAided, _DQNMethod):
    """Algorithm 1, line by line."""

    def __init__(self, ctx: RunContext):
        super().__init__(ctx, ObsEncoder(ctx.world, ctx.cfg.obs_encoding))
        self._init_learning(ctx)
        self.sim_buffer = ReplayBuffer(ctx.cfg.dqn.buffer_size, OBS_DIM)
        self.sim_rng = np.random.default_rng([ctx.seed, 1])

    def real_episode(self, e: int) -> None:
        agent, m = self.agent, self.ctx.cfg.model
        self.t += 1  # line 5
        # 1) Real-world experiment: the greedy policy, validated by the safety controller (lines 7-15).
        store, log = self._store(self.real_buffer), self._log_step(e)

        def on_step(*step):
            store(*step)
            log(*step)

        if e == 1 and m.first_flight == "random-safe":
            rng = np.random.default_rng([self.ctx.seed, 2])
            choose = lambda o: rng.choice(np.flatnonzero(self.ctx.real_env.safe_action_mask()))  # noqa: E731
        else:
            choose = lambda o: agent.greedy(self.encoder(o)[None])[0]  # noqa: E731
        self.ctx.fly_real(choose, on_step)
        # 2) Learning the environment: channel and localization (lines 16-18).
        self._learn()
        # 3) Simulated-world experiments with epsilon-greedy exploration (lines 19-38).
        vec = VectorHarvest(self.learned_world, m.sim_parallel, self.ctx.penalty, m.sim_reward, self.sim_rng)
        self.t = train_in_world(agent, vec, m.sim_episodes, self.sim_buffer, [self.real_buffer], self.t,
                                self.encoder)

    def evaluation_actions(self) -> list[int]:
        return self.greedy_chosen()

    def state_dict(self) -> dict:
        return {**super().state_dict(), "sim_buffer": self.sim_buffer.state_dict(),
                "sim_rng": self.sim_rng.bit_generator.state, **self._learning_state()}

    def load_state_dict(self, d: dict) -> None:
        super().load_state_dict(d)
        self.sim_buffer.load_state_dict(d["sim_buffer"])
        self.sim_rng.bit_generator.state = d["sim_rng"]
        self._load_learning_state(d)


class ModelAidedPlanning(_ModelAided):
    """Fly, learn the world, plan its exact optimum by DP, fly that plan next (first flight: random safe)."""

    def __init__(self, ctx: RunContext):
        self.ctx = ctx
        self._init_learning(ctx)
        self.plan: list[int] | None = None
        self.rng = np.random.default_rng([ctx.seed, 2])

    def real_episode(self, e: int) -> None:
        if self.plan is None:
            choose = lambda o: self.rng.choice(np.flatnonzero(self.ctx.real_env.safe_action_mask()))  # noqa: E731
        else:
            it = iter(self.plan)
            choose = lambda o: next(it)  # noqa: E731
        self.ctx.fly_real(choose, self._log_step(e))
        self._learn()
        self.plan = optimal_plan(self.learned_world, self.ctx.safety).actions

    def evaluation_actions(self) -> list[int]:
        return list(self.plan)

    def state_dict(self) -> dict:
        return {"plan": self.plan, "rng": self.rng.bit_generator.state, **self._learning_state()}

    def load_state_dict(self, d: dict) -> None:
        self.plan = d["plan"]
        self.rng.bit_generator.state = d["rng"]
        self._load_learning_state(d)


def make_method(name: str, ctx: RunContext):
    if name == "model-aided":
        return ModelAidedDQN(ctx)
    if name == "dqn":
        return StandardDQN(ctx)
    if name == "dqn-raw":
        return StandardDQN(ctx, encoding="raw")
    if name == "map-dqn":
        return MapDQN(ctx)
    if name == "map-dqn-mlp":
        return StandardDQN(ctx, map_crops=True)
    if name == "model-aided-dp":
        return ModelAidedPlanning(ctx)
    raise SkyharvestError(f"unknown method {name!r} (choose from {', '.join(METHODS)})")
