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

from dataclasses import dataclass, replace

import numpy as np
import torch

from ..env import DataHarvestEnv
from ..errors import SkyharvestError
from ..planner import fly, optimal_plan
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
from .schedules import count_episode, epsilon
from .simulate import demonstration, relabel, sim_gap, train_in_world, train_until_near_optimal, update_from

METHODS = ("model-aided", "dqn", "dqn-raw", "map-dqn", "map-dqn-mlp", "model-aided-dp")
OBS_DIM = 3  # the environment's observation [x/Lx, y/Ly, b/b_max]


@dataclass
class RunContext:
    """What every method shares: the scenario, the true world (real flights, scoring) and the seed.

    ``prior``: a measurement log from an earlier campaign that the model-aided methods start from.
    """

    scenario: object
    seed: int
    cfg: TrainConfig
    prior: object = None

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
        self.t = count_episode(self.agent, self.t)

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
        need = m.conv_layers * (m.conv_kernel_size - 1) + 1  # cells per axis the valid convolutions need
        try:  # a small lattice gets a global map padded with outside-the-map blocks
            maps = MapObservation(ctx.world, known_city(ctx.scenario), m.layers, m.local_size, m.global_scaling,
                                  min_global=need)
            local = torch.from_numpy(maps.local) if m.local_map else None  # one tensor, shared by both nets
            glob = torch.from_numpy(maps.global_) if m.global_map else None
            net = lambda: MapQNetwork(local, glob, n_scalars=1, conv_layers=m.conv_layers,  # noqa: E731
                                      conv_kernels=m.conv_kernels, kernel_size=m.conv_kernel_size, hidden=m.hidden)
            _DQNMethod.__init__(self, ctx, maps, m, net)
        except ValueError as err:
            raise SkyharvestError(f"[map_dqn]: {err}") from None

    def evaluation_actions(self) -> list[int]:
        if self.agent.cfg.deployed == "online":
            return self.greedy_chosen()
        target = self.agent.q_target

        def policy(o):
            with torch.no_grad():
                return target(torch.as_tensor(self.encoder(o))).argmax(dim=-1).numpy()

        return greedy_rollout(policy, self.ctx.world, self.ctx.safety)


class _ModelAided:
    """The learned world: the measurement log of every real flight, the learner that reads it, and the
    exploration of real flights while the learned world is uncertain.

    Exploration (``model.exploration = "thompson"``, posterior sampling): while some unknown node's
    position or some class's curve is uncertain (``explore_uncertainty_m``, ``explore_channel_db``), the
    next real flight is the exact optimum of a world drawn from the learner's posterior. A plan on the
    most likely world only ever measures where that world says the data are, so a wrong estimate off its
    path is never corrected; a plan on a drawn world goes where the node might be, and the flight's
    measurements settle it. The method is still scored by its own greedy policy (docs/model.md section 8).

    With a prior campaign (``ctx.prior``) the log starts with its rows, the world is first learned from
    it before real episode 1, and real episode e is logged as flight e + (the campaign's largest flight
    id), so ids never collide. The campaign's flights are not real episodes of the run.
    """

    def _init_learning(self, ctx: RunContext) -> None:
        from ..learn.learner import WorldLearner
        from ..learn.log import MeasurementLog

        self.log = MeasurementLog.for_scenario(ctx.scenario)
        self.flight_offset, self.prior_digest = 0, None
        if ctx.prior is not None and len(ctx.prior):
            self.log.extend(ctx.prior)
            self.flight_offset, self.prior_digest = int(ctx.prior.flight.max()), ctx.prior.digest()
        self.learner = WorldLearner(ctx.scenario, seed=ctx.seed, config=ctx.cfg.learning)
        self.learned_world = None
        self.explore_plan: list[int] | None = None  # the next real flight, while exploring
        self.explore_rng = np.random.default_rng([ctx.seed, 3])
        self.info: dict = {}

    def _log_step(self, e: int):
        def on_step(obs, a, r, next_obs, term, info):
            m = info["measurements"]
            self.log.add_step(m["uav_xy"], m["gain_db"], flight=self.flight_offset + e)
        return on_step

    def _learn(self) -> None:
        self.learned_world = self._expected_world(self.learner.update(self.log))

    def _expected_world(self, most_likely=None):
        """The world both methods train or plan in: the most likely world with its step data averaged over it
        and ``model.plan_samples`` posterior draws (0: the most likely world alone). Seeded by the update count,
        so resuming repeats it. A DQN trained in the most likely world bets on one estimate of a poorly seen
        node, as a plan would; this world's optimum maximises the data expected under the posterior."""
        if self.learner.channel is None:
            return None
        rng = np.random.default_rng([self.ctx.seed, 4, self.learner.updates])  # a pure function of the update
        return self.learner.expected_world(rng, self.ctx.cfg.model.plan_samples, most_likely)

    def _plan_exploration(self) -> None:
        """After learning: the next real flight is a posterior sample's optimum while the world is uncertain."""
        m = self.ctx.cfg.model
        explore = m.exploration == "thompson" and self.learner.uncertain(m.explore_uncertainty_m, m.explore_channel_db)
        self.explore_plan = (optimal_plan(self.learner.sample_world(self.explore_rng), self.ctx.safety).actions
                             if explore else None)
        self.info["uncertainty_m"] = self.learner.uncertainties
        self.info["radius90_m"] = self.learner.radii90

    def _fly_plan(self, plan: list[int], on_step) -> None:
        it = iter(plan)
        self.ctx.fly_real(lambda o: next(it), on_step)

    def episode_info(self) -> dict:
        return dict(self.info)

    def _learn_prior(self, e: int) -> bool:
        """Before real episode 1 of a run with a prior campaign: learn the world from the campaign."""
        if e != 1 or self.prior_digest is None:
            return False
        self._learn()
        return True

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
        return {"log": self.log.state_dict(), "learner": self.learner.state_dict(), "explore_plan": self.explore_plan,
                "explore_rng": self.explore_rng.bit_generator.state, "flight_offset": self.flight_offset,
                "prior_digest": self.prior_digest}

    def _load_learning_state(self, d: dict) -> None:
        from ..learn.log import MeasurementLog

        if d.get("prior_digest") != self.prior_digest:
            raise SkyharvestError("checkpoint was made with another --measurements campaign (or without one); "
                                  "resume with the same campaign, or use another --out")
        self.flight_offset = int(d.get("flight_offset", 0))
        self.log = MeasurementLog.from_state_dict(d["log"])
        self.learner.load_state_dict(d["learner"])
        self.learned_world = self._expected_world()
        self.explore_plan = d["explore_plan"]
        self.explore_rng.bit_generator.state = d["explore_rng"]


