"""Learning the world when anchors are not enough (issue 8): the correction-marginalised objective against a
brute force per raw measurement, the correction's prior, node posteriors, the one-anchor NLoS scenario,
noise-free joint recovery, and posterior sampling."""

import math

import numpy as np
import pytest

from skyharvest.city import City
from skyharvest.geometry import los_reference
from skyharvest.learn.channel_data import TrainingSet
from skyharvest.learn.channel_net import ChannelNetConfig
from skyharvest.learn.joint import JointConfig, learn_jointly
from skyharvest.learn.pipeline import fly_random_safe, learn_channel, run_pipeline
from skyharvest.learn.learner import LearningConfig
from skyharvest.learn.learner import WorldLearner
from skyharvest.learn.localize import FeasibleMap, NodeObjective, NodePosterior, local_minima, posterior_weights
from skyharvest.learn.log import MeasurementLog
from skyharvest.learn.priors import ChannelPrior, CorrectedChannel, CorrectionPrior
from skyharvest.world import World

from conftest import measured_links


class _NoiseFree:
    def __init__(self, channel):
        self.channel = channel

    def mean_gain_db(self, distance, elevation, los):
        return self.channel.mean_gain_db(distance, elevation, los)

    def sigma_db(self, los):
        return np.zeros(np.shape(los))


def test_marginal_objective_matches_a_brute_force_over_raw_measurements(paper):
    """-2 log p(g | c) with each class's affine correction integrated out, computed per raw measurement with
    an explicit design matrix and np.linalg (no per-point statistics, no tables, no vectorised sums)."""
    log = MeasurementLog.for_scenario(paper)
    fly_random_safe(paper.world(), log, flights=1, seed=4)
    channel = learn_channel(log, paper, ChannelNetConfig(max_iter=50))
    prec = np.array([[[0.5, 0.1], [0.1, 2.0]], [[0.2, 0.0], [0.0, 1.0]]])  # NLoS, LoS: chosen by hand
    k = 5
    points, count, mean, ss = log.point_statistics([k])
    table = channel.table(paper.uav.altitude - paper.node_height, 1001.0)
    obj = NodeObjective(points, count[:, 0], mean[:, 0], ss[:, 0], table, channel.sigma_los, channel.sigma_nlos,
                        paper.los_index, paper.uav.altitude, paper.node_height, CorrectionPrior(prec))
    rng = np.random.default_rng(1)
    cands = np.vstack([paper.nodes_xy[k], rng.uniform([0, 0], paper.city.size, (4, 2))])
    fast = obj.values(cands)
    sl2, sn2 = channel.sigma_los**2, channel.sigma_nlos**2
    for c, f in zip(cands, fast):
        g, d, phi, w = measured_links(paper, log, k, c)
        r = g - channel.mean_gain_db(d, phi, w)
        want = math.log(sl2 / sn2) * w.sum()
        for z, s2 in ((0, sn2), (1, sl2)):
            m = w == bool(z)
            X = np.column_stack([np.ones(m.sum()), np.log10(d[m]) - 2.0])
            A = X.T @ X / s2 + prec[z]
            t = X.T @ r[m] / s2
            want += (r[m] ** 2).sum() / s2 - t @ np.linalg.solve(A, t)
            want += np.linalg.slogdet(A)[1] - np.linalg.slogdet(prec[z])[1]
        assert f == pytest.approx(want, rel=1e-6)
    # a correction known exactly (huge precision) is no correction: eq. 18 itself
    exact = NodeObjective(points, count[:, 0], mean[:, 0], ss[:, 0], table, channel.sigma_los, channel.sigma_nlos,
                          paper.los_index, paper.uav.altitude, paper.node_height)
    pinned = NodeObjective(points, count[:, 0], mean[:, 0], ss[:, 0], table, channel.sigma_los, channel.sigma_nlos,
                           paper.los_index, paper.uav.altitude, paper.node_height,
                           CorrectionPrior(np.tile(np.eye(2) * 1e12, (2, 1, 1))))
    np.testing.assert_allclose(pinned.values(cands), exact.values(cands), rtol=1e-6)


