"""Gymnasium environment of the data-harvesting MDP (paper section III) on any ``World``.

Observation: float32 Box [x / Lx, y / Ly, battery / b_max] in [0, 1]^3.
Actions: Discrete(5) — 0 hover, 1 right, 2 left, 3 up, 4 down (docs/model.md section 6).
Reward: the data collected in the step minus lambda when the safety controller overrides the action.
``reward="sampled"`` (default; a real flight) draws i.i.d. shadowing from the env's ``np_random`` and
reports the measurements in ``info``; ``reward="expected"`` returns E[C] and skips sampling.
An episode *terminates* when the battery reaches 0 (always at v_F, by the safety controller); it is
never truncated, since its length is bounded by the battery.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import mdp
from .safety import SafetyController
from .world import World

ENV_ID = "skyharvest/DataHarvest-v0"


class DataHarvestEnv(gym.Env):
    """The MDP on ``world``, or on the true world of ``scenario`` (a ``Scenario``, a file or a builtin name).

    ``gymnasium.make("skyharvest/DataHarvest-v0", scenario=...)`` builds it; so does ``world=`` any World,
    e.g. a learned one, to train any Gymnasium agent inside the learned world.
    """

    metadata = {"render_modes": []}

    def __init__(self, world: World | None = None, scenario="paper", penalty: float | None = None,
                 reward: str = "sampled"):
        if world is None:
            from .scenario import Scenario, load_scenario

            sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
            world = sc.world()
            penalty = sc.penalty if penalty is None else penalty
        if reward not in ("sampled", "expected"):
            raise ValueError("reward must be 'sampled' or 'expected'")
        self.world = world
        self.safety = SafetyController(world.lattice, world.battery_half, 1.0 if penalty is None else penalty)
        self.reward_mode = reward
        self.observation_space = spaces.Box(0.0, 1.0, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Discrete(mdp.N_ACTIONS)
        self._xy = mdp.position_obs(world.lattice.positions, world.city.size)
        self._pos = world.lattice.positions
        self._p = world.lattice.start_index
        self._b = world.battery_half

    # The state s = (v, b): lattice index and battery in half units.
    @property
    def state(self) -> tuple[int, int]:
        return self._p, self._b

    def _obs(self) -> np.ndarray:
        return mdp.observation(self._xy, self._p, self._b, self.world.battery_half)

    def safe_action_mask(self) -> np.ndarray:
        return self.safety.safe[self._p, self._b].copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._p = self.world.lattice.start_index
        self._b = self.world.battery_half
        return self._obs(), {"position": self._pos[self._p].copy(), "battery": self._b / 2}

    def step(self, action):
        if self._b <= 0:
            raise RuntimeError("step() called after the episode terminated; call reset()")
        a = int(action)
        if not 0 <= a < mdp.N_ACTIONS:
            raise ValueError(f"invalid action {action!r}")
        p, b = self._p, self._b
        a_exec, overridden = self.safety.shield(p, b, a)
        info = {"action": a_exec, "overridden": overridden}
        if self.reward_mode == "sampled":
            points, gains, data = self.world.sample_step(p, a_exec, self.np_random)
            info["measurements"] = {"uav_xy": points, "gain_db": gains}
        else:
            data = float(self.world.step_data[p, a_exec])
        info["data"] = data
        self._p, self._b = mdp.step(self.world.lattice, p, b, a_exec)
        reward = data - self.safety.penalty * overridden
        info["position"] = self._pos[self._p].copy()
        info["battery"] = self._b / 2
        return self._obs(), reward, self._b == 0, False, info
