"""The whole pipeline: determinism for a seed, the report, and the learned world in the env and the DP."""

import numpy as np
import pytest

from skyharvest.env import DataHarvestEnv
from skyharvest.errors import LearningError
from skyharvest.learn.pipeline import channel_rmse, fly_random_safe, run_pipeline
from skyharvest.learn.learned_world import estimated_positions, learned_world
from skyharvest.learn.learner import WorldLearner, learning_config_from_dict
from skyharvest.learn.localize import NodeEstimate
from skyharvest.learn.log import MeasurementLog
from skyharvest.planner import fly, optimal_plan

import reference as ref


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
    assert {"estimates", "channel_rmse_db", "measurements", "seconds", "timings", "channel", "notes"} <= set(js)
    assert set(js["estimates"][0]) >= {"node", "position", "error_m"}


def test_random_safe_flights_never_need_the_controller(paper, paper_world, monkeypatch):
    seen = []
    step = DataHarvestEnv.step

    def spy(self, action):
        out = step(self, action)
        seen.append((out[4]["overridden"], out[4]["action"] == int(action), out[1] == out[4]["data"]))
        return out

    monkeypatch.setattr(DataHarvestEnv, "step", spy)
    log = MeasurementLog.for_scenario(paper)
    steps = fly_random_safe(paper_world, log, flights=2, seed=9)
    assert len(seen) == steps > 0
    assert seen == [(False, True, True)] * steps  # never overridden, flown as chosen, no penalty
    assert len(log) == steps * paper.uav.samples_per_step * len(paper.nodes_xy)
    assert set(np.unique(log.flight)) == {0, 1}
    for f in (0, 1):  # each flight's last sample point is v_F
        np.testing.assert_allclose(log.uav_xy[log.flight == f][-1], paper.uav.end)
    # flight ids continue in an existing log, and new flights are new draws, not replays
    fly_random_safe(paper_world, log, flights=1, seed=9)
    assert log.next_flight() == 3
    f0, f2 = log.uav_xy[log.flight == 0], log.uav_xy[log.flight == 2]
    assert f0.shape != f2.shape or not np.array_equal(f0, f2)


def test_learned_world_plugs_into_env_and_planner(paper, paper_world, run):
    world = run.world()
    est = estimated_positions(paper, run.estimates)
    np.testing.assert_array_equal(world.nodes_xy[paper.known], paper.nodes_xy[paper.known])
    np.testing.assert_array_equal(world.nodes_xy[~paper.known], [e.position for e in run.estimates])
    _check_tables(paper, world, run.channel, est)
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


class _Offset:
    """The true channel plus a known error per class, optionally growing with distance (error = k d / 100)."""

    def __init__(self, channel, los_err, nlos_err, per_100m=False):
        self.channel, self.los_err, self.nlos_err, self.per_100m = channel, los_err, nlos_err, per_100m

    def mean_gain_db(self, distance, elevation, los):
        err = np.where(los, self.los_err, self.nlos_err) * (np.asarray(distance) / 100 if self.per_100m else 1.0)
        return self.channel.mean_gain_db(distance, elevation, los) + err

    def sigma_db(self, los):
        return self.channel.sigma_db(los)


def test_channel_rmse_hand_values(paper, paper_world):
    assert channel_rmse(paper_world, paper.channel) == {"los": 0.0, "nlos": 0.0}
    r = channel_rmse(paper_world, _Offset(paper.channel, 3.0, -4.0))
    assert r["los"] == pytest.approx(3.0, rel=1e-12) and r["nlos"] == pytest.approx(4.0, rel=1e-12)
    r = channel_rmse(paper_world, _Offset(paper.channel, 0.75, 0.0))  # classes reported apart
    assert r["los"] == pytest.approx(0.75, rel=1e-12) and r["nlos"] == 0.0


