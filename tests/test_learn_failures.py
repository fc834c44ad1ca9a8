"""Learning paths the main tests do not take: Adam, the linear distance feature, best of several inits,
warm-start refusal, non-finite and diverged fits, GainTable clamping; localization's robust scan cap,
start separation, node subsets and an empty scan grid; PSO's NaN handling and ``tol``."""

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

import skyharvest.learn.channel_net as cn
from skyharvest.city import City
from skyharvest.errors import LearningError
from skyharvest.learn.channel_net import ChannelNetConfig, GainTable, TrainingSet, train_channel
from skyharvest.learn.localize import LocalizeConfig, NodeObjective, _pick_starts, localize_nodes
from skyharvest.learn.log import MeasurementLog
from skyharvest.learn.pso import PSOConfig, pso

from conftest import ground_links, noise_free_training_set

SL, SN, H = math.sqrt(2.0), math.sqrt(5.0), 60.0


def _geometry(ground):
    return ground_links(ground, H)


@pytest.fixture(scope="module")
def noise_free_set(paper):
    """Exact mean gains of the true channel, both classes, ground distances 0-400 m."""
    return noise_free_training_set(paper, 300, 400.0, 500.0, H)


def _rmse(ch, paper, ground=np.linspace(0.0, 400.0, 101)):
    d, phi = _geometry(ground)
    errs = [ch.mean_gain_db(d, phi, np.full(len(d), f)) - paper.channel.mean_gain_db(d, phi, np.full(len(d), f))
            for f in (True, False)]
    return float(np.sqrt(np.mean(np.square(errs))))


# ---- channel network ---------------------------------------------------------------------------------
def test_adam_fits_and_spends_its_epochs(paper, noise_free_set):
    # line=False: the plain network (the line's closed-form start would fit this data whatever the lr)
    cfg = ChannelNetConfig(optimizer="adam", max_iter=150, roughness=0.0, line=False)
    ch = train_channel(noise_free_set, SL, SN, cfg)
    assert ch.info["iterations"] == 150
    assert _rmse(ch, paper) < 0.5
    slow = train_channel(noise_free_set, SL, SN, dataclasses.replace(cfg, lr=1e-5))
    assert _rmse(slow, paper) > 5.0  # lr is honoured


def test_linear_distance_feature_is_used_in_training_and_prediction(paper, noise_free_set):
    cfg = ChannelNetConfig(distance_feature="linear", max_iter=300)
    ch = train_channel(noise_free_set, SL, SN, cfg)
    d, los, n = noise_free_set.distance, noise_free_set.los, noise_free_set.count
    w = n / np.where(los, SL**2, SN**2)
    # metres, not log10 (the training cells are pooled in 0.001-decade bins: their mean distance moves ~1e-7)
    assert ch.feature_mean[0] == pytest.approx(np.average(d, weights=w), rel=1e-6)
    assert ch.info["fit_rmse_db"] < 0.5 and _rmse(ch, paper) < 0.5


def test_best_of_several_inits_is_kept(noise_free_set, monkeypatch):
    finals = []
    optimise = cn._optimise

    def spy(net, loss_fn, config):
        iters = optimise(net, loss_fn, config)
        finals.append(float(loss_fn().detach()))
        return iters

    monkeypatch.setattr(cn, "_optimise", spy)
    for seed in range(10):  # a seed whose best initialisation is not the last one trained
        finals.clear()
        ch = train_channel(noise_free_set, SL, SN, ChannelNetConfig(inits=3, max_iter=15, seed=seed))
        if int(np.argmin(finals)) != 2:
            break
    assert int(np.argmin(finals)) != 2
    assert len(finals) == 3 and len(set(finals)) == 3
    assert ch.info["objective"] == pytest.approx(min(finals), rel=1e-12)


@pytest.mark.parametrize("change", [{"hidden": (20, 10)}, {"activations": ("tanh", "tanh")},
                                    {"distance_feature": "linear"}, {"line": False}])
def test_warm_start_refused_for_another_architecture(noise_free_set, change):
    first = train_channel(noise_free_set, SL, SN, ChannelNetConfig(max_iter=20))
    cfg = ChannelNetConfig(max_iter=20, **{**{"hidden": (60, 30), "activations": ("tanh", "relu")}, **change})
    warm = train_channel(noise_free_set, SL, SN, cfg, init=first)
    cold = train_channel(noise_free_set, SL, SN, cfg)
    assert warm.info["warm_start"] is False
    d, phi = _geometry(np.linspace(0, 400, 33))
    w = np.arange(33) % 2 == 0
    assert warm.mean_gain_db(d, phi, w).tobytes() == cold.mean_gain_db(d, phi, w).tobytes()


