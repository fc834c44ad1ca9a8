"""`skyharvest localize`: the JSON a user gets, logs saved and added, figures, and one-line errors (exit 2)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from skyharvest.cli import main
from skyharvest.learn.log import MeasurementLog


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("localize")
    log, png = d / "log.npz", d / "fig.png"
    out = subprocess.run([sys.executable, "-m", "skyharvest.cli", "localize", "paper", "--flights", "1", "--seed", "2",
                          "--json", "--save-log", str(log), "--plot", str(png)], capture_output=True, text=True)
    return out, log, png


def test_json_shape(first_run, paper):
    out, log, png = first_run
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1  # exactly one JSON object on stdout
    js = json.loads(lines[0])
    assert {"estimates", "channel_rmse_db", "measurements", "seconds"} <= set(js)
    unknown = [int(k) for k in np.flatnonzero(~paper.known)]
    assert [e["node"] for e in js["estimates"]] == unknown
    for e in js["estimates"]:
        assert len(e["position"]) == 2 and all(isinstance(v, float) for v in e["position"])
        assert isinstance(e["error_m"], float) and e["error_m"] >= 0
    assert set(js["channel_rmse_db"]) == {"los", "nlos"}
    assert js["measurements"] == len(MeasurementLog.load(log)) and js["flights"] == 1
    assert isinstance(js["seconds"], float) and js["seconds"] > 0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 30_000


def test_existing_log_is_extended(first_run, tmp_path, capsys):
    _, log, _ = first_run
    more = tmp_path / "more.npz"
    assert main(["localize", "paper", "--flights", "1", "--seed", "2", "--log", str(log), "--save-log", str(more),
                 "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    before, after = MeasurementLog.load(log), MeasurementLog.load(more)
    assert js["flights"] == 2 and js["new_flights"] == 1 and js["measurements"] == len(after)
    assert after.n_flights == 2 and len(after) > len(before)
    # the earlier measurements are kept unchanged, in front
    for a, b in zip(before.arrays, after.arrays):
        assert a.tobytes() == b[: len(a)].tobytes()
    # and the new flight is a new draw, not a replay of flight 0
    assert not np.array_equal(after.uav_xy[after.flight == 0][:50], after.uav_xy[after.flight == 1][:50])


def _error(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("skyharvest: error: ")
    return err[0]


@pytest.mark.parametrize("argv, text", [
    (["--flights", "0"], "--flights"),
    (["--flights", "two"], "--flights"),
    (["--seed", "-1"], "--seed"),
    (["--seed", "1.5"], "--seed"),
    (["--plot", "fig.jpg"], ".png"),
    (["--save-log", "log.txt"], ".npz"),
])
def test_bad_options_fail_fast(argv, text, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert text in _error(["localize", "paper", *argv], capsys)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_unreadable_or_foreign_log(tmp_path, capsys, tiny):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    assert "bad.npz" in _error(["localize", "paper", "--log", str(bad)], capsys)
    assert "not found" in _error(["localize", "paper", "--log", str(tmp_path / "none.npz")], capsys)
    foreign = MeasurementLog.for_scenario(tiny).save(tmp_path / "tiny.npz")
    assert "nodes" in _error(["localize", "paper", "--log", str(foreign)], capsys)


def test_existing_outputs_are_not_overwritten(first_run, capsys):
    _, log, png = first_run
    assert "already exists" in _error(["localize", "paper", "--save-log", str(log)], capsys)
    assert "already exists" in _error(["localize", "paper", "--plot", str(png)], capsys)


def test_a_log_off_the_map_is_refused(tmp_path, capsys, paper):
    """A log of this scenario (right fingerprint) whose UAV moved 1000 km off the 600 m x 800 m map would
    misplace the nodes by hundreds of metres: refused in one line naming the row and the field."""
    log = MeasurementLog.for_scenario(paper)
    log.add([[100.0, 100.0], [100.0, 700.0], [1e6 + 100.0, 100.0]], [0, 1, 2], [-80.0, -81.0, -82.0], 0)
    path = log.save(tmp_path / "moved.npz")
    err = _error(["localize", "paper", "--log", str(path)], capsys)
    assert err.startswith(f"skyharvest: error: --log {path}: row 3, uav_xy: must lie on the map [0, 600] x [0, 800]")
    assert list(tmp_path.iterdir()) == [path]
