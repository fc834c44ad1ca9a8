"""The measurement log: rows per step, sufficient statistics, bit-for-bit files, and one-line refusals."""

import numpy as np
import pytest

from skyharvest.errors import LearningError
from skyharvest.learn.log import MeasurementLog, scenario_fingerprint
from skyharvest.scenario import scenario_from_dict

from conftest import tiny_scenario_dict


def _filled_log(paper, rng, steps=7, S=10):
    log = MeasurementLog.for_scenario(paper)
    K = len(paper.nodes_xy)
    for f in range(3):
        for _ in range(steps):
            xy = np.round(rng.uniform(0, 400, (S, 2)) / 5.0) * 5.0  # repeated points across steps
            log.add_step(xy, rng.normal(-90, 10, (S, K)), flight=f)
    return log


def test_add_step_rows_and_flights(paper, rng):
    log = MeasurementLog.for_scenario(paper)
    xy = rng.uniform(0, 100, (10, 2))
    g = rng.normal(-80, 5, (10, 6))
    log.add_step(xy, g, flight=4)
    assert len(log) == 60 and log.n_flights == 1 and log.next_flight() == 5
    # row r = (sample s, node k) in order s-major: position of sample s, gain g[s, k]
    np.testing.assert_array_equal(log.uav_xy[7], xy[1])
    assert log.node[7] == 1 and log.gain_db[7] == g[1, 1] and log.flight[7] == 4
    np.testing.assert_array_equal(log.counts_per_node(), np.full(6, 10))
    with pytest.raises(LearningError):
        log.add_step(xy, g[:, :5], flight=5)  # wrong node count


def test_point_statistics_match_brute_force(paper, rng):
    log = _filled_log(paper, rng)
    points, count, mean, ss = log.point_statistics([2, 5])
    for u in rng.choice(len(points), 12, replace=False):
        for c, k in enumerate([2, 5]):
            rows = (log.node == k) & np.all(log.uav_xy == points[u], axis=1)
            g = log.gain_db[rows]
            assert count[u, c] == len(g)
            if len(g):
                assert mean[u, c] == pytest.approx(g.mean(), abs=1e-9)
                assert ss[u, c] == pytest.approx(((g - g.mean()) ** 2).sum(), abs=1e-6)
    assert count.sum() == np.isin(log.node, [2, 5]).sum()


def test_save_load_bit_for_bit(paper, rng, tmp_path):
    log = _filled_log(paper, rng)
    path = log.save(tmp_path / "log.npz")
    back = MeasurementLog.load(path, n_nodes=6, fingerprint=scenario_fingerprint(paper))
    for a, b in zip(log.arrays, back.arrays):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()
    assert back.fingerprint == log.fingerprint and back.n_nodes == 6
    # refuse to overwrite, and the file is untouched
    before = path.read_bytes()
    with pytest.raises(Exception, match="already exists"):
        log.save(path)
    assert path.read_bytes() == before
    # a reloaded log keeps growing
    back.add_step(np.zeros((10, 2)), np.zeros((10, 6)), flight=back.next_flight())
    assert len(back) == len(log) + 60 and back.n_flights == 4
    # the checkpoint form round-trips too
    again = MeasurementLog.from_state_dict(back.state_dict())
    assert all(a.tobytes() == b.tobytes() for a, b in zip(back.arrays, again.arrays))


def test_empty_log_round_trip(paper, tmp_path):
    log = MeasurementLog.for_scenario(paper)
    back = MeasurementLog.load(log.save(tmp_path / "empty.npz"))
    assert len(back) == 0 and back.next_flight() == 0


def _one_line(exc):
    msg = str(exc.value)
    assert "\n" not in msg and msg
    return msg


@pytest.mark.parametrize("content", [b"", b"not an archive at all", b"PK\x03\x04broken zip"])
def test_corrupt_file_is_one_line_error(tmp_path, content):
    p = tmp_path / "bad.npz"
    p.write_bytes(content)
    with pytest.raises(LearningError) as exc:
        MeasurementLog.load(p)
    assert "bad.npz" in _one_line(exc)