def test_warm_start_across_class_sets(noise_free_set):
    """Both classes always exist in the network (a class without data follows its prior), so a fit on one
    class only warm-starts from a two-class fit, and back; at most warm_iter iterations each."""
    first = train_channel(noise_free_set, SL, SN, ChannelNetConfig(max_iter=20))
    keep = noise_free_set.los
    only_los = TrainingSet(noise_free_set.distance[keep], noise_free_set.elevation[keep], keep[keep],
                           noise_free_set.mean[keep], noise_free_set.count[keep], noise_free_set.ss[keep])
    ch = train_channel(only_los, SL, SN, ChannelNetConfig(max_iter=20, warm_iter=7), init=first)
    assert ch.info["warm_start"] is True and ch.info["iterations"] <= 7 and ch.info["nlos_measurements"] == 0
    warm = train_channel(noise_free_set, SL, SN, ChannelNetConfig(max_iter=20, warm_iter=7), init=ch)
    assert warm.info["warm_start"] is True and warm.info["iterations"] <= 7


@pytest.mark.parametrize("field, value", [("mean", np.nan), ("mean", np.inf), ("distance", 0.0),
                                          ("distance", np.nan), ("elevation", np.inf)])
def test_non_finite_measurements_are_refused(noise_free_set, field, value):
    data = TrainingSet(*(getattr(noise_free_set, k).copy() for k in ("distance", "elevation", "los", "mean",
                                                                      "count", "ss")))
    getattr(data, field)[3] = value
    with pytest.raises(LearningError, match="finite gains and positive distances"):
        train_channel(data, SL, SN, ChannelNetConfig(max_iter=5))


def test_a_diverged_fit_is_a_learning_error(noise_free_set):
    with pytest.raises(LearningError, match="diverged"):
        train_channel(noise_free_set, SL, SN, ChannelNetConfig(optimizer="adam", max_iter=5, lr=1e300))


def test_gain_table_interpolates_and_clamps_by_hand():
    t = GainTable(step=1.0, values=np.array([[0.0, 1.0, 2.0, 3.0], [10.0, 20.0, 30.0, 40.0]]), height=H)
    assert t.max_ground == 3.0
    nlos, los = t.both(np.array([0.0, 1.5, 2.25, 3.0, 10.0, -5.0]))
    np.testing.assert_allclose(nlos, [0.0, 1.5, 2.25, 3.0, 3.0, 0.0])
    np.testing.assert_allclose(los, [10.0, 25.0, 32.5, 40.0, 40.0, 10.0])
    np.testing.assert_allclose(t(np.array([[1.5, 1.5]]), np.array([[True, False]])), [[25.0, 1.5]])


@pytest.mark.parametrize("with_correction", [False, True])
def test_fused_interpolation_matches_the_numpy_interpolation(with_correction):
    """The objective kernel's table look-up against the numpy objective, whose residuals come from
    ``with_log_distance`` on numpy ground distances (its oracle): candidates inside, on and beyond the grid,
    so clamping at both ends is exercised."""
    from skyharvest.learn.priors import CorrectionPrior

    rng = np.random.default_rng(0)
    values = np.cumsum(rng.normal(size=(2, 40)), axis=1)
    t = GainTable(step=2.5, values=values, height=H, log_distance=np.log10(np.hypot(np.arange(40) * 2.5, H)))
    cands = np.vstack([rng.uniform(-20, 120, size=(30, 2)), [[0.0, 0.0], [97.5, 0.0], [500.0, 500.0]]])
    points = np.vstack([rng.uniform(0, 100, size=(12, 2)), [[0.0, 0.0]]])
    mean = rng.normal(-80, 5, size=len(points))
    corr = CorrectionPrior(np.stack([np.eye(2), 2.0 * np.eye(2)])) if with_correction else None
    obj = NodeObjective(points, np.full(len(points), 2.0), mean, np.ones(len(points)), t, 2.0, 3.0, None, H, 0.0,
                        corr)
    los = rng.random((len(cands), len(points))) < 0.5
    np.testing.assert_allclose(obj._values(cands, los, None), obj._values_reference(cands, los, None),
                               rtol=1e-12, atol=1e-9)
    ground = np.hypot(cands[:, None, 0] - points[None, :, 0], cands[:, None, 1] - points[None, :, 1])
    assert (ground / 2.5 > 39).any() and (ground == 0).any()  # both clamps taken


