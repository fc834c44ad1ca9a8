"""A link's LoS/NLoS class as a latent variable (learn/link_class.py): the map's class is a prior, the data
decide. Planted mislabels are relabelled, a wrong map's classes are mostly corrected, correct ones kept, the
guards and the neighbour coupling act as documented, EM off is today's channel, bad settings are refused."""

import dataclasses
import math

import numpy as np
import pytest

from skyharvest.channel import link_geometry
from skyharvest.errors import LearningError
from skyharvest.learn.channel_data import TrainingSet
from skyharvest.learn.channel_net import ChannelNetConfig, train_channel
from skyharvest.learn.joint import JointConfig
from skyharvest.learn.pipeline import channel_rmse, fly_random_safe
from skyharvest.learn.learner import WorldLearner
from skyharvest.learn.link_class import LinkClassConfig, los_posterior, train_with_link_classes
from skyharvest.learn.log import MeasurementLog
from skyharvest.learn.priors import ChannelPrior

FAST = {"max_iter": 200, "grid_step": 20.0, "n_starts": 1, "zoom": [2.0], "n_particles": 4, "iterations": 3,
        "posterior_cells": 10}  # a cheap localization: not what is tested here


@dataclasses.dataclass
class _Curve:
    """A stand-in learned channel: fixed curves 30 dB apart, known sigmas."""

    sigma_los: float = 1.0
    sigma_nlos: float = 2.0

    def mean_gain_db(self, d, phi, los):
        return np.where(los, -40.0 - 20 * np.log10(d), -70.0 - 20 * np.log10(d))


def _planted_log(paper, paper_world, anchor=1):
    """Two random flights; at half of the UAV points (drawn at random) where the map calls ``anchor`` LoS, its
    measurements replaced by the NLoS law's gain plus NLoS shadowing (25-30 dB below what the map predicts).
    (The other half keeps the LoS curve identified at those distances: were all of them planted, the anchor's
    LoS data beyond the other anchor's range would be NLoS-like and nothing could tell the curve otherwise.)
    Returns (log, planted rows, anchor rows)."""
    src = MeasurementLog.for_scenario(paper)
    fly_random_safe(paper_world, src, 2, 3, penalty=paper.penalty)
    uav_xy, node, gain, flight = (a.copy() for a in src.arrays)
    h = paper.uav.altitude
    uav = np.column_stack([uav_xy, np.full(len(node), h)])
    xyz = np.column_stack([paper.nodes_xy[node], np.full(len(node), paper.node_height)])
    los = paper.uav_los_index.los(uav, xyz)
    d, phi = link_geometry(uav, xyz)
    rng = np.random.default_rng(0)
    points, which = np.unique(uav_xy, axis=0, return_inverse=True)
    planted = (node == anchor) & los & (rng.random(len(points)) < 0.5)[which.reshape(-1)]
    gain[planted] = (paper.channel.mean_gain_db(d[planted], phi[planted], np.zeros(planted.sum(), bool))
                     + paper.channel.nlos.sigma_db * rng.standard_normal(planted.sum()))
    log = MeasurementLog.for_scenario(paper)
    log.add(uav_xy, node, gain, flight)
    return log, int(planted.sum()), int(np.isin(node, np.flatnonzero(paper.known)).sum())


def test_a_link_mapped_los_whose_data_say_nlos_is_relabelled(paper, paper_world):
    log, planted, anchor_rows = _planted_log(paper, paper_world)
    assert planted > 50
    rmse = {}
    for rounds in (0, 3):
        learner = WorldLearner(paper, seed=0, config={"joint": False, "class_em_rounds": rounds, **FAST})
        learner.update(log)
        info = learner.info
        rmse[rounds] = channel_rmse(paper_world, learner.channel)
        if rounds == 0:  # the map taken as the truth: nothing relabelled
            assert info["relabelled_share"] == 0.0 and info["classes"]["to_nlos"] == 0
        else:  # exactly the planted measurements relabelled to NLoS, nothing else
            assert info["classes"]["to_nlos"] == planted and info["classes"]["to_los"] == 0
            assert info["relabelled_share"] == pytest.approx(planted / anchor_rows, abs=1e-12)
            assert info["classes"]["learned"]["los"] == info["classes"]["map"]["los"] - planted
    # the planted cells dragged the LoS curve down; relabelled, the LoS curve is the truth again
    assert rmse[0]["los"] > 3.0 and rmse[3]["los"] < 1.0


