"""Model-aided planning (method ``model-aided-dp``), beyond the paper: Algorithm 1's real flights and learned
world, with the DQN and its simulated phase replaced by the learned world's exact optimum (dynamic
programming), flown next. With in-flight replanning (``model.in_flight``, on by default for method
``model-aided-mpc``), each real flight learns and replans as it goes (``replanning``) instead of flying the
plan made before it; the plan it is scored by is still the between-flight learned world's optimum."""

from __future__ import annotations

import numpy as np

from ..planner import optimal_plan
from .context import RunContext
from .replanning import Replanner, in_flight_on
from .world_model import WorldModel, delegated


class ModelAidedPlanning:
    """Fly, learn the world, plan its exact optimum by DP; the next flight is that plan, or while the world
    is uncertain a posterior sample's plan (first flight: random safe). Scored by the learned world's plan."""

    log = delegated("log")
    learner = delegated("learner")
    learned_world = delegated("learned_world")
    explore_plan = delegated("explore_plan")

    def __init__(self, ctx: RunContext, in_flight: bool = False):
        self.ctx = ctx
        self.world_model = WorldModel(ctx)
        # in_flight: the method's default for ``model.in_flight = "default"``
        self.replanner = Replanner(ctx, lambda: self.log, lambda: self.learned_world) if in_flight_on(ctx, in_flight) else None
        self.info: dict = {}
        self.plan: list[int] | None = None
        self.rng = np.random.default_rng([ctx.seed, 2])

    def real_episode(self, e: int) -> None:
        if self.world_model.learns_prior_first(e):  # a prior campaign: fly the optimum of its learned world first
            self._learn()
            self._replan()
        self.info = {"explored": self.plan is not None and self.explore_plan is not None}
        log = self.world_model.log_step(e)
        if self.replanner is not None:
            self.info["explored"] = False  # the in-flight posterior explores; no exploring plan is flown
            self.replanner.fly(log)
        elif self.plan is None:
            self.ctx.fly_random_safe(self.rng, log)
        else:
            self.ctx.fly_plan(self.explore_plan if self.explore_plan is not None else self.plan, log)
        self._learn()
        self._replan()

    def _learn(self) -> None:
        self.world_model.learn()

    def _replan(self) -> None:
        """The optimum of the posterior-expected world (``model.plan_samples``; 0: the most likely world's
        optimum), and the next real flight while the world is uncertain."""
        self.plan = optimal_plan(self.learned_world, self.ctx.safety).actions
        self.info.update(self.world_model.plan_exploration())

    def evaluation_actions(self) -> list[int]:
        return list(self.plan)

    def episode_info(self) -> dict:
        return dict(self.info)

    def localization_error(self):
        return self.world_model.localization_error()

    def estimated_positions(self):
        return self.world_model.estimated_positions()

    def measurement_log(self):
        return self.world_model.measurement_log()

    def state_dict(self) -> dict:
        return {"plan": self.plan, "rng": self.rng.bit_generator.state, **self.world_model.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        if self.replanner is not None:
            self.replanner.reset()
        self.plan = d["plan"]
        self.rng.bit_generator.state = d["rng"]
        self.world_model.load_state_dict(d)
