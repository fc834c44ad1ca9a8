"""The model-aided loop beyond Algorithm 1 (issue 8): simulated training until the greedy flight is near the
learned optimum, relabelled simulated rewards, and exploring real flights that correct a wrong estimate."""

import numpy as np
import pytest

from skyharvest.agents.algorithm1 import ModelAidedDQN, demonstration, relabel, train_until_near_optimal
from skyharvest.agents.buffers import ReplayBuffer
from skyharvest.settings import TrainConfig
from skyharvest.agents.context import RunContext
from skyharvest.agents.dqn import DQNAgent
from skyharvest.agents.evaluate import evaluate_actions
from skyharvest.agents.planning import ModelAidedPlanning
from skyharvest.env import DataHarvestEnv
from skyharvest.learn.pipeline import fly_random_safe
from skyharvest.learn.learner import WorldLearner
from skyharvest.learn.log import MeasurementLog
from skyharvest.planner import fly, optimal_plan, trajectory_of
from skyharvest.safety import SafetyController
from skyharvest.scenario import load_scenario
from skyharvest.vector_env import VectorHarvest
from skyharvest.world import ACTIONS


class _Counter:
    """A stand-in greedy value: the simulated episodes run so far decide it."""

    def __init__(self, vec, reach_after: int):
        self.vec, self.reach_after, self.calls = vec, reach_after, 0

    def __call__(self):
        self.calls += 1
        return 1.0 if self.episodes() >= self.reach_after else 0.5

    def episodes(self):
        return self.vec.episodes


class _CountingVec(VectorHarvest):
    episodes = 0

    def reset(self, mask=None):
        self.episodes += self.n
        return super().reset(mask)


@pytest.mark.parametrize("reach_after, lo, hi, want", [(48, 0, 400, 48), (0, 32, 400, 32), (10_000, 0, 80, 80),
                                                       (0, 0, 400, 0)])
def test_adaptive_simulated_training_stops_at_the_tolerance(tiny, reach_after, lo, hi, want):
    world = tiny.world()
    vec = _CountingVec(world, 16, 1.0, "expected", np.random.default_rng(0))
    agent = DQNAgent(3, TrainConfig().dqn, 0)
    value = _Counter(vec, reach_after)
    buf = ReplayBuffer(1000, 3)
    t, done, final = train_until_near_optimal(agent, vec, buf, [], 7, lambda o: o, value, 1.0, lo, hi, 0.01)
    assert done == want and vec.episodes == want  # whole batches of 16: 48 = 3 batches
    assert t == 7 + want  # t counts every simulated episode (Algorithm 1)
    assert final == (1.0 if want >= reach_after else 0.5)  # the value of the policy it stopped with


def test_relabelled_rewards_are_the_new_worlds_expected_rewards(tiny):
    """Transitions recorded in one world, relabelled in another: each reward equals what DataHarvestEnv
    (expected rewards) pays for the same chosen action from the same state in the new world."""
    world_a = tiny.world()
    world_b = world_a.with_nodes(world_a.nodes_xy + [15.0, -10.0])
    vec_a = VectorHarvest(world_a, 8, 1.0, "expected", np.random.default_rng(1))
    buf = ReplayBuffer(500, 3)
    rng = np.random.default_rng(2)
    obs = vec_a.reset()
    states = []
    while (vec_a.b > 0).any():
        live = vec_a.b > 0
        a = rng.integers(0, 5, 8)
        states += [(int(p), int(b), int(x)) for p, b, x in zip(vec_a.p[live], vec_a.b[live], a[live])]
        nxt, r, term, _, _ = vec_a.step(a, live)
        buf.add(obs[live], a[live], r[live], nxt[live], term[live])
        obs = nxt
    assert len(buf) == len(states) > 8
    relabel(buf, VectorHarvest(world_b, 8, 1.0, "expected"))
    env = DataHarvestEnv(world_b, penalty=1.0, reward="expected")
    changed = 0
    for i, (p, b, a) in enumerate(states):
        env.reset(seed=0)
        env._p, env._b = p, b  # put the env in the recorded state
        _, reward, *_ = env.step(a)
        assert buf.reward[i] == pytest.approx(reward, rel=1e-6), i
        changed += not np.isclose(reward, VectorHarvest(world_a, 1).expected_reward(p, b, a))
    assert changed > len(states) // 2  # the worlds really differ


@pytest.fixture(scope="module")
def round_trip():
    return load_scenario("round-trip")


def test_planner_corrects_a_wrong_first_estimate_within_a_few_flights(round_trip):
    """A first flight that only hovers at the start (start = end) leaves the unknown nodes 50-300 m off and the
    plan on that world at 0.88 of the optimum; exploring flights (plans on posterior samples) fix it."""
    ctx = RunContext(round_trip, 0, TrainConfig())
    m = ModelAidedPlanning(ctx)
    m.plan = m.explore_plan = [0] * int(2 * round_trip.uav.battery)  # hover for the whole mission
    scores, errors, explored = [], [], []
    for e in range(1, 5):
        m.real_episode(e)
        scores.append(evaluate_actions(ctx.world, ctx.safety, m.evaluation_actions(), ctx.optimum).score)
        errors.append(max(m.localization_error()))
        explored.append(m.info["explored"])
    assert scores[0] < 0.9 and errors[0] > 40.0  # the wrong first estimate
    assert explored[1] and min(scores[2:]) >= 0.95 and errors[-1] < 20.0, (scores, errors)


