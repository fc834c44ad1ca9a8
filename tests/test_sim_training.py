"""Model-aided DQN's simulated phase (issue 17): what it reports (sim_gap, sim_converged) and why it reaches
the learned world's optimum."""

import json

import numpy as np
import pytest

from skyharvest.agents.algorithm1 import ModelAidedDQN
from skyharvest.settings import TrainConfig
from skyharvest.agents.context import RunContext
from skyharvest.agents.evaluate import greedy_rollout
from skyharvest.agents.train import train
from skyharvest.planner import fly, optimal_plan

SMALL = {"dqn": {"hidden": [32, 32], "learning_starts": 32, "batch_size": 32},
         "model": {"sim_parallel": 8, "sim_max_episodes": 400, "exploration": "none"},
         "learning": {"max_iter": 60, "warm_iter": 20, "grid_step": 10.0}}


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """As a run does (``torch_threads`` = 1): tiny networks on two threads spend their time in thread handoffs."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _cfg(**model) -> TrainConfig:
    d = json.loads(json.dumps(SMALL))
    d["model"].update(model)
    return TrainConfig.from_dict(d)


def _gap_in_learned_world(m: ModelAidedDQN) -> float:
    """1 - the greedy flight's value in the method's learned world / that world's DP optimum, from scratch."""
    w, safety = m.learned_world, m.ctx.safety
    greedy = fly(w, greedy_rollout(lambda o: m.agent.greedy(m.encoder(o)), w, safety), safety).expected_data
    return 1.0 - greedy / optimal_plan(w, safety).expected_data


@pytest.mark.parametrize("cap, converged", [(0, False), (400, True)])
def test_simulated_phase_reports_its_gap_in_the_learned_world(tiny, cap, converged):
    """sim_gap is the greedy flight's shortfall in the learned world after the simulated phase, >= 0, and
    sim_converged says whether it is within sim_tolerance: an untrained net (cap 0) is not, a trained one is."""
    cfg = _cfg(sim_min_episodes=0, sim_max_episodes=cap)
    m = ModelAidedDQN(RunContext(tiny, 0, cfg))
    for e in (1, 2):
        m.real_episode(e)
        info = m.episode_info()
        assert set(info) >= {"sim_gap", "sim_converged", "sim_episodes"}
        assert isinstance(info["sim_gap"], float) and isinstance(info["sim_converged"], bool)
        assert info["sim_gap"] >= 0.0
        assert info["sim_gap"] == pytest.approx(max(0.0, _gap_in_learned_world(m)), abs=1e-12)
        assert info["sim_converged"] == (info["sim_gap"] <= cfg.model.sim_tolerance)
        assert info["sim_converged"] == converged, info
        assert info["sim_episodes"] <= cap


def test_fixed_schedule_reports_the_gap_too(tiny):
    """The paper's fixed I runs its episodes whatever the gap; the gap is still measured and reported."""
    cfg = _cfg(sim_schedule="fixed", sim_episodes=8)
    m = ModelAidedDQN(RunContext(tiny, 0, cfg))
    m.real_episode(1)
    info = m.episode_info()
    assert info["sim_episodes"] == 8
    assert info["sim_gap"] == pytest.approx(max(0.0, _gap_in_learned_world(m)), abs=1e-12)
    assert info["sim_converged"] == (info["sim_gap"] <= cfg.model.sim_tolerance)


def test_run_curve_carries_the_simulated_gap(tiny, tmp_path):
    """The keys land in every real episode's curve entry of result.json (JSON types: a number and a bool)."""
    train(tiny, "model-aided", 0, 2, _cfg(), out=tmp_path / "run")
    curve = json.loads((tmp_path / "run" / "result.json").read_text())["curve"]
    assert len(curve) == 2
    for c in curve:
        assert isinstance(c["sim_gap"], float) and c["sim_gap"] >= 0.0
        assert c["sim_converged"] is (c["sim_gap"] <= 0.005)


# --- why the adaptive loop was slow to reach the optimum on long missions, and the periodic target sync ---

def _batch_syncs(world, sync_steps: int, seed: int = 0) -> tuple[list[int], int]:
    """One simulated batch of 16 parallel episodes from an untrained agent: the gradient step of every target
    sync, and the batch's gradient steps."""
    from skyharvest.agents.buffers import ReplayBuffer
    from skyharvest.agents.dqn import DQNAgent
    from skyharvest.agents.features import ObsEncoder
    from skyharvest.agents.algorithm1 import train_in_world
    from skyharvest.vector_env import VectorHarvest

    cfg = TrainConfig.from_dict({"dqn": {"hidden": [16], "learning_starts": 1, "batch_size": 8}}).dqn
    enc = ObsEncoder(world, "onehot-battery")
    agent = DQNAgent(enc.dim, cfg, seed)
    syncs, sync = [], agent.sync_target
    agent.sync_target = lambda: (syncs.append(agent.gradient_steps), sync())
    vec = VectorHarvest(world, 16, 1.0, "expected", np.random.default_rng(seed))
    train_in_world(agent, vec, 16, ReplayBuffer(5000, 3), [], 0, enc, sync_steps)
    return syncs, agent.gradient_steps


