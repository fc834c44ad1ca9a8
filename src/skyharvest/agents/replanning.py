"""In-flight replanning: a real flight that learns as it goes and replans from where it is.

Every ``model.replan_every`` steps of a real flight, the in-flight learner (``learn.in_flight``) adds the
measurements so far and returns the posterior-expected step data; the dynamic programme
(``planner.value_table``) is solved on it and the UAV flies its action for the current position and
battery. The DP's table covers every (position, battery), so replanning from mid-flight is reading it
where the UAV is: the end point is reached with the battery exactly empty, whatever was learned. The
very first flight starts from the prior (anchors known, the published urban channel ranges, unknown
nodes anywhere off the buildings), not from a random path. Once the method has a between-flight learned
world, later flights fly its optimum (``model.in_flight_later``).

The learner is a function of the measurement log: a resumed run replays the log into a fresh learner and
flies the same in-flight schedule as the unbroken run.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from ..planner import value_table
from .context import RunContext

def in_flight_on(ctx: RunContext, method_default: bool) -> bool:
    """``model.in_flight``: "default" (the method's), "on" or "off"."""
    v = ctx.cfg.model.in_flight
    return method_default if v == "default" else v == "on"


class Replanner:
    """Flies real episodes with in-flight learning and replanning; ``update_seconds`` keeps the time of
    every in-flight update (learning + DP) for the benchmarks (not part of the run's state)."""

    def __init__(self, ctx: RunContext, log_of, world_of=lambda: None):
        from ..learn.in_flight import InFlightConfig, InFlightLearner

        self.ctx, self.log_of = ctx, log_of  # log_of(): the method's measurement log (it only grows)
        self.world_of = world_of  # world_of(): the method's between-flight learned world (None before one)
        m, w = ctx.cfg.model, ctx.world
        self.config = InFlightConfig(m.in_flight_grid_m, m.in_flight_model_error_db, m.in_flight_tempering)
        self._build = lambda: InFlightLearner(ctx.scenario, w.points_xy, w.point_index, w.valid,
                                              _prior(ctx), self.config)
        self.learner = None
        self.update_seconds: list[float] = []  # in flight, between two steps
        self.preflight_seconds: list[float] = []  # before take-off: the whole log, once per flight

    def reset(self) -> None:
        """Forget the sums (a restored run): the next flight replays the whole log."""
        if self.learner is not None:
            self.learner.reset()

    def _learn(self) -> np.ndarray:
        self.learner.add_log(self.log_of())
        return self.learner.update()[0]

    def _plan(self, step_data: np.ndarray, base) -> np.ndarray:
        """The DP policy table (battery, position) of the step data, or with ``base`` = (world, step data at
        take-off) of the base world's step data scaled by how much this flight changed each step's."""
        if base is not None:
            world, takeoff = base
            eps = 1e-3 * float(takeoff.mean()) + 1e-12  # a step worth nothing at take-off: its change, bounded
            step_data = world.step_data * (step_data + eps) / (takeoff + eps)
        return value_table(SimpleNamespace(lattice=self.ctx.world.lattice, step_data=step_data), self.ctx.safety)[1]

    def fly(self, on_step) -> list[int]:
        """One real flight; ``on_step`` (which logs the measurements) runs before each replan. The learner
        catches up with the log before take-off (a resumed run's fresh learner: the whole log, whose sums
        do not depend on how it is cut), so a resumed run flies as the unbroken one."""
        if self.learner is None:
            self.learner = self._build()
        every, env = self.ctx.cfg.model.replan_every, self.ctx.real_env
        t0 = time.perf_counter()
        world = self.world_of()
        # Once there is a between-flight learned world (after a flight, or a prior campaign), the flight plans
        # in it: with ``model.in_flight_later = "plan"`` (default) it flies that world's optimum, replanning
        # nothing (measured: correcting it in flight flips near-ties of a confidently wrong in-flight world);
        # with "ratio" that world's step data scaled by how much this flight changed each step's in the
        # in-flight world (now over at take-off: a ratio, so a change of the whole channel's level favours
        # no plan).
        replan = world is None or self.ctx.cfg.model.in_flight_later == "ratio"
        if replan:
            at_takeoff = self._learn()
            base = None if world is None else (world, at_takeoff)
            policy = self._plan(at_takeoff, base)
        else:
            base, policy = None, self._plan(world.step_data, None)
        state = {"policy": policy, "steps": 0}
        self.preflight_seconds.append(time.perf_counter() - t0)

        def choose(obs) -> int:
            p, b = env.state
            return int(state["policy"][b, p])

        def step(*args) -> None:
            on_step(*args)
            state["steps"] += 1
            if replan and not args[4] and state["steps"] % every == 0:  # args[4]: terminated
                t = time.perf_counter()
                state["policy"] = self._plan(self._learn(), base)
                self.update_seconds.append(time.perf_counter() - t)

        return self.ctx.fly_real(choose, step)


def _prior(ctx: RunContext):
    from ..learn.learner import learning_config_from_dict

    return learning_config_from_dict(ctx.cfg.learning, ctx.seed).prior

