"""The world's per-step tables against an independent, slow recomputation straight from docs/model.md."""

import numpy as np
import pytest

from skyharvest.geometry import los_reference
from skyharvest.world import ACTIONS, Lattice


def naive_step_data(scenario, p_xy, a, order=60):
    """E[C] of one step written out from docs/model.md sections 4-6, with its own quadrature and LoS oracle."""
    u, ch = scenario.uav, scenario.spec.channel
    S, K = u.samples_per_step, len(scenario.nodes_xy)
    x, w = np.polynomial.hermite.hermgauss(order)
    total = 0.0
    for s in range(1, S + 1):
        q = np.asarray(p_xy) + (s / S) * ACTIONS[a] * u.step
        for node in scenario.nodes_xy:
            seg_a = np.array([[q[0], q[1], u.altitude]])
            seg_b = np.array([[node[0], node[1], ch.node_height]])
            is_los = bool(los_reference(scenario.city.boxes, seg_a, seg_b)[0])
            seg = ch.los if is_los else ch.nlos
            d = np.linalg.norm(seg_a - seg_b)
            g = seg.beta_db - 10 * seg.alpha * np.log10(d)
            snr_db = ch.tx_power_dbm + g + np.sqrt(2) * seg.sigma_db * x - ch.noise_dbm
            total += (w * np.log2(1 + 10 ** (snr_db / 10))).sum() / np.sqrt(np.pi) / K
    return total / S


def test_step_data_matches_naive(paper, paper_world, rng):
    lat = paper_world.lattice
    for _ in range(25):
        p = int(rng.integers(lat.n))
        valid = np.flatnonzero(lat.neighbor[p] >= 0)
        a = int(rng.choice(valid))
        assert paper_world.step_data[p, a] == pytest.approx(naive_step_data(paper, lat.positions[p], a), rel=1e-9)


def test_hover_samples_the_same_point(paper_world):
    pts = paper_world.step_points(paper_world.lattice.start_index, 0)
    assert np.all(pts == paper_world.lattice.start)


def test_move_samples_end_at_next_lattice_point(paper_world):
    lat = paper_world.lattice
    p = lat.start_index
    pts = paper_world.step_points(p, 1)
    assert np.allclose(pts[-1], lat.positions[lat.neighbor[p, 1]])
    assert np.allclose(np.diff(pts[:, 0]), lat.step / paper_world.samples_per_step)


def test_lattice_of_paper(paper_world):
    lat = paper_world.lattice
    assert lat.shape == (13, 17)  # x in 0..600, y in 0..800 every 50 m, borders included
    assert tuple(lat.positions[lat.start_index]) == (100.0, 100.0)
    assert lat.dist_to_end[lat.start_index] == 10
    assert np.all(lat.neighbor[lat.positions[:, 0] == 600.0, 1] == -1)
    assert np.all(lat.neighbor[lat.positions[:, 1] == 0.0, 4] == -1)


def test_lattice_off_grid_start():
    lat = Lattice((30.0, 20.0), (130.0, 70.0), 25.0, (140.0, 75.0))
    assert lat.positions[:, 0].min() == pytest.approx(5.0) and lat.positions[:, 0].max() == pytest.approx(130.0)
    assert lat.positions[:, 1].min() == pytest.approx(20.0) and lat.positions[:, 1].max() == pytest.approx(70.0)
    with pytest.raises(ValueError):
        lat.index((31.0, 20.0))


def test_sample_step_statistics(paper_world):
    rng = np.random.default_rng(0)
    p, a = paper_world.lattice.start_index, 3
    draws = [paper_world.sample_step(p, a, rng) for _ in range(4000)]
    pts, g0, _ = draws[0]
    gains = np.stack([d[1] for d in draws])
    idx = paper_world.point_index[p, a]
    assert np.allclose(gains.mean(0), paper_world.mean_gain_db[idx], atol=0.15)
    assert np.allclose(gains.std(0), paper_world.sigma_db[idx], rtol=0.08)
    data = np.array([d[2] for d in draws])
    assert data.mean() == pytest.approx(paper_world.step_data[p, a], abs=4 * data.std() / np.sqrt(len(data)))


def test_with_nodes_changes_only_nodes(paper_world):
    moved = paper_world.nodes_xy.copy()
    moved[2] += [5.0, -5.0]
    w2 = paper_world.with_nodes(moved)
    assert np.array_equal(w2.los[:, [0, 1, 3, 4, 5]], paper_world.los[:, [0, 1, 3, 4, 5]])
    assert not np.allclose(w2.step_data, paper_world.step_data)


def test_step_points_cached_per_lattice_and_samples():
    # the cache is keyed by every lattice parameter and S: a key without S (or without the step) would hand
    # one lattice's points to another; the shared arrays are read-only so no world can corrupt its peers
    from skyharvest.world import _step_points

    a = _step_points(Lattice((30.0, 20.0), (130.0, 70.0), 25.0, (140.0, 75.0)), 3)
    b = _step_points(Lattice((30.0, 20.0), (130.0, 70.0), 25.0, (140.0, 75.0)), 3)
    c = _step_points(Lattice((30.0, 20.0), (130.0, 70.0), 25.0, (140.0, 75.0)), 5)
    d = _step_points(Lattice((30.0, 20.0), (130.0, 70.0), 12.5, (140.0, 75.0)), 3)
    assert all(x is y for x, y in zip(a, b))
    assert a[0].shape == (6 * 3, 5, 3) and c[0].shape == (6 * 3, 5, 5) and d[0].shape == (11 * 6, 5, 3)
    assert np.allclose(np.diff(np.unique(c[1][:, 0])), 5.0)  # 25 m / S
    assert not any(x.flags.writeable for x in a)
