"""Localization: eq. 18 against a brute-force evaluation, the per-candidate LoS split against the exact
geometry, feasibility, and sub-metre recovery of every unknown node from noise-free measurements."""

import math

import numpy as np
import pytest

from skyharvest.channel import link_geometry
from skyharvest.errors import LearningError
from skyharvest.geometry import los_reference
from skyharvest.learn.pipeline import fly_random_safe, learn_channel
from skyharvest.learn.localize import FeasibleMap, NodeObjective, localize_nodes
from skyharvest.learn.log import MeasurementLog
from skyharvest.world import World

from conftest import measured_links


class _NoiseFree:
    """The true mean gains with zero shadowing: measurements equal the mean gain exactly."""

    def __init__(self, channel):
        self.channel = channel

    def mean_gain_db(self, distance, elevation, los):
        return self.channel.mean_gain_db(distance, elevation, los)

    def sigma_db(self, los):
        return np.zeros(np.shape(los))


@pytest.fixture(scope="module")
def noise_free_run(paper):
    world = World.from_scenario(paper, channel=_NoiseFree(paper.channel), name="noise-free")
    log = MeasurementLog.for_scenario(paper)
    fly_random_safe(world, log, flights=3, seed=0)
    channel = learn_channel(log, paper)
    estimates = localize_nodes(log, paper, channel, seed=0)
    return log, channel, estimates


def test_noise_free_measurements_recover_channel_and_positions(paper, paper_world, noise_free_run):
    log, channel, estimates = noise_free_run
    # the log really is noise-free: every gain is the true mean at its point
    pts, node = log.uav_xy, log.node
    uav = np.column_stack([pts, np.full(len(pts), paper.uav.altitude)])
    nodes = np.column_stack([paper.nodes_xy[node], np.zeros(len(node))])
    d, phi = link_geometry(uav, nodes)
    true = paper.channel.mean_gain_db(d, phi, paper.los_index.los(uav, nodes))
    np.testing.assert_allclose(log.gain_db, true, atol=1e-9)
    # the network matches the true mean gain on the anchors' links
    assert channel.info["fit_rmse_db"] < 0.05
    # and every unknown node is found to under 1 m (flight seeds 0-4: worst 0.27 m)
    assert [e.node for e in estimates] == list(np.flatnonzero(~paper.known))
    errors = {e.node: math.dist(e.position, paper.nodes_xy[e.node]) for e in estimates}
    assert max(errors.values()) < 1.0, errors
    for e in estimates:
        assert bool(FeasibleMap(paper.city).feasible(e.position)[0])


def _objective(paper, log, channel, k):
    points, count, mean, ss = log.point_statistics([k])
    table = channel.table(paper.uav.altitude - paper.node_height, 1001.0)
    return NodeObjective(points, count[:, 0], mean[:, 0], ss[:, 0], table, channel.sigma_los, channel.sigma_nlos,
                         paper.los_index, paper.uav.altitude, paper.node_height)


def test_los_split_per_particle_matches_geometry(paper, noise_free_run):
    log, channel, _ = noise_free_run
    obj = _objective(paper, log, channel, 4)
    rng = np.random.default_rng(0)
    cands = np.vstack([paper.nodes_xy[4] + rng.normal(0, 5, (10, 2)), rng.uniform([0, 0], paper.city.size, (10, 2))])
    split = obj.los(cands)
    assert split.shape == (20, len(obj.points_xy))
    a = np.repeat(obj.candidates_xyz(cands), len(obj.uav_xyz), axis=0)
    b = np.tile(obj.uav_xyz, (len(cands), 1))
    np.testing.assert_array_equal(split.ravel(), los_reference(paper.city.boxes, a, b))
    # both classes occur, and the split differs between candidates (it really is per particle)
    assert split.any() and not split.all()
    assert len({row.tobytes() for row in split}) > 10


def test_objective_matches_eq18_by_brute_force(paper):
    """Eq. 18 per raw measurement (noisy, repeated points), network called directly, vs. the cached form."""
    from skyharvest.learn.channel_net import ChannelNetConfig

    log = MeasurementLog.for_scenario(paper)
    fly_random_safe(paper.world(), log, flights=1, seed=4)
    channel = learn_channel(log, paper, ChannelNetConfig(max_iter=50))
    k = 5
    obj = _objective(paper, log, channel, k)
    rng = np.random.default_rng(1)
    cands = np.vstack([paper.nodes_xy[k], rng.uniform([0, 0], paper.city.size, (5, 2))])
    fast = obj.values(cands)
    sl2, sn2 = channel.sigma_los**2, channel.sigma_nlos**2
    for c, f in zip(cands, fast):
        g, d, phi, w = measured_links(paper, log, k, c)
        psi = channel.mean_gain_db(d, phi, w)
        want = (math.log(sl2 / sn2) * w.sum() + ((g - psi) ** 2 / np.where(w, sl2, sn2)).sum())
        assert f == pytest.approx(want, rel=1e-6)


def test_feasible_map_projection(paper):
    fmap = FeasibleMap(paper.city)
    rng = np.random.default_rng(2)
    old = fmap.grid(25.0)[:200]
    new = old + rng.normal(0, 30, old.shape)
    out = fmap.project(new, old)
    assert fmap.feasible(out).all()
    ok = fmap.feasible(np.clip(new, 0, paper.city.size))
    np.testing.assert_array_equal(out[ok], np.clip(new, 0, paper.city.size)[ok])  # feasible ones untouched
    b = paper.city.boxes[0]
    inside = np.array([[b[0] + 0.1, (b[1] + b[3]) / 2]])  # just inside the left face
    np.testing.assert_allclose(fmap.project(inside, old[:1]), [[b[0], (b[1] + b[3]) / 2]])
    assert not paper.city.inside_building(fmap.grid(10.0)).any()


def test_node_without_measurements_is_a_clear_error(paper):
    log = MeasurementLog.for_scenario(paper)
    log.add(np.zeros((3, 2)), [0, 1, 2], [-80.0, -85.0, -90.0], 0)  # nothing from nodes 3, 4, 5
    channel = learn_channel(log, paper)
    with pytest.raises(LearningError, match="node 3 has no measurement"):
        localize_nodes(log, paper, channel)


def test_one_start_is_allowed_and_none_refused():
    """LocalizeConfig: n_starts >= 1 (one start: the scan's best basin alone); 0 starts is refused."""
    from skyharvest.learn.localize import LocalizeConfig

    assert LocalizeConfig(n_starts=1).n_starts == 1
    with pytest.raises(ValueError, match="n_starts and chunk >= 1"):
        LocalizeConfig(n_starts=0)