# ---- localization --------------------------------------------------------------------------------------
def _objective(mean, count, ss=None):
    """Two measurement points, a flat table: psi_NLoS = -90, psi_LoS = -70 dB; sigma_LoS 1, sigma_NLoS 2."""
    table = GainTable(1.0, np.array([[-90.0] * 3, [-70.0] * 3]), H)
    count = np.asarray(count, float)
    return NodeObjective(np.array([[0.0, 0.0], [1.0, 0.0]]), count, np.asarray(mean, float),
                         np.zeros(2) if ss is None else np.asarray(ss, float), table, 1.0, 2.0, None, H, 0.0)


def test_scan_cap_truncates_each_points_misfit_by_hand():
    obj = _objective(mean=[-70.0 - 10.0, -90.0 + 1.0], count=[2, 3], ss=[4.0, 8.0])
    los = np.array([[True, False], [True, True], [False, False]])
    log_ratio = math.log(1.0 / 4.0)
    base_los = np.array([2 * log_ratio + 4.0, 3 * log_ratio + 8.0])  # count log ratio + ss / sigma_LoS^2
    base_nlos = np.array([4.0 / 4.0, 8.0 / 4.0])  # ss / sigma_NLoS^2
    mis_los = np.array([2 * 100.0, 3 * 19.0**2])  # n (mean - psi_LoS)^2 / 1
    mis_nlos = np.array([2 * 10.0**2 / 4, 3 * 1.0 / 4])  # n (mean - psi_NLoS)^2 / 4
    exact = [base_los[0] + mis_los[0] + base_nlos[1] + mis_nlos[1], (base_los + mis_los).sum(),
             (base_nlos + mis_nlos).sum()]
    cands = np.zeros((3, 2))
    np.testing.assert_allclose(obj.values(cands, los), exact, rtol=1e-12)
    cap = 9.0
    capped = [base_los[0] + min(mis_los[0], 2 * cap) + base_nlos[1] + min(mis_nlos[1], 3 * cap),
              (base_los + np.minimum(mis_los, [2 * cap, 3 * cap])).sum(),
              (base_nlos + np.minimum(mis_nlos, [2 * cap, 3 * cap])).sum()]
    np.testing.assert_allclose(obj.values(cands, los, cap=cap), capped, rtol=1e-12)
    assert capped[1] < exact[1]


def test_start_separation_by_hand():
    cands = np.array([[0.0, 0.0], [5.0, 0.0], [40.0, 0.0], [100.0, 0.0], [41.0, 0.0]])
    vals = np.array([1.0, 2.0, 3.0, 5.0, 4.0])
    np.testing.assert_array_equal(_pick_starts(cands, vals, 2, 30.0), [[0, 0], [40, 0]])
    np.testing.assert_array_equal(_pick_starts(cands, vals, 3, 30.0), [[0, 0], [40, 0], [100, 0]])
    np.testing.assert_array_equal(_pick_starts(cands, vals, 2, 0.0), [[0, 0], [5, 0]])
    np.testing.assert_array_equal(_pick_starts(cands, vals, 5, 5.0), [[0, 0], [5, 0], [40, 0], [100, 0]])
    inf = np.array([1.0, np.inf, np.inf, np.inf, np.inf])
    np.testing.assert_array_equal(_pick_starts(cands, inf, 3, 0.0), [[0, 0]])  # never an infinite start


@pytest.fixture(scope="module")
def tiny_run(tiny):
    from skyharvest.learn.pipeline import fly_random_safe, learn_channel

    log = MeasurementLog.for_scenario(tiny)
    fly_random_safe(tiny.world(), log, flights=2, seed=0)
    return log, learn_channel(log, tiny, ChannelNetConfig(max_iter=60))


def test_node_subsets_give_the_full_runs_estimates(tiny, tiny_run):
    log, channel = tiny_run
    cfg = LocalizeConfig(grid_step=15.0)
    full = localize_nodes(log, tiny, channel, cfg, seed=1)
    unknown = list(np.flatnonzero(~tiny.known))
    assert [e.node for e in full] == unknown and len(unknown) == 2
    only = localize_nodes(log, tiny, channel, cfg, seed=1, nodes=[unknown[1]])
    assert [e.node for e in only] == [unknown[1]]
    assert only[0].position.tobytes() == full[1].position.tobytes() and only[0].objective == full[1].objective
    assert localize_nodes(log, tiny, channel, cfg, seed=1, nodes=[]) == []


