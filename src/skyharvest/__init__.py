"""skyharvest: model-aided deep RL for sample-efficient UAV data harvesting (Esrafilian et al.).

The Python API follows the paper's data flow (the model is specified in docs/model.md)::

    import skyharvest as sh

    scenario = sh.load_scenario("paper")                 # or a path to a scenario TOML file
    world = scenario.world()                             # the true world: city, nodes, channel
    plan = sh.optimal_plan(world)                        # exact DP optimum: plan.expected_data, plan.actions
    learned = sh.run_pipeline(scenario, flights=5, seed=0).world()   # learned from 5 random flights
    result = sh.train(scenario, "model-aided", seed=0, real_episodes=5)

Names are imported on first use, so ``import skyharvest`` stays cheap (no torch, no numba compile).
The Gymnasium environment is registered as ``skyharvest/DataHarvest-v0``.
"""

from __future__ import annotations

import importlib

import gymnasium as _gym

from . import _llvm

__version__ = "0.1.0"

if "skyharvest/DataHarvest-v0" not in _gym.registry:
    _gym.register(id="skyharvest/DataHarvest-v0", entry_point="skyharvest.env:DataHarvestEnv")

_llvm.configure()  # before anyone imports Dr.Jit (Sionna RT): it must not load LLVM 15

# public name -> module that defines it
_API = {
    "load_scenario": "scenario", "Scenario": "scenario",
    "City": "city", "load_city": "city", "builtin_city": "city", "generate_city": "city", "save_city": "city",
    "city_from_geojson": "city_geojson",
    "World": "world", "Lattice": "world",
    "optimal_plan": "planner", "fly": "planner", "expected_data": "planner", "Plan": "planner",
    "SafetyController": "safety",
    "DataHarvestEnv": "env",
    "MeasurementLog": "learn.log", "read_campaign": "learn.campaign", "write_campaign": "learn.campaign",
    "WorldLearner": "learn.learner",
    "run_pipeline": "learn.pipeline", "learned_world": "learn.learned_world",
    "fly_random_safe": "learn.pipeline",
    "train": "agents.train", "RunResult": "agents.train",
    "TrainConfig": "settings", "parse_settings": "settings", "load_settings": "settings",
    "SkyharvestError": "errors", "ScenarioError": "errors", "LearningError": "errors",
}
__all__ = sorted(_API)


def __getattr__(name: str):
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'skyharvest' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later look-ups skip this hook
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
