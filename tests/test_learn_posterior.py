"""Node posteriors that know what they do not know: radius90_m, mirror basins, coverage, latent link classes.

References are independent of the posterior code: closed forms and brute-force sums for the radius, a
geometry where two positions fit the data exactly alike, and an independent count of how often the truth
falls inside radius90_m over seeded noise draws with the true channel.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import tiny_scenario_dict

from skyharvest.learn.gain_table import GainTable
from skyharvest.learn.localize import Localizer, LocalizeConfig, NodePosterior
from skyharvest.learn.log import MeasurementLog
from skyharvest.learn.objective import NodeObjective
from skyharvest.scenario import scenario_from_dict


class TrueChannel:
    """The scenario's own log-distance channel in the learned channel's interface (no learning error)."""

    def __init__(self, scenario):
        self.c = scenario.channel
        self.sigma_los, self.sigma_nlos = self.c.los.sigma_db, self.c.nlos.sigma_db

    def mean(self, d, los):
        z = self.c.los if los else self.c.nlos
        return z.beta_db - 10.0 * z.alpha * np.log10(d)

    def table(self, height, max_ground, step=0.05):
        ground = np.arange(int(math.ceil(max_ground / step)) + 2) * step
        d = np.hypot(ground, height)
        return GainTable(step, np.stack([self.mean(d, False), self.mean(d, True)]), float(height), np.log10(d))


def open_scenario(node=(140.0, 200.0)):
    """A 300 m x 260 m map without buildings (every link LoS), one anchor and one unknown node."""
    d = tiny_scenario_dict()
    d["city"]["generator"].update(size=[300.0, 260.0], fill=0.0)
    d["uav"].update(start=[100.0, 30.0], end=[100.0, 30.0])
    d["nodes"] = [{"position": [10.0, 10.0], "known": True}, {"position": list(node)}]
    return scenario_from_dict(d, origin="open")


def log_of(scenario, points, rng=None, flights=1):
    """Measurements of every node at ``points`` (true channel; shadowing drawn from ``rng``, none without)."""
    ch = TrueChannel(scenario)
    log = MeasurementLog.for_scenario(scenario)
    h = scenario.uav.altitude - scenario.node_height
    for f in range(flights):
        ground = np.hypot(*(points[:, None, :] - scenario.nodes_xy[None]).transpose(2, 0, 1))
        gain = ch.mean(np.hypot(ground, h), True)
        if rng is not None:
            gain = gain + ch.sigma_los * rng.standard_normal(gain.shape)
        for s in range(0, len(points), 4):
            log.add_step(points[s:s + 4], gain[s:s + 4], f)
    return log


def test_radius_of_two_points_is_the_far_one_when_it_holds_more_than_a_tenth():
    post = NodePosterior(np.array([[0.0, 0.0], [30.0, 40.0]]), np.array([0.8, 0.2]), np.array([1e-3, 1e-3]))
    assert post.radius([0.0, 0.0]) == pytest.approx(50.0, abs=0.01)
    post = NodePosterior(np.array([[0.0, 0.0], [30.0, 40.0]]), np.array([0.95, 0.05]), np.array([1e-3, 1e-3]))
    assert post.radius([0.0, 0.0]) < 0.01
    with pytest.raises(ValueError, match="probability"):
        post.radius([0.0, 0.0], probability=1.0)


def test_radius_of_one_square_cell_matches_a_brute_force_sum():
    """Mass uniform over a 6 m x 6 m square, radius about a point off its centre (asymmetric on purpose)."""
    post = NodePosterior(np.array([[10.0, 20.0]]), np.array([1.0]), np.array([3.0]))
    center = np.array([11.0, 19.5])
    u = (np.arange(600) + 0.5) / 600 * 6.0 - 3.0
    gx, gy = np.meshgrid(10.0 + u, 20.0 + u, indexing="ij")
    d = np.sort(np.hypot(gx - center[0], gy - center[1]).ravel())
    brute = d[int(0.9 * len(d))]
    assert post.radius(center, split=40) == pytest.approx(brute, abs=0.05)
    assert post.radius(center) == pytest.approx(brute, abs=0.5)  # the default split is coarse but close


def test_a_node_that_fits_two_mirror_positions_keeps_both():
    """UAV points all on the line x = 100: a node at (140, 200) and its mirror (60, 200) see the same distances,
    so the data cannot tell them apart and radius90_m must span both."""
    sc = open_scenario((140.0, 200.0))
    points = np.column_stack([np.full(60, 100.0), np.linspace(5.0, 255.0, 60)])
    log = log_of(sc, points)
    est = Localizer(log, sc, LocalizeConfig(), seed=3).run(TrueChannel(sc))[0]
    mirrors = np.array([[140.0, 200.0], [60.0, 200.0]])
    assert min(math.dist(est.position, m) for m in mirrors) < 1.0
    post = est.posterior
    mass = [post.weights[np.hypot(*(post.points - m).T) < 20.0].sum() for m in mirrors]
    assert min(mass) > 0.4 and abs(mass[0] - mass[1]) < 0.1, mass
    assert est.radius90_m > 75.0  # the other mirror is 80 m away
    assert est.to_json()["radius90_m"] == pytest.approx(est.radius90_m)


def test_radius90_covers_the_truth_about_nine_times_in_ten():
    """An independent count over seeded draws (node position and shadowing), true channel, few measurements."""
    rng = np.random.default_rng(2024)
    covered, radii, errors = [], [], []
    path = np.vstack([np.column_stack([np.linspace(20, 280, 14), np.full(14, 40.0)]),
                      np.column_stack([np.full(10, 250.0), np.linspace(60, 240, 10)])])
    for i in range(40):
        node = rng.uniform([30.0, 80.0], [230.0, 240.0])
        sc = open_scenario(tuple(node))
        log = log_of(sc, path, rng)
        est = Localizer(log, sc, LocalizeConfig(), seed=i).run(TrueChannel(sc))[0]
        errors.append(math.dist(est.position, node))
        covered.append(errors[-1] <= est.radius90_m)
        radii.append(est.radius90_m)
    rate = float(np.mean(covered))
    assert 0.75 <= rate <= 0.975, rate
    assert np.median(radii) < 3.0 * np.median(errors)  # sharp, not only wide (a Gaussian's ratio is 1.8)


def test_posterior_weighs_cells_by_their_area():
    """Two basins with the same objective, one a coarse cell (10 m) and one a fine cell (0.5 m): the coarse one,
    400 times larger, must hold about 400 times the mass."""
    from skyharvest.learn.localize import posterior_weights

    values = np.array([5.0, 5.0])
    half = np.array([5.0, 0.25])
    w = posterior_weights(values - 2.0 * np.log((2 * half) ** 2), 1.0)
    assert w[0] / w[1] == pytest.approx(400.0)


@pytest.mark.parametrize("cap,flip", [(None, None), (9.0, 2.0)])
def test_latent_link_class_matches_its_closed_form(cap, flip):
    """With link_prior e, each point costs -2 log((1 - e) exp(-c_map / 2) + e exp(-c_other / 2)): checked against
    the numpy oracle and, for one candidate, against that sum written out."""
    sc = open_scenario()
    ch = TrueChannel(sc)
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [300, 260], (30, 2))
    count = rng.integers(1, 4, 30).astype(float)
    mean = rng.normal(-95, 8, 30)
    ss = rng.uniform(0, 5, 30)
    table = ch.table(sc.uav.altitude - sc.node_height, 500.0)
    hard = NodeObjective(pts, count, mean, ss, table, ch.sigma_los, ch.sigma_nlos, sc.los_index, sc.uav.altitude,
                         sc.node_height)
    soft = NodeObjective(pts, count, mean, ss, table, ch.sigma_los, ch.sigma_nlos, sc.los_index, sc.uav.altitude,
                         sc.node_height, link_prior=0.05)
    cands = rng.uniform([0, 0], [300, 260], (7, 2))
    los = rng.random((7, 30)) < 0.6  # classes of a map, here arbitrary
    np.testing.assert_allclose(soft.values(cands, los, cap, flip), soft._values_reference(cands, los, cap, flip),
                               rtol=1e-10, atol=1e-8)
    if cap is None:
        g = np.hypot(*(cands[0] - pts).T)
        psi_n, psi_l = table.both(g)
        c_l = count / ch.sigma_los**2 * (mean - psi_l) ** 2 + ss / ch.sigma_los**2 \
            + count * math.log(ch.sigma_los**2 / ch.sigma_nlos**2)
        c_n = count / ch.sigma_nlos**2 * (mean - psi_n) ** 2 + ss / ch.sigma_nlos**2
        c_map, c_other = np.where(los[0], c_l, c_n), np.where(los[0], c_n, c_l)
        expect = (-2 * np.log(0.95 * np.exp(-c_map / 2) + 0.05 * np.exp(-c_other / 2))).sum()
        assert soft.values(cands[:1], los[:1])[0] == pytest.approx(expect, rel=1e-9)
        # never above the hard objective's cost plus the prior's price, and below it where a class is wrong
        assert np.all(soft.values(cands, los) <= hard.values(cands, los) - 2 * 30 * math.log(0.95) + 1e-9)
    with pytest.raises(ValueError, match="link_prior"):
        NodeObjective(pts, count, mean, ss, table, 1.0, 1.0, sc.los_index, 60.0, 0.0, link_prior=0.5)


def test_a_wrongly_mapped_link_costs_at_most_the_prior_price():
    """One link whose map class is wrong: the hard objective pays its full misfit, the latent class at most
    -2 log(link_prior) (and the rest of the candidates' cost is unchanged)."""
    sc = open_scenario()
    ch = TrueChannel(sc)
    table = ch.table(sc.uav.altitude - sc.node_height, 500.0)
    pts = np.array([[50.0, 50.0], [200.0, 100.0], [120.0, 230.0]])
    node = np.array([[140.0, 200.0]])
    g = np.hypot(*(node - pts).T)
    psi_n, psi_l = table.both(g)
    mean = np.array([psi_l[0], psi_n[1], psi_l[2]])  # the data: LoS, NLoS, LoS
    los = np.array([[True, True, True]])  # the map calls the second link LoS
    args = (pts, np.ones(3), mean, np.zeros(3), table, ch.sigma_los, ch.sigma_nlos, sc.los_index, 60.0, 0.0)
    hard = NodeObjective(*args).values(node, los)[0]
    soft = NodeObjective(*args, link_prior=0.01).values(node, los)[0]
    log_ratio = math.log(ch.sigma_los**2 / ch.sigma_nlos**2)  # the LoS normalisation of a LoS link
    assert hard - 3 * log_ratio > 20.0  # the wrong link pays a 10+ dB misfit at sigma 1.4 dB
    # two right links at the map's price, the wrong one explained by NLoS at the prior's price
    expect = 2 * (log_ratio - 2 * math.log(0.99)) - 2 * math.log(0.01)
    assert expect - 1e-3 <= soft <= expect + 1e-6


def test_bad_posterior_settings_are_refused_naming_them():
    for kw, name in (({"posterior_fine_step": 3.0}, "posterior_fine_step"), ({"posterior_cells": -1}, "posterior_cells"),
                     ({"link_prior": 0.7}, "link_prior"), ({"posterior_cut": 0.0}, "posterior_cut")):
        with pytest.raises(ValueError, match=name):
            LocalizeConfig(**kw)


class _FlatChannel:
    """A channel whose mean gain is 0 dB everywhere: the cells' means are their residuals."""

    sigma_los = sigma_nlos = 2.0

    def mean_gain_db(self, d, phi, los):
        return np.zeros(np.shape(d))


def _cells(residual_db, points, node=0):
    from skyharvest.learn.channel_data import TrainingSet

    n = len(points)
    return TrainingSet(np.full(n, 100.0), np.full(n, 0.5), np.ones(n, bool), np.asarray(residual_db, float),
                       np.ones(n), np.zeros(n), node=np.full(n, node), point=np.asarray(points, float))


def test_residual_correlation_counts_neighbours_of_a_shared_error():
    """A constant offset on every cell (the same model error everywhere): the factor is 1 + the mean number of
    other points within the radius, counted here by brute force on an uneven, two-axis path."""
    from skyharvest.learn.residual import residual_correlation

    rng = np.random.default_rng(5)
    points = np.vstack([np.column_stack([np.sort(rng.uniform(0, 300, 40)), np.full(40, 10.0)]),
                        np.column_stack([np.full(25, 300.0), np.sort(rng.uniform(20, 200, 25))])])
    brute = np.mean([sum(1 for j in range(len(points)) if j != i and math.dist(points[i], points[j]) <= 30.0)
                     for i in range(len(points))])
    assert residual_correlation(_cells(np.full(len(points), 3.0), points), _FlatChannel(), 30.0) == \
        pytest.approx(1.0 + brute)
    # independent residuals: about 1 (floored there); and 1 with the radius off
    iid = residual_correlation(_cells(rng.normal(0, 2.0, len(points)), points), _FlatChannel(), 30.0)
    assert 1.0 <= iid < 1.6
    assert residual_correlation(_cells(np.full(len(points), 3.0), points), _FlatChannel(), 0.0) == 1.0
    # two nodes: pairs are only within a node (the second node's cells at the same points, alternating sign)
    two = residual_correlation(_cells(np.full(len(points), 3.0), points), _FlatChannel(), 30.0)
    from skyharvest.learn.channel_data import concatenate

    mixed = concatenate(_cells(np.full(len(points), 3.0), points, 0),
                        _cells(3.0 * (-1.0) ** np.arange(len(points)), points, 1))
    assert residual_correlation(mixed, _FlatChannel(), 30.0) < two


def test_model_tempering_widens_the_posterior():
    """The same data, tempered by an overcount of 9 (correlated model error): the radius grows about 3-fold."""
    rng = np.random.default_rng(11)
    sc = open_scenario((170.0, 150.0))
    path = np.vstack([np.column_stack([np.linspace(20, 280, 14), np.full(14, 40.0)]),
                      np.column_stack([np.full(10, 250.0), np.linspace(60, 240, 10)])])
    log = log_of(sc, path, rng, flights=2)
    loc = Localizer(log, sc, LocalizeConfig(), seed=1)
    plain = loc.run(TrueChannel(sc))[0]
    wide = loc.run(TrueChannel(sc), model_tempering=9.0)[0]
    np.testing.assert_allclose(wide.position, plain.position)
    assert wide.tempering >= 9.0 * plain.tempering - 1e-9
    assert 2.0 < wide.radius90_m / plain.radius90_m < 4.5



def test_posterior_draws_read_the_learned_channel_from_its_table(paper, paper_world):
    """The tabulated channel (posterior draws' gains) agrees with the network it tabulates to 0.01 dB on the
    paper lattice's links, both classes; and a draw's anchors keep their known positions."""
    from skyharvest.learn.pipeline import fly_random_safe
    from skyharvest.learn.learner import WorldLearner

    log = MeasurementLog.for_scenario(paper)
    fly_random_safe(paper_world, log, 1, 0)
    learner = WorldLearner(paper, seed=0)
    learner.update(log)
    tab = learner._tabulated()
    w = paper_world
    exact = learner.channel.mean_gain_db(w.distance, w.elevation, w.los)
    for los in (w.los, ~w.los):
        np.testing.assert_allclose(tab.mean_gain_db(w.distance, w.elevation, los),
                                   learner.channel.mean_gain_db(w.distance, w.elevation, los), atol=0.01)
    assert np.abs(exact).min() > 10  # a gain in dB, not a zero table
    draw = learner.sample_world(np.random.default_rng(1))
    np.testing.assert_array_equal(draw.nodes_xy[paper.known], paper.nodes_xy[paper.known])


def test_learner_radii90_are_each_estimates_radius_or_none():
    """WorldLearner.radii90: None before the first update; after it, each unknown node's 90 % radius (a
    positive number, the estimate's radius90_m), and None for an estimate that has no posterior radius."""
    from skyharvest.learn.learner import WorldLearner
    from skyharvest.learn.pipeline import fly_random_safe

    sc = scenario_from_dict(tiny_scenario_dict(), origin="tiny")
    log = MeasurementLog.for_scenario(sc)
    fly_random_safe(sc.world(), log, 2, 0)
    learner = WorldLearner(sc, seed=0, config={"hidden": [8], "activations": ["tanh"], "max_iter": 30,
                                               "n_particles": 4, "iterations": 3, "posterior_cells": 20,
                                               "joint_rounds": 1, "class_em_rounds": 0})
    assert learner.radii90 is None
    learner.update(log)
    radii = learner.radii90
    assert len(radii) == int((~sc.known).sum()) and all(isinstance(r, float) and r > 0 for r in radii)
    assert radii == [e.radius90_m for e in learner.node_estimates]
    learner.node_estimates[0].radius90_m = None
    assert learner.radii90 == [None] + radii[1:]


def test_a_posterior_sharper_than_the_fine_step_is_resolved_around_the_estimate():
    """grid_posterior samples +-1 m around the estimate at a quarter of posterior_fine_step (0.125 m by
    default): an objective r^2 / sigma^2 with sigma = 0.1 m (a Gaussian posterior, T = 1) gets the closed-form
    90 % radius sigma sqrt(-2 ln 0.1) = 0.215 m, not one of a 0.5 m (or coarser) cell."""
    from skyharvest.city import City
    from skyharvest.learn.localize import FeasibleMap
    from skyharvest.learn.posterior import grid_posterior

    sigma, c = 0.1, np.array([50.3, 40.7])

    class Quadratic:
        def values(self, pts):
            return ((np.asarray(pts, dtype=float) - c) ** 2).sum(axis=1) / sigma**2

    cfg = LocalizeConfig()
    fmap = FeasibleMap(City("open", (100.0, 100.0), np.zeros((0, 5))))
    grid = fmap.grid(cfg.grid_step)
    post = grid_posterior(Quadratic(), Quadratic().values(grid), grid, [c], 1.0, cfg, fmap)
    assert post.radius(c, 0.9) == pytest.approx(sigma * math.sqrt(-2.0 * math.log(0.1)), rel=0.2)
    assert post.rms_distance(c) == pytest.approx(sigma * math.sqrt(2.0), rel=0.2)