def test_truncated_and_foreign_files(paper, rng, tmp_path):
    good = _filled_log(paper, rng).save(tmp_path / "good.npz").read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(LearningError) as exc:
        MeasurementLog.load(cut)
    _one_line(exc)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(LearningError, match="missing") as exc:
        MeasurementLog.load(other)
    _one_line(exc)
    npy = tmp_path / "array.npy"
    np.save(npy, np.arange(3))
    with pytest.raises(LearningError, match="npz") as exc:
        MeasurementLog.load(npy)
    with pytest.raises(LearningError, match="not found"):
        MeasurementLog.load(tmp_path / "missing.npz")


def test_tampered_rows_are_refused(paper, rng, tmp_path):
    log = _filled_log(paper, rng)
    state = log.state_dict()
    bad_node = dict(state, node=np.where(state["node"] == 5, 9, state["node"]))
    p = tmp_path / "tampered.npz"
    np.savez(p, **bad_node)
    with pytest.raises(LearningError, match="out of range") as exc:
        MeasurementLog.load(p)
    _one_line(exc)
    bad_gain = dict(state, gain_db=np.where(np.arange(len(log)) == 3, np.nan, state["gain_db"]))
    np.savez(p, **bad_gain)
    with pytest.raises(LearningError, match="finite"):
        MeasurementLog.load(p)
    bad_type = dict(state, node=state["node"].astype(np.float64))
    np.savez(p, **bad_type)
    with pytest.raises(LearningError, match="corrupt"):
        MeasurementLog.load(p)


def test_mismatched_scenario_is_refused(paper, rng, tmp_path):
    path = _filled_log(paper, rng).save(tmp_path / "paper.npz")
    with pytest.raises(LearningError, match="6 nodes but the scenario has 3") as exc:
        MeasurementLog.load(path, n_nodes=3, fingerprint=scenario_fingerprint(paper))
    _one_line(exc)
    tiny = scenario_from_dict(tiny_scenario_dict(), origin="tiny")
    with pytest.raises(LearningError, match="another scenario") as exc:
        MeasurementLog.load(path, n_nodes=6, fingerprint=scenario_fingerprint(tiny))
    _one_line(exc)
    log = MeasurementLog.for_scenario(tiny)
    with pytest.raises(LearningError):
        log.extend(MeasurementLog.load(path))


def test_fingerprint_tracks_what_fixes_measurements():
    base = tiny_scenario_dict()
    fp = scenario_fingerprint(scenario_from_dict(base))
    assert fp == scenario_fingerprint(scenario_from_dict(tiny_scenario_dict()))
    moved = tiny_scenario_dict()
    moved["nodes"][1]["position"] = [140.0, 76.0]
    higher = tiny_scenario_dict()
    higher["uav"]["altitude"] = 61.0
    other_city = tiny_scenario_dict(seed=2)
    for d in (moved, higher, other_city):
        assert scenario_fingerprint(scenario_from_dict(d)) != fp
    renamed = tiny_scenario_dict()
    renamed["nodes"][1]["name"] = "sensor"
    renamed["safety"] = {"penalty": 3.0}
    assert scenario_fingerprint(scenario_from_dict(renamed)) == fp


def test_bad_rows_rejected_on_add(paper):
    log = MeasurementLog.for_scenario(paper)
    with pytest.raises(LearningError, match="finite"):
        log.add([[0.0, 0.0]], [1], [np.inf], 0)
    with pytest.raises(LearningError, match="out of range"):
        log.add([[0.0, 0.0]], [6], [-80.0], 0)
    with pytest.raises(LearningError, match=">= 0"):
        log.add([[0.0, 0.0]], [1], [-80.0], -1)
    assert len(log) == 0
