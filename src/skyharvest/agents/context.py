"""What a training method is given (``RunContext``) and what ``train`` asks of it (``Method``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..env import DataHarvestEnv
from ..planner import optimal_plan
from ..safety import SafetyController
from ..settings import TrainConfig

OBS_DIM = 3  # the environment's observation [x/Lx, y/Ly, b/b_max]


@dataclass
class RunContext:
    """What every method shares: the scenario, the true world (real flights, scoring) and the seed.

    ``prior``: a measurement log from an earlier campaign that the model-aided methods start from.
    ``flown``: the actions the latest real flight executed (after the safety controller), what ``train``
    scores as flown; ``real_flights`` counts the real flights, so ``train`` sees that an episode flew one.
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
        self.flown: list[int] | None = None
        self.real_flights = 0

    def fly_real(self, choose, on_step=None) -> list[int]:
        """One real-world episode; ``choose(obs) -> action``; ``on_step(obs, a, r, next_obs, term, info)``.

        Returns the chosen actions; the executed ones (``info["action"]``) are kept in ``flown``."""
        obs, _ = self.real_env.reset()
        chosen, term = [], False
        self.flown, self.real_flights = [], self.real_flights + 1
        while not term:
            a = int(choose(obs))
            next_obs, r, term, _, info = self.real_env.step(a)
            self.flown.append(int(info["action"]))
            if on_step is not None:
                on_step(obs, a, r, next_obs, term, info)
            chosen.append(a)
            obs = next_obs
        return chosen

    def fly_random_safe(self, rng: np.random.Generator, on_step=None) -> list[int]:
        """One real-world episode choosing uniformly among the safe actions (the controller never overrides)."""
        return self.fly_real(lambda o: rng.choice(np.flatnonzero(self.real_env.safe_action_mask())), on_step)

    def fly_plan(self, plan: list[int], on_step=None) -> list[int]:
        """One real-world episode flying a fixed action sequence (a DP plan: always safe)."""
        it = iter(plan)
        return self.fly_real(lambda o: next(it), on_step)


class Method(Protocol):
    """One training method as ``train`` runs it: one real episode at a time, then scored and checkpointed.

    Registered in ``registry`` with a constructor ``(RunContext) -> Method``.
    """

    def real_episode(self, e: int) -> None:
        """Fly real episode ``e`` (1-based), one real flight through ``RunContext.fly_real``, and learn from it."""

    def evaluation_actions(self) -> list[int]:
        """The flight the method is scored by after this episode (its greedy policy or its plan)."""

    def episode_info(self) -> dict:
        """Extra fields for this episode's curve row ({} for none)."""

    def localization_error(self) -> list[float] | None:
        """Per unknown node, the distance of its estimate to the true position (None: no estimates)."""

    def estimated_positions(self) -> list[list[float]] | None:
        """Every node's estimated position (None: no estimates)."""

    def measurement_log(self):
        """The measurement log to save beside a finished run (None: the method learns no world)."""

    def state_dict(self) -> dict:
        """Everything a resumed run needs to continue exactly as an unbroken one."""

    def load_state_dict(self, d: dict) -> None:
        """Restore ``state_dict``'s output."""