def test_correction_prior_from_data_by_hand():
    """Two LoS measurements at 100 m and 1000 m (x = 0, 1), none in NLoS, floors switched off."""
    prior = ChannelPrior(floor_level_db=0.0, floor_slope_db=0.0)
    data = TrainingSet.from_measurements([100.0, 1000.0], [1.0, 1.0], [True, True], [-80.0, -100.0])
    cp = CorrectionPrior.from_data(data, sigma_los=2.0, sigma_nlos=3.0, prior=prior)
    info = np.array([[2.0, 1.0], [1.0, 1.0]]) / 4.0  # sum n / sigma^2 [1, x; x, x^2]
    np.testing.assert_allclose(cp.precision[1], info + np.diag([1 / 10.0**2, 1 / 4.0**2]))
    np.testing.assert_allclose(cp.precision[0], np.diag([1 / 15.0**2, 1 / 7.5**2]))  # the prior alone
    # the floor adds model error as a line centred on the data (x = 0.5 here): at the data it is the level floor
    floored = CorrectionPrior.from_data(data, 2.0, 3.0, ChannelPrior(floor_level_db=1.0, floor_slope_db=2.0))
    cov = np.linalg.inv(floored.precision[1]) - np.linalg.inv(cp.precision[1])
    at = lambda x: np.array([1.0, x]) @ cov @ np.array([1.0, x])  # noqa: E731
    assert at(0.5) == pytest.approx(1.0) and at(1.5) == pytest.approx(1.0 + 4.0)


def test_corrected_channel_adds_its_line_per_class():
    class Flat:
        def mean_gain_db(self, d, phi, los):
            return np.full(np.shape(d), -90.0)

        def sigma_db(self, los):
            return np.where(los, 1.0, 2.0)

    ch = CorrectedChannel(Flat(), np.array([[1.0, -5.0], [3.0, 2.0]]))
    d = np.array([100.0, 1000.0, 100.0, 10.0])
    los = np.array([False, False, True, True])
    np.testing.assert_allclose(ch.mean_gain_db(d, np.zeros(4), los), [-89.0, -94.0, -87.0, -89.0])
    np.testing.assert_array_equal(ch.sigma_db(los), [2.0, 2.0, 1.0, 1.0])


def test_posterior_weights_rms_and_sampling():
    np.testing.assert_allclose(posterior_weights(np.array([10.0, 12.0, np.inf, np.nan]), 1.0),
                               np.array([1.0, math.exp(-1.0), 0.0, 0.0]) / (1.0 + math.exp(-1.0)))
    np.testing.assert_allclose(posterior_weights(np.array([10.0, 12.0]), 2.0)[1], math.exp(-0.5) / (1 + math.exp(-0.5)))
    post = NodePosterior(np.array([[50.0, 50.0], [70.0, 50.0]]), np.array([0.75, 0.25]), np.array([1.0, 5.0]))
    # E|X - c|^2 by hand: each point's squared offset plus a uniform square's variance 2 h^2 / 3
    want = math.sqrt(0.75 * (2 / 3) + 0.25 * (400.0 + 2 * 25 / 3))
    assert post.rms_distance([50.0, 50.0]) == pytest.approx(want)
    fmap = FeasibleMap(City("open", (200.0, 200.0), np.zeros((0, 5))))
    s = post.sample(np.random.default_rng(0), fmap, n=40000)
    near = np.abs(s - [50.0, 50.0]).max(axis=1) <= 1.0
    assert near.mean() == pytest.approx(0.75, abs=0.01)
    assert np.sqrt(((s - [50.0, 50.0]) ** 2).sum(axis=1).mean()) == pytest.approx(want, rel=0.02)
    # samples stay feasible: a building over part of the second cell pushes them out
    city = City("one", (200.0, 200.0), np.array([[68.0, 45.0, 80.0, 60.0, 20.0]]))
    s = post.sample(np.random.default_rng(1), FeasibleMap(city), n=2000)
    assert not city.inside_building(s).any()


def test_local_minima_on_a_grid_with_holes():
    grid = np.array([[x, y] for x in range(5) for y in range(4) if (x, y) != (2, 2)], float) * 10.0
    vals = np.array([(x - 1) ** 2 + (y - 1) ** 2 for x, y in (grid / 10).astype(int)], float)
    vals[grid.tolist().index([40.0, 30.0])] = -1.0  # a second basin in the far corner
    mins = local_minima(grid, vals, 10.0)
    assert sorted(map(tuple, grid[mins])) == [(10.0, 10.0), (40.0, 30.0)]


@pytest.fixture(scope="module")
def one_anchor(request):
    from skyharvest.scenario import load_scenario

    sc = load_scenario("one-anchor-nlos")
    return sc, sc.world()


