"""The fleet's DQN methods (agents/fleet_dqn.py) on a tiny two-UAV fleet of a non-square map, scored against
the exact joint optimum (fleet_planner's DP)."""

import copy
import types

import numpy as np
import pytest
import torch

from skyharvest import fleet_planner
from skyharvest.agents.fleet_dqn import FleetEncoder, FleetIQL, FleetModelAidedDQN
from skyharvest.fleet import Fleet
from skyharvest.fleet_env import FleetHarvestEnv
from skyharvest.scenario import scenario_from_dict
from skyharvest.settings import DQNConfig, ModelAidedConfig, TrainConfig

from test_fleet_env import fleet_dict

IQL_CFG = TrainConfig(dqn=DQNConfig(kappa=0.1, learning_starts=64, target_sync=2))
MA_CFG = TrainConfig(model=ModelAidedConfig(sim_min_episodes=16, sim_max_episodes=400))
FIXED_CFG = TrainConfig(model=ModelAidedConfig(sim_schedule="fixed", sim_episodes=32, sim_parallel=8, relabel=False))


@pytest.fixture(autouse=True)
def one_thread(fleet):
    """One torch thread (the fleet's first numba kernels may reset torch's pool: set after building it)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def fleet():
    return Fleet.from_scenario(scenario_from_dict(fleet_dict(), origin="tiny fleet"))


@pytest.fixture(scope="module")
def best(fleet):
    plan = fleet_planner.best_plan(fleet)
    assert plan.exact
    return plan.best_expected_data


def make_ctx(fleet, seed, cfg):
    """A minimal run context: real flights on the true fleet with sampled rewards, one seed per flight;
    ``steps`` counts the real joint steps."""
    ctx = types.SimpleNamespace(fleet=fleet, seed=seed, cfg=cfg, flights=0, steps=0)
    env = FleetHarvestEnv(fleet, penalty=1.0, reward="sampled")

    def fly_real(choose, on_step=None):
        ctx.flights += 1
        obs, _ = env.reset(seed=[seed, ctx.flights])
        while env.agents:
            acts = choose(obs, env)
            nxt, r, term, _, infos = env.step(acts)
            ctx.steps += 1
            if on_step is not None:
                on_step(obs, acts, r, nxt, term, infos)
            obs = nxt  # as the fleet training loop does: the UAVs that just landed too

    ctx.fly_real = fly_real
    return ctx


def params(method):
    nets = [a.q for a in method.agents] if hasattr(method, "agents") else [method.agent.q]
    return torch.cat([p.detach().flatten() for q in nets for p in q.parameters()])


def score(fleet, best, method):
    flight = fleet.fly(method.evaluation_actions())
    assert flight.executed == method.evaluation_actions()  # executed actions: replaying them overrides nothing
    return flight.expected_data / best


def run(method, episodes, start=1):
    for e in range(start, start + episodes):
        method.real_episode(e)
    return method


def test_encoder_layout_by_hand(fleet):
    enc = FleetEncoder(fleet, "onehot-battery")
    # per UAV: 5 lattice columns + 4 rows + battery one-hot (9 and 7 levels), then the 2-way UAV one-hot
    assert enc.dim == (5 + 4 + 9) + (5 + 4 + 7) + 2
    obs, _ = FleetHarvestEnv(fleet, reward="expected").reset()
    x = enc(obs["uav_1"])
    # UAV 0 at (50, 50): column 1, row 1, battery 8; UAV 1 at (50, 100): column 1, row 2, battery 6
    want = np.zeros(enc.dim)
    want[[1, 5 + 1, 9 + 8, 18 + 1, 18 + 5 + 2, 18 + 9 + 6, 34 + 1]] = 1
    np.testing.assert_array_equal(x, want)


def test_iql_is_deterministic(fleet):
    a = run(FleetIQL(make_ctx(fleet, 3, IQL_CFG)), 4)
    b = run(FleetIQL(make_ctx(fleet, 3, IQL_CFG)), 4)
    c = run(FleetIQL(make_ctx(fleet, 4, IQL_CFG)), 4)
    assert torch.equal(params(a), params(b)) and a.evaluation_actions() == b.evaluation_actions()
    assert not torch.equal(params(a), params(c))
    assert len(a.agents) == 2 and not torch.equal(*(torch.cat([p.flatten() for p in q.q.parameters()])
                                                    for q in a.agents))  # one network per UAV


def test_model_aided_is_deterministic(fleet):
    a = run(FleetModelAidedDQN(make_ctx(fleet, 3, FIXED_CFG), learned_fleet=lambda: fleet), 1)
    b = run(FleetModelAidedDQN(make_ctx(fleet, 3, FIXED_CFG), learned_fleet=lambda: fleet), 1)
    assert torch.equal(params(a), params(b)) and a.evaluation_actions() == b.evaluation_actions()
    assert a.episode_info()["sim_episodes"] == 32


@pytest.mark.parametrize("kind", ["iql", "model-aided"])
def test_resume_continues_exactly(fleet, kind):
    def build(ctx):
        if kind == "iql":
            return FleetIQL(ctx)
        return FleetModelAidedDQN(ctx, learned_fleet=lambda: fleet, real_epsilon=0.2)

    cfg = IQL_CFG if kind == "iql" else FIXED_CFG
    ctx = make_ctx(fleet, 5, cfg)
    m = run(build(ctx), 2)
    saved, flights = copy.deepcopy(m.state_dict()), ctx.flights
    run(m, 2, start=3)
    ctx2 = make_ctx(fleet, 5, cfg)
    ctx2.flights = flights
    m2 = build(ctx2)
    m2.load_state_dict(saved)
    run(m2, 2, start=3)
    assert torch.equal(params(m), params(m2))
    assert m.evaluation_actions() == m2.evaluation_actions() and m.episode_info() == m2.episode_info()
    assert m.t == m2.t and m.t > 0
    # the buffers continue too: same transitions
    for b, b2 in zip(*((x.buffers if kind == "iql" else [x.real_buffer, x.sim_buffer]) for x in (m, m2))):
        assert len(b) == len(b2) > 0
        np.testing.assert_array_equal(b.obs[: len(b)], b2.obs[: len(b2)])
        np.testing.assert_array_equal(b.reward[: len(b)], b2.reward[: len(b2)])


def test_iql_improves_its_greedy_score(fleet, best):
    m = FleetIQL(make_ctx(fleet, 0, IQL_CFG))
    scores = [score(fleet, best, run(m, 1, start=e)) for e in range(1, 31)]
    assert max(scores) <= 1 + 1e-9
    first, last = np.mean(scores[:5]), np.mean(scores[-3:])
    assert last >= 0.85 and last > first + 0.2, (first, last)
    assert m.episode_info()["epsilon"] < 0.1  # exp(-0.1 * 29) of the way from 1 to 0.02


def test_model_aided_in_the_true_fleet_reaches_the_optimum(fleet, best):
    logged = []
    ctx = make_ctx(fleet, 0, MA_CFG)
    m = FleetModelAidedDQN(ctx, learned_fleet=lambda: fleet,
                           log_step=lambda e: (lambda *step: logged.append((e, sorted(step[1])))))
    fly, at_flight = ctx.fly_real, []

    def fly_real(choose, on_step=None):
        at_flight.append(m.agent.gradient_steps)
        fly(choose, on_step)

    ctx.fly_real = fly_real
    scores = []
    for e in range(1, 4):
        m.real_episode(e)
        scores.append(score(fleet, best, m))
    assert at_flight[0] > 0  # a learned fleet before the first flight (a prior) is trained in first
    assert at_flight[0] < at_flight[1] < at_flight[2]  # and after every flight
    assert max(scores) >= 0.9 and scores[-1] >= 0.9, scores
    info = m.episode_info()
    assert info["learned"] and info["learned_best"] == pytest.approx(best) and info["sim_episodes"] >= 16
    # every real step went to the log hook of its episode, and to the real buffer (one row per acting UAV)
    assert len(logged) == ctx.steps and [e for e, _ in logged] == sorted(e for e, _ in logged)
    assert {e for e, _ in logged} == {1, 2, 3}
    assert len(m.real_buffer) == sum(len(agents) for _, agents in logged)


def test_model_aided_without_a_learned_fleet_only_flies(fleet):
    ctx = make_ctx(fleet, 0, MA_CFG)
    m = run(FleetModelAidedDQN(ctx, learned_fleet=lambda: None), 2)
    assert m.episode_info() == {"learned": False} and len(m.sim_buffer) == 0 and m.agent.gradient_steps == 0
    assert ctx.flights == 2 and len(m.real_buffer) > 0
    with pytest.raises(ValueError, match="learned_fleet"):
        FleetModelAidedDQN(ctx)
    with pytest.raises(ValueError, match="real_epsilon"):
        FleetModelAidedDQN(ctx, learned_fleet=lambda: fleet, real_epsilon=2.0)


def test_relabel_empties_the_simulated_buffer(fleet):
    """With relabel the simulated replay holds the last phase only (32 episodes of at most 8 + 6 UAV steps);
    without it every phase's (two in episode 1: before the flight and after it; one in episode 2)."""
    sizes = {}
    for relabel in (True, False):
        cfg = TrainConfig(model=ModelAidedConfig(sim_schedule="fixed", sim_episodes=32, sim_parallel=8, relabel=relabel))
        m = run(FleetModelAidedDQN(make_ctx(fleet, 0, cfg), learned_fleet=lambda: fleet), 2)
        sizes[relabel] = len(m.sim_buffer)
    assert 32 * 7 <= sizes[True] <= 32 * 14 < 3 * 32 * 7 <= sizes[False] <= 3 * 32 * 14