def test_episode_rule_syncs_bunch_at_the_end_of_a_batch_and_periodic_syncs_do_not(tiny):
    """The cause: t counts finished episodes and the 16 episodes of a batch finish together at its end, so the
    paper's every-N_target-episodes rule syncs the target 3 times within the batch's last joint steps: all TD
    targets of the batch bootstrap from one frozen net, and the value of a long flight moves back by about
    one step per batch (s5_007 of the seed-5 suite, trained from scratch in its true world: 1,072 and 720
    simulated episodes on two seeds; 272 and 336 with a sync every 48 and 64 gradient steps).
    ``sim_sync_steps`` adds a sync every that many gradient steps, wherever the episodes end."""
    from conftest import tiny_scenario_dict
    from skyharvest.scenario import scenario_from_dict

    world = scenario_from_dict(tiny_scenario_dict(battery=12.0, start=(50.0, 50.0), end=(50.0, 50.0)),
                               origin="t").world()
    syncs, steps = _batch_syncs(world, 0)
    assert len(syncs) == 3 and min(syncs) > steps // 2  # no sync in the first half of the batch
    periodic, steps2 = _batch_syncs(world, 10)
    assert steps2 == steps  # the same episodes: epsilon is 1 in a first batch, and syncs draw no random numbers
    assert set(range(10, steps + 1, 10)) <= set(periodic)  # a sync every 10 gradient steps, the first half too
    assert set(syncs) <= set(periodic)  # and the episode rule's as before


def test_new_settings_are_validated():
    from skyharvest.settings import parse_settings
    from skyharvest.errors import SkyharvestError

    from skyharvest.settings import ModelAidedConfig

    with pytest.raises(ValueError, match=r"^model\.sim_sync_steps: must be >= 0$"):
        TrainConfig(model=ModelAidedConfig(sim_sync_steps=-1)).validate()
    with pytest.raises(SkyharvestError, match="sim_sync_steps") as err:
        parse_settings({"model": {"sim_sync_steps": -8}})
    assert "\n" not in str(err.value)
    with pytest.raises(SkyharvestError, match="sim_sync_steps: must be int"):
        parse_settings({"model": {"sim_sync_steps": 6.5}})
    assert TrainConfig().model.sim_sync_steps == 64
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match=r"^model\.gamma: must be in \(0, 1\]$"):
            TrainConfig(model=ModelAidedConfig(gamma=bad)).validate()
        with pytest.raises(SkyharvestError, match=r"^settings: model\.gamma: must be in \(0, 1\]$"):
            TrainConfig.from_dict({"model": {"gamma": bad}})
    TrainConfig.from_dict({"model": {"gamma": 1.0}}).validate()


def test_periodic_syncs_keep_determinism_and_resume(tiny, tmp_path):
    """The periodic sync depends only on the agent's gradient-step count, which the checkpoint holds: a resumed
    run ends with the same networks as the unbroken one, and the setting changes the training."""
    import torch

    from skyharvest.agents.checkpoint import CHECKPOINT, read_checkpoint

    cfg = _cfg(sim_sync_steps=8)
    train(tiny, "model-aided", 1, 2, cfg, out=tmp_path / "a")
    train(tiny, "model-aided", 1, 2, cfg, out=tmp_path / "b", stop_after=1)
    train(tiny, "model-aided", 1, 2, cfg, out=tmp_path / "b", resume=True)
    nets = [read_checkpoint(tmp_path / r / CHECKPOINT)["runner"]["agent"] for r in "ab"]
    for k in ("q", "q_target"):
        assert all(torch.equal(nets[0][k][n], nets[1][k][n]) for n in nets[0][k])
    assert nets[0]["gradient_steps"] == nets[1]["gradient_steps"] > 0

    def trained(sync_steps):
        m = ModelAidedDQN(RunContext(tiny, 1, _cfg(sim_sync_steps=sync_steps, sim_max_episodes=32)))
        m.real_episode(1)
        return [p.detach().clone() for p in m.agent.q_target.parameters()]

    assert not all(torch.equal(x, y) for x, y in zip(trained(8), trained(0)))