def test_one_anchor_that_only_sees_nlos_localizes_its_nodes(one_anchor):
    """The only anchor never sees the UAV in LoS: the paper's recipe has no LoS curve; the joint learner takes
    it from the unknown nodes' own measurements. Measured (seeds 0-2, 5 flights): joint worst 6.9 m, LoS RMSE
    0.18-1.15 dB; anchors only: LoS RMSE 4.6 dB (the prior line)."""
    sc, world = one_anchor
    joint = run_pipeline(sc, 5, 0, true_world=world)
    log = joint.log
    anchor = int(np.flatnonzero(sc.known)[0])
    xy, _, _ = log.select([anchor])
    uav = np.column_stack([xy, np.full(len(xy), sc.uav.altitude)])
    node = np.tile([*sc.nodes_xy[anchor], sc.node_height], (len(xy), 1))
    assert not los_reference(sc.city.boxes, node, uav).any()  # truly NLoS at every measurement
    errors = [e.error_m for e in joint.estimates]
    assert max(errors) < 5.0 and np.median(errors) < 2.5, errors
    assert joint.report.channel_rmse_db["los"] < 1.0
    assert any("no LoS measurement" in n for n in joint.report.notes)
    alone = run_pipeline(sc, 0, 0, log=log, true_world=world, config=LearningConfig(joint=JointConfig(joint=False)))
    assert alone.report.channel_rmse_db["los"] > 4.0  # the prior alone cannot know this city's LoS curve
    assert all(e.uncertainty_m is not None and e.uncertainty_m > 0 for e in joint.estimates)


def test_joint_fit_on_noise_free_measurements_recovers_channel_and_positions(paper, paper_world):
    """Measured over flight seeds 0-4 (3 noise-free flights): worst node 0.27 m, channel RMSE <= 0.009 dB."""
    world = World.from_scenario(paper, channel=_NoiseFree(paper.channel), name="noise-free")
    log = MeasurementLog.for_scenario(paper)
    fly_random_safe(world, log, flights=3, seed=0)
    fit = learn_jointly(log, paper, seed=0)
    errors = sorted(math.dist(e.position, paper.nodes_xy[e.node]) for e in fit.estimates)
    assert errors[-1] < 0.5, errors
    from skyharvest.learn.pipeline import channel_rmse

    rmse = channel_rmse(paper_world, fit.channel)
    assert rmse["los"] < 0.05 and rmse["nlos"] < 0.05, rmse
    assert fit.info["labelled"]  # unknown nodes did join the channel fit


def test_sampled_worlds_follow_the_posterior(paper, paper_world):
    """A confident learner draws worlds close to its estimate; the draws differ, and the same seed repeats."""
    log = MeasurementLog.for_scenario(paper)
    fly_random_safe(paper_world, log, flights=2, seed=3)
    learner = WorldLearner(paper, seed=0)
    learner.update(log)
    draws = [learner.sample_world(np.random.default_rng(s)) for s in (0, 1, 0)]
    assert draws[0].nodes_xy.tobytes() == draws[2].nodes_xy.tobytes()
    assert draws[0].nodes_xy.tobytes() != draws[1].nodes_xy.tobytes()
    np.testing.assert_array_equal(draws[0].nodes_xy[paper.known], paper.nodes_xy[paper.known])
    for e in learner.node_estimates:
        spread = [math.dist(d.nodes_xy[e.node], e.position) for d in draws]
        assert max(spread) < 5 * e.uncertainty_m + 5.0


def test_info_reports_each_class_correction_sd_at_100_m():
    """info["correction_sd_100m_db"]: the corrected curve's standard deviation at 100 m per class. On the
    tiny scenario the anchors' links are all LoS: the NLoS value is the prior's alone, by hand
    sqrt(nlos_gain_100m_sd^2 + floor_level_db^2) = sqrt(15^2 + 0.25^2) dB; the LoS one is fixed by the data
    (below 1 dB), and both are the correction's sd_at(100 m) of their own class."""
    from skyharvest.learn.learner import learning_config_from_dict
    from skyharvest.scenario import scenario_from_dict

    from conftest import tiny_scenario_dict

    sc = scenario_from_dict(tiny_scenario_dict(), origin="tiny")
    log = MeasurementLog.for_scenario(sc)
    fly_random_safe(sc.world(), log, 2, 0)
    c = learning_config_from_dict({"hidden": [8], "activations": ["tanh"], "max_iter": 30, "n_particles": 4,
                                   "iterations": 3, "posterior_cells": 20, "joint_rounds": 1, "class_em_rounds": 0})
    fit = learn_jointly(log, sc, c.channel, c.localize, c.joint, c.prior, seed=0)
    sd = fit.info["correction_sd_100m_db"]
    assert sd["nlos"] == pytest.approx(math.hypot(15.0, 0.25), rel=1e-9)
    assert 0.0 < sd["los"] < 1.0
    assert sd == {"los": fit.correction.sd_at(100.0, True), "nlos": fit.correction.sd_at(100.0, False)}
