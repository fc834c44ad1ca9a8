"""The whole pipeline: determinism for a seed, the report, and the learned world in the env and the DP."""

import numpy as np
import pytest

from skyharvest.env import DataHarvestEnv
from skyharvest.errors import LearningError
from skyharvest.learn.learned_world import (channel_rmse, estimated_positions, fly_random_safe, learned_world,
                                            run_pipeline)
from skyharvest.learn.learner import WorldLearner, learning_config_from_dict
from skyharvest.learn.localize import NodeEstimate
from skyharvest.learn.log import MeasurementLog
from skyharvest.planner import fly, optimal_plan


@pytest.fixture(scope="module")
def run(paper, paper_world):
    return run_pipeline(paper, flights=2, seed=3, true_world=paper_world)


def test_same_seed_same_estimates_bit_for_bit(paper, paper_world, run):
    again = run_pipeline(paper, flights=2, seed=3, true_world=paper_world)
    assert [e.node for e in run.estimates] == [e.node for e in again.estimates]
    for a, b in zip(run.estimates, again.estimates):
        assert a.position.tobytes() == b.position.tobytes() and a.objective == b.objective
    assert all(x.tobytes() == y.tobytes() for x, y in zip(run.log.arrays, again.log.arrays))
    assert run.report.channel_rmse_db == again.report.channel_rmse_db


def test_report_contents(paper, run):
    r = run.report
    unknown = list(np.flatnonzero(~paper.known))
    assert [e.node for e in r.estimates] == unknown
    assert r.flights == 2 and r.new_flights == 2 and r.measurements == len(run.log)
    assert r.measurements % (paper.uav.samples_per_step * len(paper.nodes_xy)) == 0
    for e in r.estimates:
        assert e.error_m == pytest.approx(np.hypot(*(e.position - paper.nodes_xy[e.node])))
        assert e.error_m < 25.0  # two random flights: every node within metres (5 flights: see the benchmark)
    assert 0 < r.channel_rmse_db["los"] < 1.0 and 0 < r.channel_rmse_db["nlos"] < 2.0
    assert r.seconds > 0 and r.timings["total"] >= r.seconds
    js = r.to_json()
    assert {"estimates", "channel_rmse_db", "measurements", "seconds"} <= set(js)
    assert set(js["estimates"][0]) >= {"node", "position", "error_m"}


def test_random_safe_flights_never_need_the_controller(paper, paper_world):
    log = MeasurementLog.for_scenario(paper)
    steps = fly_random_safe(paper_world, log, flights=2, seed=9)
    assert len(log) == steps * paper.uav.samples_per_step * len(paper.nodes_xy)
    assert set(np.unique(log.flight)) == {0, 1}
    # flight ids continue in an existing log, and new flights are new draws, not replays
    fly_random_safe(paper_world, log, flights=1, seed=9)
    assert log.next_flight() == 3
    f0, f2 = log.uav_xy[log.flight == 0], log.uav_xy[log.flight == 2]
    assert f0.shape != f2.shape or not np.array_equal(f0, f2)


def test_learned_world_plugs_into_env_and_planner(paper, paper_world, run):
    world = run.world()
    est = estimated_positions(paper, run.estimates)
    np.testing.assert_array_equal(world.nodes_xy[paper.known], paper.nodes_xy[paper.known])
    np.testing.assert_array_equal(world.nodes_xy[~paper.known], est[~paper.known])
    np.testing.assert_array_equal(world.sigma_db, np.where(world.los, paper.channel.los.sigma_db,
                                                           paper.channel.nlos.sigma_db))
    np.testing.assert_allclose(world.mean_gain_db, run.channel.mean_gain_db(world.distance, world.elevation, world.los))
    assert world.points_xy.shape == paper_world.points_xy.shape
    env = DataHarvestEnv(world)
    env.reset(seed=0)
    done, steps = False, 0
    while not done:
        a = int(np.flatnonzero(env.safe_action_mask())[0])
        _, _, done, _, info = env.step(a)
        assert info["measurements"]["gain_db"].shape == (paper.uav.samples_per_step, len(paper.nodes_xy))
        steps += 1
    assert steps > 0
    plan = optimal_plan(world)
    assert plan.trajectory[-1].tolist() == list(paper.uav.end)
    # the learned world's plan, flown in the true world, is close to the true optimum
    true_opt = optimal_plan(paper_world).expected_data
    assert fly(paper_world, plan.actions).expected_data > 0.9 * true_opt