def _wrong_map(paper, seed, frac=0.3, cells=400):
    rng = np.random.default_rng(seed)
    h = paper.uav.altitude - paper.node_height
    uav = np.column_stack([rng.uniform(0, 450, cells), np.zeros(cells), np.full(cells, h)])
    d, phi = link_geometry(uav, np.zeros(3))
    truth = rng.random(cells) < 0.5
    n = rng.integers(1, 4, cells).astype(float)
    sig = np.where(truth, paper.channel.los.sigma_db, paper.channel.nlos.sigma_db)
    g = paper.channel.mean_gain_db(d, phi, truth)[:, None] + sig[:, None] * rng.standard_normal((cells, 3))
    used = np.arange(3)[None, :] < n[:, None]
    mean = (g * used).sum(1) / n
    ss = (((g - mean[:, None]) ** 2) * used).sum(1)
    flipped = rng.random(cells) < frac
    return TrainingSet(d, phi, truth ^ flipped, mean, n, ss, (h, 1000.0, h)), truth, flipped


@pytest.mark.parametrize("seed", [0, 1])
def test_a_wrong_maps_classes_are_corrected_more_often_than_not(paper, seed):
    data, truth, flipped = _wrong_map(paper, seed)
    sl, sn = paper.channel.los.sigma_db, paper.channel.nlos.sigma_db
    cfg = ChannelNetConfig(seed=0, max_iter=200)
    _, same, off = train_with_link_classes(data, sl, sn, cfg, None, ChannelPrior(), LinkClassConfig(rounds=0))
    assert off["relabelled_share"] == 0.0 and np.array_equal(same.los, data.los)
    ch, out, info = train_with_link_classes(data, sl, sn, cfg, None, ChannelPrior(), LinkClassConfig(rounds=3))
    fixed = np.mean(out.los[flipped] == truth[flipped])
    broken = np.mean(out.los[~flipped] != truth[~flipped])
    assert fixed > 0.9 and broken < 0.02, (fixed, broken)
    # the summary against a count by hand
    n, changed = data.count, out.los != data.los
    assert info["relabelled_share"] == pytest.approx(n[changed].sum() / n.sum())
    assert info["to_los"] == round(n[~data.los & out.los].sum())
    assert info["to_nlos"] == round(n[data.los & ~out.los].sum())
    assert info["learned"]["los"] == round(n[out.los].sum()) and info["map"]["nlos"] == round(n[~data.los].sum())
    # and the channel learned through the wrong map is the true one
    test = np.linspace(61.0, 450.0, 50)
    phi = np.arccos((paper.uav.altitude - paper.node_height) / test)
    for cls in (True, False):
        w = np.full(50, cls)
        err = ch.mean_gain_db(test, phi, w) - paper.channel.mean_gain_db(test, phi, w)
        assert np.sqrt(np.mean(err**2)) < 1.0


def test_em_off_is_the_map_fit_exactly(paper):
    data, _, _ = _wrong_map(paper, 2, cells=120)
    cfg = ChannelNetConfig(seed=0, max_iter=60)
    ch, out, _ = train_with_link_classes(data, 1.4, 2.2, cfg, None, ChannelPrior(), LinkClassConfig(rounds=0))
    ref = train_channel(data, 1.4, 2.2, cfg)
    d = np.linspace(61.0, 800.0, 40)
    for cls in (True, False):
        w = np.full(40, cls)
        assert ch.mean_gain_db(d, 0 * d, w).tobytes() == ref.mean_gain_db(d, 0 * d, w).tobytes()
    assert out is data


def _cells(mean, los, node=None, point=None, n=1.0):
    k = len(mean)
    return TrainingSet(np.full(k, 100.0), np.zeros(k), np.asarray(los, bool), np.asarray(mean, float), np.full(k, n),
                       np.zeros(k), None, None if node is None else np.asarray(node),
                       None if point is None else np.asarray(point, float))


