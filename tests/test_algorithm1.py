"""Algorithm 1's episode counter and target sync (paper, lines 3, 5, 21, 37), on runs of known episode counts.

t counts every episode, real (line 5) and simulated (line 21); the target net is synced whenever t reaches
a multiple of N_target (the paper: "updated every N_target episodes"). With I simulated episodes per real
one, after E real episodes t = E (1 + I) and there have been floor(t / N_target) syncs. The numbers are
chosen so that a real episode lands on a multiple (I = 5, N_target = 7: t = 7 is the second real one).
"""

import numpy as np
import pytest
import torch

from skyharvest.agents.algorithm1 import ModelAidedDQN
from skyharvest.agents.baselines import StandardDQN
from skyharvest.settings import TrainConfig
from skyharvest.agents.context import RunContext

I, N_TARGET = 5, 7


def _cfg(**model):
    return TrainConfig.from_dict({
        "dqn": {"hidden": [8], "learning_starts": 8, "batch_size": 8, "updates_per_step": 1, "target_sync": N_TARGET},
        # the paper's fixed I (the adaptive schedule stops at the learned optimum instead), no exploration
        "model": {"sim_episodes": I, "sim_parallel": 2, "sim_schedule": "fixed", "exploration": "none",
                  "relabel": model.get("sim_reward") != "sampled", **model}})


def _count_syncs(agent):
    calls = []
    original = agent.sync_target

    def spy():
        calls.append(1)
        original()

    agent.sync_target = spy
    return calls


def _params(net):
    return [p.detach().clone() for p in net.parameters()]


@pytest.mark.parametrize("sim_reward", ["expected", "sampled"])
def test_model_aided_counts_real_and_simulated_episodes(tiny, sim_reward):
    ctx = RunContext(tiny, 0, _cfg(sim_reward=sim_reward))
    runner = ModelAidedDQN(ctx)
    runner._learn = lambda: setattr(runner, "learned_world", ctx.world)  # learning is not under test here
    syncs = _count_syncs(runner.agent)
    for e in range(1, 4):
        online_before = _params(runner.agent.q)
        runner.real_episode(e)
        assert runner.t == e * (1 + I)
        assert len(syncs) == runner.t // N_TARGET, f"after real episode {e} (t = {runner.t})"
        if e == 2:  # t = 7 is this real episode: the target is the online net as it was before phase 3
            assert all(torch.equal(a, b) for a, b in zip(_params(runner.agent.q_target), online_before))
            assert not all(torch.equal(a, b) for a, b in zip(_params(runner.agent.q), online_before))


def test_standard_dqn_syncs_every_n_target_real_episodes(tiny):
    ctx = RunContext(tiny, 0, _cfg())
    runner = StandardDQN(ctx)
    syncs = _count_syncs(runner.agent)
    for e in range(1, 2 * N_TARGET + 2):
        runner.real_episode(e)
        assert runner.t == e and len(syncs) == e // N_TARGET
        if e % N_TARGET == 0:
            assert all(torch.equal(a, b) for a, b in zip(_params(runner.agent.q_target), _params(runner.agent.q)))


def test_simulated_episodes_in_parallel_each_count(tiny):
    """train_in_world with vec.n not dividing the episodes: every finished episode is one tick of t."""
    from skyharvest.agents.buffers import ReplayBuffer
    from skyharvest.agents.dqn import DQNAgent
    from skyharvest.agents.features import ObsEncoder
    from skyharvest.agents.algorithm1 import train_in_world
    from skyharvest.vector_env import VectorHarvest

    world = tiny.world()
    cfg = _cfg().dqn
    enc = ObsEncoder(world, "onehot")
    agent = DQNAgent(enc.dim, cfg, 0)
    syncs = _count_syncs(agent)
    vec = VectorHarvest(world, 3, 1.0, "expected", np.random.default_rng(0))
    t = train_in_world(agent, vec, 11, ReplayBuffer(1000, 3), [], 4, enc)
    assert t == 4 + 11 and len(syncs) == 15 // N_TARGET - 4 // N_TARGET


def test_sim_gap_is_the_relative_shortfall_and_zero_when_nothing_can_be_collected():
    """sim_gap = 1 - value / optimum, clipped at 0; a world whose optimum collects nothing has no gap (the greedy
    flight cannot do worse than nothing), so simulated training counts as converged there."""
    # catches: algorithm1.py `... if optimum > 0 else 0.0` -> `else 1.0` (a data-less world never converges)
    from skyharvest.agents.algorithm1 import sim_gap

    assert sim_gap(0.0, 0.0) == 0.0
    assert sim_gap(3.0, 4.0) == pytest.approx(0.25)
    assert sim_gap(4.0 + 1e-12, 4.0) == 0.0  # rounding above the optimum is no negative gap
