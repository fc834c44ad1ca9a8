"""The channel network psi_theta: eq. 16 by hand, recovery of a noise-free channel, the tabulated
fast path, determinism, the prior where a class has no data, and the Channel interface."""

import math

import numpy as np
import pytest
import torch

from skyharvest.channel import link_geometry
from skyharvest.errors import LearningError
from skyharvest.learn.channel_net import (ChannelNetConfig, LearnedChannel, TrainingSet, anchor_training_set,
                                          nll_eq16, train_channel)
from skyharvest.learn.log import MeasurementLog

from conftest import ground_links, noise_free_training_set

SL, SN = math.sqrt(2.0), math.sqrt(5.0)
H = 60.0


def geometry(ground):
    return ground_links(ground, H)


@pytest.fixture(scope="module")
def noise_free(paper):
    """A network trained on exact mean gains of the true segmented channel, both classes, 0-500 m ground."""
    data = noise_free_training_set(paper, 600, 500.0, 600.0, H)
    return train_channel(data, SL, SN, ChannelNetConfig(seed=0))


def test_nll_eq16_by_hand():
    g = np.array([-70.0, -80.0, -100.0])
    psi = np.array([-71.0, -78.0, -103.0])
    w = np.array([True, True, False])
    # log(2/5) * 2 + (1 + 4) / 2 + 9 / 5
    want = math.log(2.0 / 5.0) * 2 + 5.0 / 2.0 + 9.0 / 5.0
    assert nll_eq16(g, psi, w, SL, SN) == pytest.approx(want, rel=1e-12)


def test_reported_nll_is_eq16_over_raw_measurements(paper, paper_world):
    """Training runs on per-cell statistics; the NLL it reports must equal eq. 16 over the raw rows."""
    rng = np.random.default_rng(5)
    log = MeasurementLog.for_scenario(paper)
    world = paper_world
    for f in range(2):
        for p in rng.choice(world.lattice.n, 15):
            log.add_step(*world.sample_step(int(p), 0, rng)[:2], flight=f)  # hovers: repeated points
    data = anchor_training_set(log, paper)
    assert (data.count > 1).any()
    ch = train_channel(data, SL, SN, ChannelNetConfig(max_iter=30, inits=1))
    anchors = np.flatnonzero(paper.known)
    xy, node, g = log.select(anchors)
    uav = np.column_stack([xy, np.full(len(xy), paper.uav.altitude)])
    nodes = np.column_stack([paper.nodes_xy[node], np.zeros(len(node))])
    los = paper.los_index.los(uav, nodes)
    d, phi = link_geometry(uav, nodes)
    want = nll_eq16(g, ch.mean_gain_db(d, phi, los), los, SL, SN)
    assert ch.info["nll"] == pytest.approx(want, rel=1e-9)
    assert ch.info["measurements"] == len(g) == data.n_measurements


def test_recovers_noise_free_channel(noise_free, paper):
    ground = np.linspace(0.0, 500.0, 1001)
    d, phi = geometry(ground)
    for flag in (True, False):
        w = np.full(len(d), flag)
        err = noise_free.mean_gain_db(d, phi, w) - paper.channel.mean_gain_db(d, phi, w)
        # default settings, init seeds 0-5 measured: RMSE 0.002-0.035 dB, max 0.006-0.11 dB
        assert np.sqrt(np.mean(err**2)) < 0.05, flag
        assert np.abs(err).max() < 0.15, flag
    assert noise_free.info["fit_rmse_db"] < 0.05


def test_table_interpolation_error_is_tiny(noise_free):
    table = noise_free.table(H, 1001.0, step=0.05)
    rng = np.random.default_rng(1)
    ground = rng.uniform(0.0, 1000.0, 20000)
    d, phi = geometry(ground)
    for flag in (True, False):
        w = np.full(len(d), flag)
        assert np.abs(table(ground, w) - noise_free.mean_gain_db(d, phi, w)).max() < 1e-3
    # exact at the grid points
    grid = np.arange(0, 200) * 0.05
    d, phi = geometry(grid)
    np.testing.assert_allclose(table(grid, np.ones(200, bool)), noise_free.mean_gain_db(d, phi, np.ones(200, bool)),
                               atol=1e-9)