# --- why the greedy flight relapsed out of the tolerance: the discount ---

def _hover_now_or_later():
    """A tiny point-to-point mission whose only data are hovering at the start (1 per step) or at the end
    (1.05 per step): the undiscounted optimum flies to the end at once and hovers there; discounted by 0.99,
    the data of hovering at the start come earlier and are worth more."""
    from conftest import tiny_scenario_dict
    from skyharvest.scenario import scenario_from_dict

    scenario = scenario_from_dict(tiny_scenario_dict(battery=20.0, start=(0.0, 0.0), end=(150.0, 150.0)),
                                  origin="t")
    world = scenario.world()
    data = np.zeros_like(world.step_data)
    data[world.lattice.start_index, 0], data[world.lattice.end_index, 0] = 1.0, 1.05
    world.step_data = data
    return scenario, world


def _discounted_optimum(world, safety, gamma: float) -> list[int]:
    """The flight maximising the gamma-discounted data (what a DQN with discount gamma converges to)."""
    from skyharvest.world import COST_HALF

    nbr, B = np.maximum(world.lattice.neighbor, 0), safety.battery_half
    V = np.full((B + 1, world.lattice.n), -np.inf)
    V[0, world.lattice.end_index] = 0.0
    policy = np.zeros((B + 1, world.lattice.n), dtype=int)
    for b in range(1, B + 1):
        q = np.full((world.lattice.n, 5), -np.inf)
        for a in range(5):
            if b - COST_HALF[a] >= 0:
                ok = safety.safe[:, b, a]
                q[ok, a] = world.step_data[ok, a] + gamma * V[b - COST_HALF[a], nbr[ok, a]]
        policy[b] = q.argmax(axis=1)
        V[b] = q.max(axis=1)
    p, b, actions = world.lattice.start_index, B, []
    while b > 0:
        actions.append(int(policy[b, p]))
        p, b = int(world.lattice.neighbor[p, actions[-1]]), b - int(COST_HALF[actions[-1]])
    return actions


def test_a_discounted_dqn_cannot_stay_within_the_tolerance_of_the_undiscounted_optimum():
    """The cause of the relapses and of the capped phases (s5_007 of the seed-5 suite: the 0.99-discounted
    optimum of its learned worlds is 2.3-3.8 % short of their DP optimum; simulated phases of 1,200-1,840
    episodes with dqn.gamma, capped at 2,400 with a 2.3 % and a 5.4 % gap once targets were synced faster):
    the DP optimum and the score count undiscounted data, a DQN with discount 0.99 converges to the
    discounted optimum. Here that is 4.8 % short; under the default model.gamma (0.999) the discounted optimum
    is the optimum itself. One simulated batch per phase, 20 phases: the share within the tolerance in the
    last 8 (measured: 0 of 8 with 0.99, 7 of 8 with 0.999)."""
    import torch

    scenario, world = _hover_now_or_later()
    torch.set_num_threads(1)  # again: the first world a process builds resets it (numba's OpenMP start-up)
    cfg = lambda **m: TrainConfig.from_dict(  # noqa: E731
        {"model": {"sim_min_episodes": 16, "sim_max_episodes": 16, "exploration": "none",
                   "sim_batch_size": 64, "sim_updates_per_step": 4, **m}})  # 4 x 64: the measured budget
    m = ModelAidedDQN(RunContext(scenario, 0, cfg()))
    safety, best = m.ctx.safety, optimal_plan(world, m.ctx.safety)
    shortfall = lambda actions: 1 - fly(world, actions, safety).expected_data / best.expected_data  # noqa: E731
    assert shortfall(_discounted_optimum(world, safety, 0.99)) > 0.04  # the discounted optimum: hover at start
    default = TrainConfig().model.gamma
    assert shortfall(_discounted_optimum(world, safety, default)) == pytest.approx(0.0, abs=1e-12)

    def converged_share(gamma: float | None) -> float:
        m = ModelAidedDQN(RunContext(scenario, 0, cfg() if gamma is None else cfg(gamma=gamma)))
        assert m.agent.cfg.gamma == (default if gamma is None else gamma)  # model.gamma, not dqn.gamma (0.99)
        assert m.ctx.cfg.dqn.gamma == 0.99
        m.learned_world, m._plan_exploration = world, lambda: None
        converged = []
        for _ in range(20):
            m._simulate()
            converged.append(m.info["sim_converged"])
        return float(np.mean(converged[12:]))

    discounted, undiscounted = converged_share(0.99), converged_share(None)
    assert discounted <= 0.125 and undiscounted >= 0.5, (discounted, undiscounted)