def test_exploring_real_flight_is_the_sampled_worlds_plan(tiny):
    """While the learned world is uncertain, model-aided DQN's next real flight is the DP plan of a posterior
    sample (executed unchanged: a plan is always safe), and it is logged as that real episode."""
    cfg = TrainConfig.from_dict({"dqn": {"hidden": [16], "learning_starts": 16, "batch_size": 16},
                                 "model": {"sim_max_episodes": 32, "explore_uncertainty_m": 0.0},
                                 "learning": {"max_iter": 60, "warm_iter": 20}})
    ctx = RunContext(tiny, 0, cfg)
    m = ModelAidedDQN(ctx)
    m.real_episode(1)
    plan = list(m.explore_plan)
    assert plan and m.info["uncertainty_m"] is not None
    before = len(m.log)
    m.real_episode(2)
    assert m.info["explored"]
    flown = m.log.uav_xy[before:]
    # the logged sample points of episode 2 follow the plan's lattice moves
    f = fly(ctx.world, plan, ctx.safety)
    assert not any(f.overridden)
    S = tiny.uav.samples_per_step
    starts = np.asarray(tiny.uav.start) + np.cumsum([[0, 0]] + [ACTIONS[a] * tiny.uav.step for a in f.executed],
                                                   axis=0)[:-1]
    K = len(tiny.nodes_xy)
    ends = flown.reshape(len(plan), S, K, 2)[:, -1, 0]  # last sample of each step
    np.testing.assert_allclose(ends, starts + ACTIONS[f.executed] * tiny.uav.step)


def test_demonstration_is_the_optimal_flight(paper):
    """The demonstration's rewards add up to the DP optimum (the value table, not a re-flight), its states
    are the plan's trajectory, and only its last transition is terminal."""
    world = paper.world()
    vec = VectorHarvest(world, 4, 1.0, "expected")
    plan = optimal_plan(world, vec.safety)
    obs, action, reward, next_obs, terminal = demonstration(vec, plan.actions)
    assert reward.sum() == pytest.approx(plan.expected_data, rel=1e-9)
    np.testing.assert_array_equal(action, plan.actions)
    p, b = vec.decode(obs)
    np.testing.assert_allclose(world.lattice.positions[p], trajectory_of(world, plan.actions)[:-1])
    p_next, b_next = vec.decode(next_obs)
    np.testing.assert_array_equal(p[1:], p_next[:-1])
    assert p_next[-1] == world.lattice.end_index and b_next[-1] == 0 and b[0] == world.battery_half
    np.testing.assert_array_equal(terminal, [0.0] * (len(action) - 1) + [1.0])


def test_adaptive_training_replays_the_demonstration_every_batch(tiny):
    world = tiny.world()
    vec = _CountingVec(world, 16, 1.0, "expected", np.random.default_rng(0))
    agent = DQNAgent(3, TrainConfig().dqn, 0)
    obs, action, reward, next_obs, terminal = demonstration(vec, optimal_plan(world, vec.safety).actions)
    marked = (obs, action, np.full_like(reward, -999.0), next_obs, terminal)  # a reward no episode earns
    buf = ReplayBuffer(5000, 3)
    train_until_near_optimal(agent, vec, buf, [], 0, lambda o: o, _Counter(vec, 48), 1.0, 0, 400, 0.01, marked)
    assert int((buf.reward[:len(buf)] == -999.0).sum()) == 3 * len(action)  # one copy per batch of 16


def test_posterior_expected_plan_is_best_on_average_over_the_draws(round_trip):
    """The plan of ``expected_world`` maximises the mean, over the most likely world and the same draws, of
    each world's own expected data of a flight (docs/model.md section 8 flown per world): no candidate plan
    (the most likely world's optimum, each draw's optimum) does better on that average."""
    world = round_trip.world()
    log = MeasurementLog.for_scenario(round_trip)
    fly_random_safe(world, log, flights=1, seed=2)
    learner = WorldLearner(round_trip, seed=0)
    learner.update(log)
    assert learner.expected_world(np.random.default_rng(7), 0).step_data.tobytes() == \
        learner.world().step_data.tobytes()
    mean_world = learner.expected_world(np.random.default_rng(7), 6)
    rng = np.random.default_rng(7)
    worlds = [learner.world()] + [learner.sample_world(rng) for _ in range(6)]
    safety = SafetyController(world.lattice, world.battery_half)
    average = lambda actions: np.mean([fly(w, actions, safety).expected_data for w in worlds])  # noqa: E731
    best = optimal_plan(mean_world, safety)
    assert average(best.actions) == pytest.approx(best.expected_data, rel=1e-9)
    candidates = [optimal_plan(w, safety).actions for w in worlds]
    assert max(average(c) for c in candidates) <= average(best.actions) + 1e-9
    assert len({tuple(c) for c in candidates}) > 1  # the draws really disagree