def test_channel_interface_shapes_and_sigmas(noise_free):
    d = np.full((4, 3), 150.0)
    phi = np.full((4, 3), 1.0)
    los = np.zeros((4, 3), bool)
    los[0] = True
    out = noise_free.mean_gain_db(d, phi, los)
    assert out.shape == (4, 3) and np.isfinite(out).all()
    assert out[0, 0] > out[1, 0]  # LoS stronger than NLoS at the same geometry
    np.testing.assert_allclose(noise_free.sigma_db(los), np.where(los, SL, SN))


def _small_set(paper, seed=0, n=300):
    rng = np.random.default_rng(seed)
    ground = rng.uniform(0.0, 400.0, n)
    los = rng.random(n) < 0.5
    d, phi = geometry(ground)
    g = paper.channel.mean_gain_db(d, phi, los) + np.where(los, SL, SN) * rng.standard_normal(n)
    return TrainingSet.from_measurements(d, phi, los, g)


def test_deterministic_for_a_seed_and_global_rng_untouched(paper):
    data = _small_set(paper)
    cfg = ChannelNetConfig(max_iter=60, inits=2, seed=11)
    torch.manual_seed(123)
    before = torch.get_rng_state().clone()
    threads = torch.get_num_threads()
    a = train_channel(data, SL, SN, cfg)
    assert torch.equal(torch.get_rng_state(), before) and torch.get_num_threads() == threads
    b = train_channel(data, SL, SN, cfg)
    c = train_channel(data, SL, SN, ChannelNetConfig(max_iter=60, inits=2, seed=12))
    d, phi = geometry(np.linspace(0, 800, 97))
    w = np.arange(97) % 2 == 0
    assert a.mean_gain_db(d, phi, w).tobytes() == b.mean_gain_db(d, phi, w).tobytes()
    assert a.mean_gain_db(d, phi, w).tobytes() != c.mean_gain_db(d, phi, w).tobytes()


def test_state_dict_round_trip(paper):
    ch = train_channel(_small_set(paper), SL, SN, ChannelNetConfig(max_iter=40, inits=1))
    back = LearnedChannel.from_state_dict(ch.state_dict())
    d, phi = geometry(np.linspace(0, 800, 50))
    w = np.arange(50) % 3 == 0
    assert ch.mean_gain_db(d, phi, w).tobytes() == back.mean_gain_db(d, phi, w).tobytes()


def test_a_class_without_data_follows_its_prior_below_the_other(paper):
    """Only LoS measurements: the NLoS curve is the weak prior's line (-100 dB at 100 m, -32.5 dB/decade by
    default), decreasing, and below LoS; LoS still fits its data. No data at all is a clear error."""
    data = _small_set(paper)
    only_los = TrainingSet(data.distance[data.los], data.elevation[data.los], data.los[data.los],
                           data.mean[data.los], data.count[data.los], data.ss[data.los])
    only_los.extent = (H, 700.0, H)
    ch = train_channel(only_los, SL, SN, ChannelNetConfig(seed=0))
    d, phi = geometry(np.linspace(0, 600, 61))
    nlos = ch.mean_gain_db(d, phi, np.zeros(61, bool))
    los = ch.mean_gain_db(d, phi, np.ones(61, bool))
    prior_line = -100.0 - 32.5 * (np.log10(d) - 2.0)
    assert np.abs(nlos - prior_line).max() < 1.0
    assert (np.diff(nlos) < 0).all() and (nlos < los).all()
    err = los - paper.channel.mean_gain_db(d, phi, np.ones(61, bool))
    assert np.sqrt(np.mean(err[:40] ** 2)) < 0.5  # within the data's 0-400 m
    assert ch.info["nlos_measurements"] == 0 and ch.info["los_measurements"] == len(only_los.mean)
    np.testing.assert_allclose(ch.sigma_db(np.array([True, False])), [SL, SN])  # classes keep their sigmas
    empty = TrainingSet(*(np.zeros(0) for _ in range(3)), np.zeros(0), np.zeros(0), np.zeros(0))
    with pytest.raises(LearningError):
        train_channel(empty, SL, SN)
    with pytest.raises(LearningError, match="anchor"):
        anchor_training_set(MeasurementLog.for_scenario(paper), paper)