def test_channel_rmse_runs_over_every_step_point_and_node(tiny):
    """With an error growing with distance the RMSE depends on the link set: rebuilt from docs/model.md."""
    world = tiny.world()
    lat = world.lattice
    pts = np.unique(np.round(np.concatenate([ref.step_points(tiny, xy, a) for xy in lat.positions
                                             for a in range(5) if ref.on_lattice(tiny, ref.move(tiny, xy, a))]),
                             9), axis=0)
    _, _, los = ref.links(tiny, pts)
    uav = np.column_stack([pts, np.full(len(pts), tiny.uav.altitude)])
    d = np.linalg.norm(uav[:, None, :] - np.column_stack([tiny.nodes_xy, np.zeros(len(tiny.nodes_xy))])[None], axis=2)
    assert los.any() and not los.all()
    r = channel_rmse(world, _Offset(tiny.channel, 1.0, 2.0, per_100m=True))
    assert r["los"] == pytest.approx(np.sqrt(np.mean((d[los] / 100) ** 2)), rel=1e-9)
    assert r["nlos"] == pytest.approx(np.sqrt(np.mean((2 * d[~los] / 100) ** 2)), rel=1e-9)


def _check_tables(scenario, world, channel, nodes_xy, every=7):
    """A learned world's gains and sigmas at links rebuilt from scratch to ``nodes_xy`` (every 7th point)."""
    pts = world.points_xy[::every]
    mu_true, sigma, los = ref.links(scenario, pts, nodes_xy)
    uav = np.column_stack([pts, np.full(len(pts), scenario.uav.altitude)])
    nod = np.column_stack([nodes_xy, np.full(len(nodes_xy), scenario.node_height)])
    diff = uav[:, None, :] - nod[None, :, :]
    d = np.linalg.norm(diff, axis=2)
    phi = np.arcsin(np.hypot(diff[..., 0], diff[..., 1]) / d)
    np.testing.assert_array_equal(world.sigma_db[::every], sigma)
    np.testing.assert_allclose(world.mean_gain_db[::every], channel.mean_gain_db(d, phi, los), rtol=1e-9, atol=1e-9)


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
    est = learner.estimates
    np.testing.assert_array_equal(est[paper.known], paper.nodes_xy[paper.known])  # anchors as known
    np.testing.assert_array_equal(est[~paper.known], [e.position for e in run.estimates])  # same seed, same search
    assert (np.linalg.norm(est - paper.nodes_xy, axis=1) < 25.0).all()
    _check_tables(paper, world, learner.channel, est)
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
    from skyharvest.learn.joint import learn_jointly

    log = MeasurementLog.for_scenario(paper)
    fly_random_safe(paper_world, log, 1, 7, penalty=paper.penalty)
    warm, cold = WorldLearner(paper, seed=1), WorldLearner(paper, seed=1, config={"warm_start": False})
    warm.update(log)
    cold.update(log)
    assert not warm.info["fits"][0]["warm_start"]  # the first fit is from scratch either way
    first = warm.channel
    fly_random_safe(paper_world, log, 1, 8, penalty=paper.penalty)
    warm.update(log)
    cold.update(log)
    assert all(f["warm_start"] and f["iterations"] <= warm.config.channel.warm_iter for f in warm.info["fits"])
    assert warm.info["fits"][0]["labelled"] == warm.info["labelled"] or len(warm.info["fits"]) > 1
    np.testing.assert_array_equal(warm.channel.feature_mean, first.feature_mean)  # the previous normalisation
    assert not cold.info["fits"][0]["warm_start"]
    # without warm starts the learned world is a function of (log, seed) alone
    c = cold.config
    fresh = learn_jointly(log, paper, c.channel, c.localize, c.joint, c.prior, seed=1)
    np.testing.assert_array_equal(cold.channel.table(100.0, 700.0).values, fresh.channel.table(100.0, 700.0).values)
    rmse = channel_rmse(paper_world, warm.channel)
    assert rmse["los"] < 0.5 and rmse["nlos"] < 1.0


def test_report_timings_are_the_phases_durations(run):
    """timings: fly, learn_and_localize and evaluate are consecutive phases, each a duration >= 0, that add up
    to total; learn_and_localize is the report's seconds."""
    t = run.report.timings
    assert all(t[k] >= 0 for k in ("fly", "learn_and_localize", "evaluate", "total"))
    assert t["fly"] + t["learn_and_localize"] + t["evaluate"] == pytest.approx(t["total"], rel=1e-9, abs=1e-9)
    assert t["learn_and_localize"] == run.report.seconds
