"""The Python API: every public name resolves from the top-level package with a docstring, importing the
package stays cheap, ``gymnasium.make`` takes a scenario by name, path or object, the README's example
runs, and the examples/ scripts run on a tiny scenario."""

import json
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import skyharvest as sh

from conftest import write_tiny

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def test_every_public_name_resolves_with_a_docstring():
    expected = {"load_scenario", "Scenario", "World", "optimal_plan", "fly", "WorldLearner", "run_pipeline",
                "learned_world", "train", "TrainConfig", "MeasurementLog", "read_campaign", "write_campaign",
                "city_from_geojson", "DataHarvestEnv", "SkyharvestError"}
    assert expected <= set(sh.__all__) and set(sh.__all__) <= set(dir(sh))
    for name in sh.__all__:
        obj = getattr(sh, name)
        doc = (obj.__doc__ or "").strip()
        assert doc and not doc.startswith(f"{name}("), name  # a written docstring, not a dataclass signature
    from skyharvest.agents.train import train
    from skyharvest.planner import optimal_plan

    assert sh.train is train and sh.optimal_plan is optimal_plan
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        sh.nothing  # noqa: B018


def test_import_is_cheap():
    code = ("import sys, skyharvest; heavy = [m for m in ('torch', 'numba', 'scipy', 'shapely', 'pyproj', "
            "'skyharvest.world') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("how", ["name", "path", "object"])
def test_gymnasium_make_takes_a_scenario(how, tmp_path):
    path = write_tiny(tmp_path)
    arg = {"name": "paper", "path": path, "object": sh.load_scenario(path)}[how]
    env = gym.make("skyharvest/DataHarvest-v0", scenario=arg)
    world = env.unwrapped.world
    want = sh.load_scenario("paper" if how == "name" else path)
    np.testing.assert_array_equal(world.nodes_xy, want.nodes_xy)
    assert world.lattice.start == tuple(want.uav.start)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    check_env(env.unwrapped, skip_render_check=True)


def test_gymnasium_make_on_a_learned_world_and_bad_scenarios(tiny, tmp_path):
    learned = sh.run_pipeline(tiny, 1, 0).world()
    env = gym.make("skyharvest/DataHarvest-v0", world=learned, reward="expected")
    assert env.unwrapped.world is learned
    with pytest.raises(sh.ScenarioError, match="not found"):
        gym.make("skyharvest/DataHarvest-v0", scenario=str(tmp_path / "none.toml"))


def test_readme_python_api_example_runs():
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert blocks, "README section 'Python API' holds a python block"
    code = blocks[0]
    assert "sh.load_scenario" in code and "gymnasium.make" in code and "sh.train" in code
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "130.8009" in out.stdout  # the block prints the paper optimum


def _example(*args, cwd):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=600)


def test_plan_optimum_example(tmp_path):
    out = _example(EXAMPLES / "plan_optimum.py", "paper", "--out", tmp_path / "opt.png", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "optimal expected data: 130.8009 bits/s/Hz over 30 steps" in out.stdout
    assert "hovers 20 steps at (200, 250)" in out.stdout
    assert (tmp_path / "opt.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = _example(EXAMPLES / "plan_optimum.py", "paper", "--out", tmp_path / "opt.png", cwd=tmp_path)
    assert again.returncode != 0 and "already exists" in again.stderr  # never overwritten silently


def test_sb3_learned_world_example(tmp_path):
    path = write_tiny(tmp_path, battery=6.0)
    out = _example(EXAMPLES / "sb3_learned_world.py", path, "--flights", "1", "--algo", "dqn", "--timesteps", "600",
                   "--json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    js = json.loads(out.stdout.strip().splitlines()[-1])
    assert js["real_flights"] == 1 and js["timesteps_in_learned_world"] == 600 and js["algo"] == "dqn"
    # the score is the true-world value of the agent's flight over the true optimum, recomputed here
    world = sh.load_scenario(path).world()
    assert js["optimum"] == pytest.approx(sh.optimal_plan(world).expected_data, rel=1e-12)
    assert 0.0 < js["score"] <= 1.0 + 1e-12
    assert js["score"] == pytest.approx(js["expected_data"] / js["optimum"], rel=1e-12)
    assert len(js["localization_error_m"]) == 2  # the tiny scenario's two unknown nodes


def test_sb3_example_ppo_and_its_greedy_flight(tiny):
    """The example's PPO agent and greedy flight, in process (the DQN run above covers the script)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("sb3_example", EXAMPLES / "sb3_learned_world.py")
    ex = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ex)
    world = tiny.world()
    env = ex.make_env(world, tiny.penalty)
    assert env.observation_space.shape == (ex.ObsEncoder(world, "onehot-battery").dim,)
    model = ex.make_agent("ppo", env, 256, seed=0)
    model.learn(total_timesteps=256)
    chosen = ex.greedy_actions(model, world, tiny.penalty)
    flight = sh.fly(world, chosen)  # the chosen actions make a complete episode
    assert sum(1 if a == 0 else 2 for a in flight.executed) == world.battery_half  # hover 0.5, move 1
    assert flight.trajectory[-1].tolist() == list(tiny.uav.end) and flight.expected_data > 0