def test_posterior_is_bayes_per_cell_and_data_beyond_a_class_curve_never_count_against_it():
    ch = _Curve()
    los_curve, nlos_curve = -80.0, -110.0  # at 100 m
    cfg = LinkClassConfig(rounds=1, prior_error=0.2, coupling=0.0)
    # one measurement 1 dB below the LoS curve, mapped NLoS: P(LoS) by hand
    p = los_posterior(_cells([los_curve - 1.0], [False]), [False], ch, cfg)[0]
    ll_l = -0.5 * (1.0 / 1.0 + math.log(1.0))
    ll_n = -0.5 * (29.0**2 / 4.0 + math.log(4.0))
    assert p == pytest.approx(1 / (1 + math.exp(-(math.log(0.2 / 0.8) + ll_l - ll_n))))
    # a cell 5 dB above the LoS curve, mapped LoS: a very wide NLoS class would "explain" it better, but a cell
    # above the LoS curve is never relabelled NLoS; and the mirror case below the NLoS curve
    wide = {True: 0.0, False: 30.0}
    assert los_posterior(_cells([los_curve + 5.0], [True]), [True], ch, cfg, misfit=wide)[0] > 0.5
    wide_los = {True: 30.0, False: 0.0}
    assert los_posterior(_cells([nlos_curve - 10.0], [False]), [False], ch, cfg, misfit=wide_los)[0] < 0.5
    # the same data mapped NLoS stay NLoS: the wide class's density is higher there, so without the guard the
    # LoS-mapped cell above would flip
    assert los_posterior(_cells([los_curve + 5.0], [False]), [False], ch, cfg, misfit=wide)[0] < 0.5
    # weak evidence does not beat the prior (10.1 dB below LoS: 0.81 nats for NLoS against the prior's
    # log 4 = 1.39), strong evidence does (10.5 dB: 6.9 nats)
    assert los_posterior(_cells([los_curve - 10.1], [True]), [True], ch, cfg)[0] > 0.5
    assert los_posterior(_cells([los_curve - 10.5], [True]), [True], ch, cfg)[0] < 0.5


def test_neighbours_of_the_same_node_share_evidence():
    """Node 0: a run of 11 cells 5 m apart, all mapped NLoS, all on the LoS curve but the middle one, whose single
    measurement is ambiguous (10 dB below LoS: 0.69 nats for LoS against the prior's 1.39 for NLoS). Alone it
    keeps its map class; with its neighbours' evidence (+2.2) it is LoS. Node 1 has one such ambiguous cell at the
    same point: other nodes' cells are no neighbours."""
    ch = _Curve()
    mid = -80.0 - 10.0
    mean = np.full(12, -80.0)
    mean[5] = mean[11] = mid
    node = np.r_[np.zeros(11, int), 1]
    point = np.column_stack([np.r_[np.arange(11) * 5.0, 25.0], np.zeros(12)])
    data = _cells(mean, np.zeros(12, bool), node, point)
    alone = los_posterior(data, data.los, ch, LinkClassConfig(rounds=1, coupling=0.0))
    shared = los_posterior(data, data.los, ch, LinkClassConfig(rounds=1, coupling=2.2, radius_m=10.0))
    assert (alone[np.r_[0:5, 6:11]] > 0.99).all() and alone[5] < 0.5 and alone[11] < 0.5
    assert shared[5] > 0.5 and shared[11] == pytest.approx(alone[11])


@pytest.mark.parametrize("key, value", [("class_em_rounds", -1), ("class_em_rounds", 2.5), ("class_prior_error", 0.5),
                                        ("class_prior_error", 0.0), ("class_prior_error", -0.1),
                                        ("class_coupling", -1.0), ("class_radius_m", 0.0)])
def test_bad_settings_are_refused_in_one_line(paper, key, value):
    with pytest.raises(LearningError, match=key) as err:
        WorldLearner(paper, config={key: value})
    assert "\n" not in str(err.value)
    if not isinstance(value, float) or key != "class_em_rounds":
        with pytest.raises(ValueError, match=key):
            JointConfig(**{key: value})