class ModelAidedDQN(_ModelAided, _DQNMethod):
    """Algorithm 1, line by line; beyond it: exploring real flights while uncertain (``_ModelAided``), and
    simulated training until the greedy flight is within ``sim_tolerance`` of the learned world's DP
    optimum (``sim_schedule = "adaptive"``; the paper's fixed I is ``"fixed"``), with that optimum's flight
    replayed among the simulated episodes (``sim_demonstrations``), on simulated transitions whose rewards
    are recomputed in each new learned world (``relabel``), discounted by ``model.gamma`` (near 1: a
    0.99-discounted optimum can be further from the DP optimum than ``sim_tolerance``), with extra target
    syncs every ``sim_sync_steps`` gradient steps. ``episode_info`` reports ``sim_gap`` and ``sim_converged``."""

    def __init__(self, ctx: RunContext):
        # Its TD targets use model.gamma (0.999), not dqn.gamma: the DP optimum it trains towards is undiscounted.
        super().__init__(ctx, ObsEncoder(ctx.world, ctx.cfg.obs_encoding),
                         replace(ctx.cfg.dqn, gamma=ctx.cfg.model.gamma))
        self._init_learning(ctx)
        self.sim_buffer = ReplayBuffer(ctx.cfg.dqn.buffer_size, OBS_DIM)
        self.sim_rng = np.random.default_rng([ctx.seed, 1])

    def real_episode(self, e: int) -> None:
        agent, m = self.agent, self.ctx.cfg.model
        if self._learn_prior(e):  # a prior campaign: train in its learned world before the first flight
            self._simulate()
        self._tick()  # line 5 (theta does not change in phases 1-2, so syncing here or after them is the same)
        # 1) Real-world experiment: the greedy policy, validated by the safety controller (lines 7-15), or
        # an exploring flight while the learned world is uncertain.
        store, log = self._store(self.real_buffer), self._log_step(e)

        def on_step(*step):
            store(*step)
            log(*step)

        self.info = {"explored": self.explore_plan is not None}
        if self.explore_plan is not None:
            self._fly_plan(self.explore_plan, on_step)
        elif e == 1 and m.first_flight == "random-safe":
            rng = np.random.default_rng([self.ctx.seed, 2])
            self.ctx.fly_real(lambda o: rng.choice(np.flatnonzero(self.ctx.real_env.safe_action_mask())), on_step)
        else:
            self.ctx.fly_real(lambda o: agent.greedy(self.encoder(o)[None])[0], on_step)
        # 2) Learning the environment: channel and localization (lines 16-18).
        self._learn()
        # 3) Simulated-world experiments with epsilon-greedy exploration (lines 19-38).
        self._simulate()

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
    """Fly, learn the world, plan its exact optimum by DP; the next flight is that plan, or while the world
    is uncertain a posterior sample's plan (first flight: random safe). Scored by the learned world's plan."""

    def __init__(self, ctx: RunContext):
        self.ctx = ctx
        self._init_learning(ctx)
        self.plan: list[int] | None = None
        self.rng = np.random.default_rng([ctx.seed, 2])

    def real_episode(self, e: int) -> None:
        if self._learn_prior(e):  # a prior campaign: fly the optimum of its learned world first
            self._replan()
        self.info = {"explored": self.plan is not None and self.explore_plan is not None}
        if self.plan is None:
            self.ctx.fly_real(lambda o: self.rng.choice(np.flatnonzero(self.ctx.real_env.safe_action_mask())),
                              self._log_step(e))
        else:
            self._fly_plan(self.explore_plan if self.explore_plan is not None else self.plan, self._log_step(e))
        self._learn()
        self._replan()

    def _replan(self) -> None:
        """The optimum of the posterior-expected world (``model.plan_samples``; 0: the most likely world's
        optimum), and the next real flight while the world is uncertain."""
        self.plan = optimal_plan(self.learned_world, self.ctx.safety).actions
        self._plan_exploration()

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
