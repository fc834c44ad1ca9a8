"""The learned world both model-aided methods hold: the measurement log of every real flight, the learner
that reads it (channel network + PSO localization, Algorithm 1 lines 16-18), and the exploration of real
flights while the learned world is uncertain.

Exploration (``model.exploration = "thompson"``, posterior sampling): while some unknown node's
position or some class's curve is uncertain (``explore_uncertainty_m``, ``explore_channel_db``), the
next real flight is the exact optimum of a world drawn from the learner's posterior. A plan on the
most likely world only ever measures where that world says the data are, so a wrong estimate off its
path is never corrected; a plan on a drawn world goes where the node might be, and the flight's
measurements settle it. The method is still scored by its own policy (docs/model.md section 8).

With a prior campaign (``ctx.prior``) the log starts with its rows, the world is first learned from
it before real episode 1, and real episode e is logged as flight e + (the campaign's largest flight
id), so ids never collide. The campaign's flights are not real episodes of the run.
"""

from __future__ import annotations

import numpy as np

from ..errors import SkyharvestError
from ..planner import optimal_plan
from .context import RunContext


class WorldModel:
    """Log, learner, the world to train or plan in (``learned_world``) and the next exploring flight
    (``explore_plan``, None: no exploring flight)."""

    def __init__(self, ctx: RunContext):
        from ..learn.learner import WorldLearner
        from ..learn.log import MeasurementLog

        self.ctx = ctx
        self.log = MeasurementLog.for_scenario(ctx.scenario)
        self.flight_offset, self.prior_digest = 0, None
        if ctx.prior is not None and len(ctx.prior):
            self.log.extend(ctx.prior)
            self.flight_offset, self.prior_digest = int(ctx.prior.flight.max()), ctx.prior.digest()
        self.learner = WorldLearner(ctx.scenario, seed=ctx.seed, config=ctx.cfg.learning)
        self.learned_world = None
        self.explore_plan: list[int] | None = None
        self.explore_rng = np.random.default_rng([ctx.seed, 3])

    def learns_prior_first(self, e: int) -> bool:
        """Before real episode 1 of a run with a prior campaign, the world is learned from the campaign."""
        return e == 1 and self.prior_digest is not None

    def log_step(self, e: int):
        """An ``on_step`` that logs real episode e's measurements."""
        def on_step(obs, a, r, next_obs, term, info):
            m = info["measurements"]
            self.log.add_step(m["uav_xy"], m["gain_db"], flight=self.flight_offset + e)
        return on_step

    def learn(self) -> None:
        self.learned_world = self.expected_world(self.learner.update(self.log))

    def expected_world(self, most_likely=None):
        """The world both methods train or plan in: the most likely world with its step data averaged over it
        and ``model.plan_samples`` posterior draws (0: the most likely world alone). Seeded by the update count,
        so resuming repeats it. A DQN trained in the most likely world bets on one estimate of a poorly seen
        node, as a plan would; this world's optimum maximises the data expected under the posterior."""
        if self.learner.channel is None:
            return None
        rng = np.random.default_rng([self.ctx.seed, 4, self.learner.updates])  # a pure function of the update
        return self.learner.expected_world(rng, self.ctx.cfg.model.plan_samples, most_likely)

    def plan_exploration(self) -> dict:
        """After learning: the next real flight is a posterior sample's optimum while the world is uncertain.
        Returns the uncertainties for the episode's curve row."""
        m = self.ctx.cfg.model
        explore = m.exploration == "thompson" and self.learner.uncertain(m.explore_uncertainty_m, m.explore_channel_db)
        self.explore_plan = (optimal_plan(self.learner.sample_world(self.explore_rng), self.ctx.safety).actions
                             if explore else None)
        return {"uncertainty_m": self.learner.uncertainties, "radius90_m": self.learner.radii90}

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

    def measurement_log(self):
        """The log, once a world has been learned from it."""
        return self.log if self.learned_world is not None else None

    def state_dict(self) -> dict:
        return {"log": self.log.state_dict(), "learner": self.learner.state_dict(), "explore_plan": self.explore_plan,
                "explore_rng": self.explore_rng.bit_generator.state, "flight_offset": self.flight_offset,
                "prior_digest": self.prior_digest}

    def load_state_dict(self, d: dict) -> None:
        from ..learn.log import MeasurementLog

        if d.get("prior_digest") != self.prior_digest:
            raise SkyharvestError("checkpoint was made with another `measurements` campaign (or without one); "
                                  "resume with the same campaign, or use another `out`")
        self.flight_offset = int(d.get("flight_offset", 0))
        self.log = MeasurementLog.from_state_dict(d["log"])
        self.learner.load_state_dict(d["learner"])
        self.learned_world = self.expected_world()
        self.explore_plan = d["explore_plan"]
        self.explore_rng.bit_generator.state = d["explore_rng"]


def delegated(name: str) -> property:
    """A world-model attribute read and set through the method that holds it (``method.world_model``)."""
    return property(lambda self: getattr(self.world_model, name),
                    lambda self, value: setattr(self.world_model, name, value), doc=f"``world_model.{name}``")
