"""DQN parts in isolation (TD targets, target sync, schedule, buffers) and whole runs (learning,
scoring, determinism, resume)."""

import math

import numpy as np
import pytest
import torch

from skyharvest.agents.buffers import ReplayBuffer, sample_union
from skyharvest.settings import DQNConfig
from skyharvest.agents.dqn import DQNAgent
from skyharvest.agents.evaluate import real_episodes_to
from skyharvest.agents.features import ObsEncoder
from skyharvest.agents.schedules import epsilon
from skyharvest.env import DataHarvestEnv


def test_epsilon_schedule_closed_form():
    assert epsilon(0, 1.0, 0.1, 0.5) == pytest.approx(1.0)
    assert epsilon(3, 1.0, 0.1, 0.5) == pytest.approx(0.1 + 0.9 * math.exp(-1.5))
    assert epsilon(10_000, 1.0, 0.1, 0.5) == pytest.approx(0.1)
    vals = [epsilon(t, 0.9, 0.05, 0.01) for t in range(500)]
    assert all(a > b for a, b in zip(vals, vals[1:]))


def test_td_target_and_terminal_never_bootstraps():
    agent = DQNAgent(3, DQNConfig(hidden=(8,), gamma=0.9), seed=0)
    next_obs = torch.rand(4, 3)
    reward = torch.tensor([1.0, 2.0, 3.0, 4.0])
    terminal = torch.tensor([0.0, 1.0, 0.0, 1.0])
    with torch.no_grad():
        q_next = agent.q_target(next_obs).max(dim=1).values
    y = agent.td_target(reward, next_obs, terminal)
    assert torch.allclose(y, torch.tensor([1 + 0.9 * q_next[0], 2.0, 3 + 0.9 * q_next[2], 4.0]))


def test_double_dqn_target_uses_online_argmax():
    agent = DQNAgent(3, DQNConfig(hidden=(8,), gamma=1.0, double_dqn=True), seed=1)
    with torch.no_grad():
        for p in agent.q_target.parameters():
            p.add_(torch.randn_like(p))
    s = torch.rand(16, 3)
    with torch.no_grad():
        a = agent.q(s).argmax(1, keepdim=True)
        expect = agent.q_target(s).gather(1, a).squeeze(1)
    assert torch.allclose(agent.td_target(torch.zeros(16), s, torch.zeros(16)), expect)


def test_target_network_changes_only_on_sync():
    agent = DQNAgent(3, DQNConfig(hidden=(16,)), seed=0)
    before = [p.clone() for p in agent.q_target.parameters()]
    batch = (np.random.rand(32, 3).astype(np.float32), np.random.randint(0, 5, 32), np.ones(32, np.float32),
             np.random.rand(32, 3).astype(np.float32), np.zeros(32, np.float32))
    for _ in range(5):
        agent.update(batch)
    assert all(torch.equal(a, b) for a, b in zip(before, agent.q_target.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(agent.q.parameters(), agent.q_target.parameters()))
    agent.sync_target()
    assert all(torch.equal(a, b) for a, b in zip(agent.q.parameters(), agent.q_target.parameters()))


def test_update_reduces_td_error_on_fixed_batch():
    agent = DQNAgent(3, DQNConfig(hidden=(32, 32), lr=1e-2), seed=0)
    rng = np.random.default_rng(0)
    batch = (rng.random((64, 3), np.float32), rng.integers(0, 5, 64), rng.random(64).astype(np.float32),
             rng.random((64, 3), np.float32), np.ones(64, np.float32))  # terminal: targets are the rewards
    first = agent.update(batch)
    for _ in range(300):
        last = agent.update(batch)
    assert last < 0.1 * first


def test_buffer_ring_and_state_roundtrip():
    b = ReplayBuffer(5, 2)
    for k in range(7):
        b.add([k, k], k % 5, float(k), [k + 1, k + 1], k == 6)
    assert len(b) == 5 and b.pos == 2
    assert sorted(b.reward.tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    c = ReplayBuffer(5, 2)
    c.load_state_dict(b.state_dict())
    for k in ("obs", "next_obs", "action", "reward", "terminal"):
        assert np.array_equal(getattr(b, k), getattr(c, k))
    assert (c.pos, c.size) == (b.pos, b.size)


def test_sample_union_is_uniform_over_both_buffers():
    real, sim = ReplayBuffer(100, 1), ReplayBuffer(1000, 1)
    real.add(np.zeros((50, 1)), np.zeros(50), np.zeros(50), np.zeros((50, 1)), np.zeros(50))  # reward 0
    sim.add(np.ones((450, 1)), np.zeros(450), np.ones(450), np.ones((450, 1)), np.zeros(450))  # reward 1
    rng = np.random.default_rng(0)
    draws = np.concatenate([sample_union([sim, real], 64, rng)[2] for _ in range(400)])
    share_real = 1 - draws.mean()
    assert share_real == pytest.approx(50 / 500, abs=0.01)
    obs, *_ = sample_union([sim, real], 64, rng)
    assert obs.shape == (64, 1)
    with pytest.raises(ValueError):
        sample_union([ReplayBuffer(3, 1)], 4, rng)


def test_real_episodes_to_95():
    assert real_episodes_to([0.5, 0.96, 0.9, 0.97, 0.99]) == 4
    assert real_episodes_to([0.96, 0.97]) == 1
    assert real_episodes_to([0.96, 0.94]) is None
    assert real_episodes_to([]) is None


def test_onehot_encoder_roundtrip(paper_world):
    enc = ObsEncoder(paper_world, "onehot-battery")
    env = DataHarvestEnv(paper_world)
    obs, _ = env.reset(seed=0)
    f = enc(obs)
    nx, ny = paper_world.lattice.shape
    i, j = paper_world.lattice.ij[paper_world.lattice.start_index] - paper_world.lattice.ij.min(0)
    assert f.shape == (nx + ny + paper_world.battery_half + 1,) and f.sum() == 3
    assert f[i] == 1 and f[nx + j] == 1 and f[nx + ny + paper_world.battery_half] == 1
    assert enc(np.stack([obs, obs])).shape == (2, enc.dim)


@pytest.mark.parametrize("kind", ["onehot", "onehot-battery"])
def test_onehot_encoder_matches_per_state_reference(paper_world, kind):
    # every lattice cell at a few battery levels, encoded as one batch (and as a (2, n) block) against a
    # per-state construction from the lattice's own (i, j)
    enc = ObsEncoder(paper_world, kind)
    lat, bmax = paper_world.lattice, paper_world.battery_half
    nx, ny = lat.shape
    size = np.asarray(paper_world.city.size, dtype=float)
    cells = np.repeat(np.arange(lat.n), 3)
    bats = np.tile([0, bmax // 2, bmax], lat.n)
    obs = np.column_stack([lat.positions[cells] / size, bats / bmax]).astype(np.float32)
    ij = lat.ij - lat.ij.min(0)
    ref = np.zeros((len(obs), enc.dim), np.float32)
    for r, (c, b) in enumerate(zip(cells, bats)):
        ref[r, ij[c, 0]] = ref[r, nx + ij[c, 1]] = 1.0
        if kind == "onehot":
            ref[r, -1] = np.float32(b / bmax)
        else:
            ref[r, nx + ny + b] = 1.0
    np.testing.assert_array_equal(enc(obs), ref)
    half = len(obs) // 2 * 2
    np.testing.assert_array_equal(enc(obs[:half].reshape(2, half // 2, 3)), ref[:half].reshape(2, half // 2, -1))