def test_roughness_prior_fixes_extrapolation(paper):
    """Beyond the anchors' range the penalised fit continues the log-distance trend; measured, not assumed."""
    rng = np.random.default_rng(2)
    ground = rng.uniform(0.0, 450.0, 500)  # anchors seen out to 450 m, queried out to 800 m (as in the paper map)
    los = rng.random(500) < 0.5
    d, phi = geometry(ground)
    g = paper.channel.mean_gain_db(d, phi, los)
    data = TrainingSet.from_measurements(d, phi, los, g)
    data.extent = (H, 1000.0, H)
    far = np.linspace(600.0, 800.0, 50)
    dfar, pfar = geometry(far)
    errs = {}
    for rough in (0.0, 1e-2):
        ch = train_channel(data, SL, SN, ChannelNetConfig(roughness=rough, seed=0))
        e = [ch.mean_gain_db(dfar, pfar, np.full(50, f)) - paper.channel.mean_gain_db(dfar, pfar, np.full(50, f))
             for f in (True, False)]
        errs[rough] = float(np.sqrt(np.mean(np.square(e))))
    assert errs[1e-2] < 0.5
    assert errs[1e-2] < errs[0.0]


def test_bad_config():
    with pytest.raises(ValueError):
        ChannelNetConfig(hidden=(60,), activations=("tanh", "relu"))
    with pytest.raises(ValueError):
        ChannelNetConfig(activations=("tanh", "swish"))
    with pytest.raises(ValueError):
        ChannelNetConfig(optimizer="sgd")


def test_by_default_the_fit_starts_from_each_class_log_distance_line(paper):
    """ChannelNetConfig's default psi is a per-class log-distance line plus a residual network that starts
    at zero, the lines starting at their closed-form fit: on noise-free log-distance data a single L-BFGS
    iteration already gives both classes within 0.1 dB (a network alone is tens of dB off after one)."""
    data = noise_free_training_set(paper, 300, 400.0, 500.0, H)
    ch = train_channel(data, SL, SN, ChannelNetConfig(max_iter=1))
    d, phi = geometry(np.linspace(0.0, 400.0, 50))
    for w in (False, True):
        los = np.full(len(d), w)
        np.testing.assert_allclose(ch.mean_gain_db(d, phi, los), paper.channel.mean_gain_db(d, phi, los), atol=0.1)


def test_merging_pools_equal_inputs_and_drops_empty_cells():
    """TrainingSet.merged: cells with the same (d, phi, LoS) become one, with the pooled count, mean and
    sum of squares (by hand: cells of 2 at -80 and 1 at -83 give 3 at -81, ss 1 + 0 + 2 x 1 + 4 = 7,
    with their own ss 1 and 0); a cell without measurements (count 0) is dropped, not a 0/0 row."""
    data = TrainingSet(distance=np.array([100.0, 100.0, 200.0, 300.0]), elevation=np.array([0.5, 0.5, 0.3, 0.2]),
                       los=np.array([True, True, False, False]), mean=np.array([-80.0, -83.0, -95.0, 0.0]),
                       count=np.array([2.0, 1.0, 4.0, 0.0]), ss=np.array([1.0, 0.0, 3.0, 0.0]))
    m = data.merged()
    order = np.argsort(m.distance)
    np.testing.assert_array_equal(m.distance[order], [100.0, 200.0])
    np.testing.assert_array_equal(m.los[order], [True, False])
    np.testing.assert_allclose(m.count[order], [3.0, 4.0])
    np.testing.assert_allclose(m.mean[order], [-81.0, -95.0])
    np.testing.assert_allclose(m.ss[order], [1.0 + 0.0 + 2 * 1.0 + 1 * 4.0, 3.0])


def test_a_target_spread_below_1e9_of_its_level_is_not_rescaled(paper):
    """train_channel standardises the gains by their weighted spread unless that spread is below 1e-9 of
    the mean level's magnitude (at least 1 dB): gains of -100 dB +- 5e-9 dB (relative 5e-11) keep the unit
    scale; +- 1e-6 dB (relative 1e-8) is rescaled by its spread."""
    d, phi = geometry(np.linspace(10.0, 400.0, 40))
    los = np.arange(40) % 2 == 0
    sign = np.where(np.arange(40) % 4 < 2, 1.0, -1.0)  # +- within each class: the weighted spread is the step
    for step, want in ((5e-9, 1.0), (1e-6, 1e-6)):
        data = TrainingSet.from_measurements(d, phi, los, -100.0 + step * sign)
        ch = train_channel(data, SL, SN, ChannelNetConfig(max_iter=1, bin_decades=0.0))
        assert ch.target_mean == pytest.approx(-100.0, abs=1e-9)
        assert ch.target_scale == pytest.approx(want, rel=1e-6)
