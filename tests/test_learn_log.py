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
    with pytest.raises(LearningError, match="node: a float array .*expected integer") as exc:
        MeasurementLog.load(p)
    _one_line(exc)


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


# ---- a log against the scenario it is loaded for (check_fits) ------------------------------------------
def _one_row_log(paper, xy=(100.0, 100.0), node=1, gain=-80.0, flight=0):
    log = MeasurementLog.for_scenario(paper)
    log.add([xy], [node], [gain], flight)
    return log


def test_check_fits_accepts_a_genuine_log(paper, rng):
    _filled_log(paper, rng).check_fits(paper, "log")  # no exception
    corner = MeasurementLog.for_scenario(paper)
    corner.add([[0.0, 0.0], [600.0, 800.0], [-1e-7, 800.0 + 1e-7]], [0, 5, 2], [-1000.0, -1e-3, 0.0], [0, 0, 0])
    corner.check_fits(paper, "log")  # borders and rounding (1e-7 m) included, gains up to the limit


@pytest.mark.parametrize("row, field, words", [
    # the paper map is 600 m (x) by 800 m (y): (100, 700) is on it, (700, 100) is not
    (dict(xy=(700.0, 100.0)), "uav_xy", ["[0, 600] x [0, 800]", "(700, 100)"]),
    (dict(xy=(100.0, 800.01)), "uav_xy", ["(100, 800.01)"]),
    (dict(xy=(-1e-3, 100.0)), "uav_xy", ["(-0.001, 100)"]),
    (dict(xy=(1e9, 1e9)), "uav_xy", ["(1e+09, 1e+09)"]),
    (dict(gain=1000.5), "gain_db", ["+-1000 dB", "1000.5"]),
    (dict(gain=-1e300), "gain_db", ["-1e+300"]),
])
def test_check_fits_refuses_rows_the_scenario_cannot_have(paper, rng, row, field, words):
    log = _filled_log(paper, rng, steps=1, S=2)
    n = len(log)
    log.extend(_one_row_log(paper, **row))
    with pytest.raises(LearningError) as exc:
        log.check_fits(paper, "log x.npz")
    msg = _one_line(exc)
    assert msg.startswith(f"log x.npz: row {n + 1}, {field}: ")
    for w in words:
        assert w in msg, (w, msg)


def test_check_fits_on_map_points_of_the_other_axis_pass(paper):
    _one_row_log(paper, xy=(100.0, 700.0)).check_fits(paper, "log")  # y may go to 800, x only to 600


def test_check_fits_names_the_first_bad_row_and_node_count(paper, tiny):
    log = MeasurementLog.for_scenario(paper)
    log.add([[1.0, 1.0], [900.0, 1.0], [1.0, 1.0]], [0, 1, 2], [-80.0, -80.0, 2000.0], 0)
    with pytest.raises(LearningError, match="row 2, uav_xy"):
        log.check_fits(paper, "log")
    with pytest.raises(LearningError, match="n_nodes: the log has 6 nodes but the scenario has 3") as exc:
        log.check_fits(tiny, "log")
    _one_line(exc)


def test_flight_ids_have_one_bound(paper):
    from skyharvest import limits

    log = _one_row_log(paper, flight=limits.MAX_FLIGHT_ID)
    log.check_fits(paper, "log")
    with pytest.raises(LearningError, match=f"flight: ids must be <= {limits.MAX_FLIGHT_ID}"):
        _one_row_log(paper, flight=limits.MAX_FLIGHT_ID + 1)
    with pytest.raises(LearningError, match="no new flight id is left") as exc:
        log.next_flight()
    _one_line(exc)
    assert _one_row_log(paper, flight=limits.MAX_FLIGHT_ID - 1).next_flight() == limits.MAX_FLIGHT_ID


# ---- what the file says about itself ---------------------------------------------------------------
def test_a_text_file_named_npz_is_not_an_npz_archive(tmp_path):
    p = tmp_path / "notes.npz"
    p.write_text("x,y\n1,2\n")
    with pytest.raises(LearningError) as exc:
        MeasurementLog.load(p)
    msg = _one_line(exc)
    assert msg == f"measurement log {p}: not an npz archive (not a zip file, or a truncated one)"
    assert "pickle" not in msg


@pytest.mark.parametrize("version, words", [
    (np.array("1"), 'version "1" is a string, expected the integer 1'),
    (np.array(1.0), "version 1.0 is float64 of shape (), expected the integer 1"),
    (np.array(2), "unsupported version 2 (expected 1)"),
])
def test_version_messages_say_what_is_wrong(paper, rng, tmp_path, version, words):
    p = tmp_path / "v.npz"
    np.savez(p, **dict(_filled_log(paper, rng, steps=1, S=2).state_dict(), version=version))
    with pytest.raises(LearningError) as exc:
        MeasurementLog.load(p)
    assert _one_line(exc).endswith(words)