def test_an_empty_scan_grid_is_a_learning_error(tiny, tiny_run):
    log, channel = tiny_run
    lx, ly = tiny.city.size
    walled = City("walled", (lx, ly), np.array([[0.0, 0.0, lx, ly, 30.0]]))  # one building over the whole map
    sc = SimpleNamespace(known=tiny.known, uav=tiny.uav, node_height=tiny.node_height, city=walled,
                         los_index=tiny.los_index, uav_city=walled, uav_los_index=tiny.los_index)
    with pytest.raises(LearningError, match="no feasible node position"):
        localize_nodes(log, sc, channel, LocalizeConfig(grid_step=15.0), seed=0)


# ---- PSO -----------------------------------------------------------------------------------------------
LO, HI = np.array([-5.0, -5.0]), np.array([5.0, 5.0])


def test_nan_objective_values_count_as_infinitely_bad():
    def f(x):
        v = ((x - 2.0) ** 2).sum(axis=1)
        return np.where(x[:, 0] > 0, np.nan, v)  # the true minimum (2, 2) is in the NaN half

    res = pso(f, LO, HI, np.random.default_rng(0), PSOConfig(n_particles=20, iterations=60))
    assert np.isfinite(res.f) and res.x[0] <= 0 and not np.isnan(res.history).any()
    np.testing.assert_allclose(res.x, [0.0, 2.0], atol=0.05)  # the best point of the finite half
    allnan = pso(lambda x: np.full(len(x), np.nan), LO, HI, np.random.default_rng(0), PSOConfig(iterations=3))
    assert allnan.f == math.inf and allnan.history == [math.inf] * 4


def test_tol_sets_which_improvements_reset_patience():
    calls = []

    def slowly_better(x):  # every evaluation round is better than the last by 1e-6, wherever the particles are
        calls.append(1)
        return np.full(len(x), 1.0 - 1e-6 * len(calls))

    res = pso(slowly_better, LO, HI, np.random.default_rng(0), PSOConfig(iterations=50, patience=5, tol=0.0))
    assert res.iterations == 50  # every iteration improved
    calls.clear()
    res = pso(slowly_better, LO, HI, np.random.default_rng(0), PSOConfig(iterations=50, patience=5, tol=1e-3))
    assert res.iterations == 5  # improvements below tol do not count: stopped by patience
    assert all(b < a for a, b in zip(res.history, res.history[1:]))  # yet the best still moved each time


@pytest.mark.parametrize("with_correction", [False, True])
@pytest.mark.parametrize("cap,flip", [(None, None), (9.0, None), (9.0, 2.0), (0.5, 0.1)])
def test_fused_objective_matches_the_numpy_objective(with_correction, cap, flip):
    """NodeObjective's kernel against its numpy form (the oracle) on random data, LoS patterns and
    correction priors: each class's correction, the robust reweighting, the cap and the flip price."""
    from skyharvest.learn.priors import CorrectionPrior

    rng = np.random.default_rng(1)
    n_t = 60
    values = np.vstack([-90.0 - np.cumsum(rng.uniform(0, 1, n_t)), -70.0 - np.cumsum(rng.uniform(0, 1, n_t))])
    t = GainTable(step=3.0, values=values, height=H, log_distance=np.log10(np.hypot(np.arange(n_t) * 3.0, H)))
    U = 25
    points = rng.uniform(0, 150, size=(U, 2))
    count = rng.integers(1, 6, U).astype(float)
    mean = rng.normal(-85, 12, U)
    ss = rng.uniform(0, 20, U)
    corr = None
    if with_correction:
        A = rng.normal(size=(2, 2, 2))
        corr = CorrectionPrior(np.einsum("zij,zkj->zik", A, A) + 0.5 * np.eye(2))
    obj = NodeObjective(points, count, mean, ss, t, 2.0, 3.5, None, H, 0.0, corr)
    cands = rng.uniform(-10, 200, size=(40, 2))
    los = rng.random((40, U)) < 0.5
    los[0] = True  # a class with no point: its correction is the prior's
    los[1] = False
    got = obj._values(cands, los, cap, flip)
    want = obj._values_reference(cands, los, cap, flip)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-8)
    if cap is not None:  # the robust terms bind somewhere, so the comparison covers them
        assert not np.allclose(want, obj._values_reference(cands, los, None, None))
