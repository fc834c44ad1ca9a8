"""The Gymnasium environment: API conformance, determinism, termination and rewards."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import skyharvest  # noqa: F401  (registers the env id)
from skyharvest.env import ENV_ID, DataHarvestEnv


@pytest.fixture
def env(paper_world):
    return DataHarvestEnv(paper_world, penalty=1.5)


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, info["measurements"]["gain_db"].copy(), info["action"]))
        if term:
            break
    return out


def test_env_checker_passes(env):
    check_env(env, skip_render_check=True)
    check_env(DataHarvestEnv(env.world, reward="expected"), skip_render_check=True)


def test_registered_and_makeable():
    e = gym.make(ENV_ID)
    obs, _ = e.reset(seed=0)
    assert e.observation_space.contains(obs)
    assert e.action_space.n == 5


def test_same_seed_same_episode(env):
    acts = np.random.default_rng(1).integers(0, 5, 60)
    a, b = rollout(env, 42, acts), rollout(env, 42, acts)
    assert np.array_equal(a[0], b[0])
    for x, y in zip(a[1:], b[1:]):
        assert np.array_equal(x[0], y[0]) and x[1] == y[1] and np.array_equal(x[3], y[3]) and x[4] == y[4]
    c = rollout(env, 43, acts)
    assert not np.array_equal(a[1][3], c[1][3])


def test_episode_terminates_at_end_with_empty_battery(env):
    rng = np.random.default_rng(5)
    for _ in range(20):
        obs, info = env.reset(seed=int(rng.integers(1 << 30)))
        assert obs[2] == 1.0
        steps, term, trunc = 0, False, False
        while not term:
            obs, r, term, trunc, info = env.step(int(rng.integers(5)))
            assert not trunc
            steps += 1
        assert tuple(info["position"]) == (300.0, 400.0) and info["battery"] == 0 and obs[2] == 0.0
        assert 20 <= steps <= 40
        with pytest.raises(RuntimeError):
            env.step(0)


def test_observation_is_normalised_state(env):
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32
    assert np.allclose(obs, [100 / 600, 100 / 800, 1.0])
    obs, *_ = env.step(1)
    assert np.allclose(obs, [150 / 600, 100 / 800, 19 / 20])
    obs, *_ = env.step(0)
    assert np.allclose(obs, [150 / 600, 100 / 800, 18.5 / 20])


def test_rewards_and_penalty(paper_world):
    env = DataHarvestEnv(paper_world, penalty=1.5, reward="expected")
    env.reset(seed=0)
    p, _ = env.state
    _, r, _, _, info = env.step(4)  # down from (100, 100): safe
    assert not info["overridden"] and r == pytest.approx(paper_world.step_data[p, 4])
    # From (100, 50) with 19 left, "down" twice more then only safe moves; spend the slack with hovers.
    env.reset(seed=0)
    overridden = []
    while True:
        p, _ = env.state
        _, r, term, _, info = env.step(2)  # keep asking for "left"
        data = paper_world.step_data[p, info["action"]]
        assert r == pytest.approx(data - 1.5 * info["overridden"])
        overridden.append(info["overridden"])
        if term:
            break
    assert any(overridden) and not all(overridden)


def test_measurements_in_info(env, paper_world):
    env.reset(seed=3)
    _, r, _, _, info = env.step(3)
    m = info["measurements"]
    assert m["uav_xy"].shape == (paper_world.samples_per_step, 2)
    assert m["gain_db"].shape == (paper_world.samples_per_step, paper_world.n_nodes)
    assert np.allclose(m["uav_xy"][-1], [100, 150])
    assert r == pytest.approx(info["data"])  # a safe action carries no penalty


def test_sampled_mean_reward_matches_expected(paper_world):
    env = DataHarvestEnv(paper_world)
    rewards = []
    for s in range(3000):
        env.reset(seed=s)
        rewards.append(env.step(0)[1])
    p = paper_world.lattice.start_index
    rewards = np.array(rewards)
    assert rewards.mean() == pytest.approx(paper_world.step_data[p, 0], abs=4 * rewards.std() / np.sqrt(3000))


def test_reset_info_reports_the_start_and_the_full_battery(env):
    """reset's info, like step's: the position in metres and the battery left in move steps, here the paper
    scenario's start (100, 100) and its full 20-step battery; one move then leaves 19."""
    # catches: env.py reset `"battery": self._b / 2` -> `self._b / 3` (half-steps converted wrongly)
    _, info = env.reset(seed=0)
    assert tuple(info["position"]) == (100.0, 100.0) and info["battery"] == 20.0
    _, _, _, _, info = env.step(1)  # one move (east), as executed: info["action"] says so
    assert info["action"] == 1 and info["battery"] == 19.0