def _with_member_header(good: bytes, member: str, header: dict, data: bytes = b"") -> bytes:
    """The archive ``good`` with ``member`` replaced by an npy header ``header`` followed by ``data``."""
    import io
    import zipfile

    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(good)) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if info.filename == member:
                npy = io.BytesIO()
                np.lib.format.write_array_header_1_0(npy, header)
                dst.writestr(member, npy.getvalue() + data)
            else:
                dst.writestr(info.filename, src.read(info.filename))
    return out.getvalue()


@pytest.mark.parametrize("member, header, words", [
    ("uav_xy.npy", {"descr": "<f8", "fortran_order": False, "shape": (10**12, 2)}, "declares 2000000000000 elements"),
    ("gain_db.npy", {"descr": "<f8", "fortran_order": False, "shape": (10**12,)}, "over the limit of 200000000"),
    ("node.npy", {"descr": "|O", "fortran_order": False, "shape": (3,)}, "not a plain number"),
    ("uav_xy.npy", {"descr": "<f8", "fortran_order": False, "shape": (84,)}, "1 dimensions"),
    ("gain_db.npy", {"descr": "<f8", "fortran_order": False, "shape": (3,)}, "header declares 24"),
])
def test_member_headers_are_checked_before_loading(paper, rng, tmp_path, member, header, words):
    """A header declaring 10^12 elements is refused on its header (no MemoryError), and so are objects,
    wrong shapes and data shorter than declared."""
    good = _filled_log(paper, rng, steps=1, S=7).save(tmp_path / "good.npz").read_bytes()
    p = tmp_path / "crafted.npz"
    p.write_bytes(_with_member_header(good, member, header, data=b"\x00" * 16))
    with pytest.raises(LearningError) as exc:
        MeasurementLog.load(p)
    msg = _one_line(exc)
    assert msg.startswith(f"measurement log {p}: {member[:-4]}: ") and words in msg, msg


def test_a_fifo_or_directory_is_refused_without_blocking(tmp_path):
    import os

    fifo = tmp_path / "log.npz"
    os.mkfifo(fifo)
    with pytest.raises(LearningError, match="not a regular file"):
        MeasurementLog.load(fifo)
    (tmp_path / "dir.npz").mkdir()
    with pytest.raises(LearningError, match="a directory"):
        MeasurementLog.load(tmp_path / "dir.npz")


def test_a_failed_save_names_the_destination(paper, tmp_path, monkeypatch):
    """A full disk while writing: the one line names the log asked for, not the temporary file beside it."""
    def full(fh, **arrays):
        raise OSError(28, "No space left on device", str(fh.name))

    monkeypatch.setattr(np, "savez", full)
    dest = tmp_path / "log.npz"
    with pytest.raises(Exception) as exc:
        _one_row_log(paper).save(dest)
    msg = _one_line(exc)
    assert str(dest) in msg and "No space left on device" in msg and ".tmp" not in msg
    assert list(tmp_path.iterdir()) == []


def test_an_archive_of_more_than_64_members_is_refused_by_its_count(tmp_path):
    """npz_archive.read_npz: an archive is refused from its member count alone beyond 64 members (a zip of
    thousands of entries costs nothing to make); at 64 it is read on to the member names."""
    from skyharvest.npz_archive import read_npz

    want = {"a": ("f", 1)}
    for n, words in ((65, "65 members, expected 1"), (64, "unexpected member 'x0.npy'")):
        p = tmp_path / f"m{n}.npz"
        np.savez(p, a=np.zeros(3), **{f"x{i}": np.zeros(1) for i in range(n - 1)})
        with pytest.raises(LearningError) as exc:
            read_npz(p, "measurement log", want, error=LearningError)
        assert _one_line(exc) == f"measurement log {p}: {words}"
    p = tmp_path / "ok.npz"
    np.savez(p, a=np.arange(3.0))
    np.testing.assert_array_equal(read_npz(p, "measurement log", want, error=LearningError)["a"], [0.0, 1.0, 2.0])


def test_fingerprint_is_the_sha256_of_the_canonical_payload():
    """The fingerprint stored in every saved log is SHA-256 of a canonical JSON text (keys sorted, no
    spaces) of city size and boxes digest, UAV, channel and nodes: a stable format, so a log saved by one
    run is recognised by another whatever order the payload's keys are assembled in."""
    import hashlib
    import json

    sc = scenario_from_dict(tiny_scenario_dict())
    boxes = hashlib.sha256(np.ascontiguousarray(sc.city.boxes, dtype="<f8").tobytes()).hexdigest()
    payload = {"nodes": [{"known": bool(n.known), "position": [float(v) for v in n.position]} for n in sc.spec.nodes],
               "channel": sc.spec.channel.model_dump(), "uav": sc.spec.uav.model_dump(),
               "city": {"boxes": boxes, "size": [float(s) for s in sc.city.size]}}
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    assert scenario_fingerprint(sc) == hashlib.sha256(text.encode()).hexdigest()