def test_channel_rmse_of_the_truth_is_zero(paper, paper_world):
    r = channel_rmse(paper_world, paper.channel)
    assert r == {"los": 0.0, "nlos": 0.0}


def test_estimates_must_cover_the_unknown_nodes(paper, run):
    with pytest.raises(LearningError, match="no position estimate"):
        learned_world(paper, run.channel, run.estimates[:-1])
    anchor = NodeEstimate(0, np.zeros(2), 0.0, 0)
    with pytest.raises(LearningError, match="anchor"):
        estimated_positions(paper, [*run.estimates, anchor])


def test_pipeline_refuses_bad_input(paper, paper_world):
    with pytest.raises(LearningError, match="flights"):
        run_pipeline(paper, flights=-1, seed=0, true_world=paper_world)
    with pytest.raises(LearningError, match="seed"):
        run_pipeline(paper, flights=1, seed=-2, true_world=paper_world)
    with pytest.raises(LearningError, match="no measurements"):
        run_pipeline(paper, flights=0, seed=0, true_world=paper_world)


def test_world_learner_matches_pipeline_and_round_trips(paper, run):
    learner = WorldLearner(paper, seed=3)
    assert learner.estimates is None and learner.world() is None
    world = learner.update(run.log)
    np.testing.assert_array_equal(learner.estimates, estimated_positions(paper, run.estimates))
    np.testing.assert_array_equal(world.mean_gain_db, run.world().mean_gain_db)
    other = WorldLearner(paper, seed=3)
    other.load_state_dict(learner.state_dict())
    np.testing.assert_array_equal(other.estimates, learner.estimates)
    assert other.world().mean_gain_db.tobytes() == world.mean_gain_db.tobytes()


def test_learning_settings_are_validated():
    cfg = learning_config_from_dict({"roughness": 0.02, "n_particles": 8, "zoom": [2, 0.5]}, seed=5)
    assert cfg.channel.roughness == 0.02 and cfg.channel.seed == 5
    assert cfg.localize.pso.n_particles == 8 and cfg.localize.zoom == (2.0, 0.5)
    with pytest.raises(LearningError, match="no_such_setting"):
        learning_config_from_dict({"no_such_setting": 1})
    with pytest.raises(LearningError, match="hidden"):
        learning_config_from_dict({"hidden": "big"})
    with pytest.raises(LearningError):
        learning_config_from_dict({"grid_step": -1.0})


def test_learner_fine_tunes_after_its_first_fit(paper, paper_world):
    from skyharvest.learn.learned_world import learn_channel

    log = MeasurementLog.for_scenario(paper)
    fly_random_safe(paper_world, log, 1, 7, penalty=paper.penalty)
    warm, cold = WorldLearner(paper, seed=1), WorldLearner(paper, seed=1, config={"warm_start": False})
    warm.update(log)
    cold.update(log)
    assert not warm.channel.info["warm_start"]  # the first fit is from scratch either way
    first = warm.channel
    fly_random_safe(paper_world, log, 1, 8, penalty=paper.penalty)
    warm.update(log)
    cold.update(log)
    assert warm.channel.info["warm_start"] and warm.channel.info["iterations"] <= warm.config.channel.warm_iter
    np.testing.assert_array_equal(warm.channel.feature_mean, first.feature_mean)  # the previous normalisation
    assert not cold.channel.info["warm_start"]
    fresh = learn_channel(log, paper, cold.config.channel)
    np.testing.assert_array_equal(cold.channel.table(100.0, 700.0).values, fresh.table(100.0, 700.0).values)
    rmse = channel_rmse(paper_world, warm.channel)
    assert rmse["los"] < 0.5 and rmse["nlos"] < 1.0
