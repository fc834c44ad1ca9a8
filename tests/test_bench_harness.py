"""The benchmarks' shared harness (benchmarks/harness.py): header, atomic writes, quantiles, fresh-process timer."""

from __future__ import annotations

import csv
import importlib.util
import json
import stat
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # a dataclass needs its module registered
    spec.loader.exec_module(mod)
    return mod


h = _load("harness")


def test_header_has_every_common_key():
    head = h.header("unit", ["--seeds", "2"])
    assert tuple(head) == h.HEADER_KEYS
    assert head["benchmark"] == "unit"
    assert head["created"].endswith("+00:00")  # UTC
    assert head["command"].startswith("python ") and head["command"].endswith("--seeds 2")
    m = head["machine"]
    assert {"cpus", "cpu_model", "ram_bytes", "ram_gb", "platform", "hostname", "load_average"} <= set(m)
    assert m["cpus"] >= 1
    v = head["versions"]
    assert {"python", "numpy", "torch", "skyharvest", "git_commit", "git_dirty"} <= set(v)
    assert v["python"] == ".".join(map(str, sys.version_info[:3])) and v["numpy"] == np.__version__
    json.dumps(head)  # goes into a JSON file as is


def test_header_extras_are_added():
    head = h.header("unit", [], machine_extra={"numba_threads": 3}, versions_extra={"numba": "x"})
    assert head["machine"]["numba_threads"] == 3 and head["versions"]["numba"] == "x"
    assert "cpus" in head["machine"] and "numpy" in head["versions"]


def test_write_json_refuses_to_overwrite_unless_asked(tmp_path):
    path = tmp_path / "sub" / "r.json"
    h.write_json(path, {"a": 1})
    assert json.loads(path.read_text()) == {"a": 1}
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    with pytest.raises(FileExistsError):
        h.write_json(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 1}  # untouched
    h.write_json(path, {"a": 3}, overwrite=True)
    assert json.loads(path.read_text()) == {"a": 3}
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]  # no temporary file left behind


def test_failed_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "r.txt"
    h.write_text(path, "old\n")

    def boom(tmp):
        tmp.write_text("half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        h.write_file(path, boom, overwrite=True)
    assert path.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["r.txt"]


def test_write_csv_dicts_and_rows(tmp_path):
    path = h.write_csv(tmp_path / "a.csv", [{"x": 1, "y": "a"}, {"x": 2, "z": 0.5}])
    rows = list(csv.DictReader(path.open()))
    assert rows == [{"x": "1", "y": "a", "z": ""}, {"x": "2", "y": "", "z": "0.5"}]
    with pytest.raises(FileExistsError):
        h.write_csv(path, [[1, 2]])
    h.write_csv(path, [[1, 2]], fieldnames=["p", "q"], overwrite=True)
    assert path.read_text() == "p,q\n1,2\n"


def test_quantiles_against_numpy():
    values = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0, 5.0, 3.0, 5.0]
    v = np.array(values)
    q = h.quantiles(values + [None], ("min", "median", "p90", "p25", "max", "mean", "n"))
    assert q == {"min": 1.0, "median": float(np.median(v)), "p90": pytest.approx(float(np.quantile(v, 0.9))),
                 "p25": pytest.approx(float(np.percentile(v, 25))), "max": 9.0, "mean": pytest.approx(v.mean()),
                 "n": 11}
    assert tuple(h.quantiles(values)) == ("min", "median", "p90", "max")  # the default statistics, in order
    assert h.quantiles([None]) == {} and h.quantiles([]) == {}
    with pytest.raises(ValueError):
        h.quantiles(values, ("p101",))


def test_fresh_process_timer_measures_a_sleep():
    run = h.run_python("import time; time.sleep(0.2); print('{\"ok\": 1}')")
    assert run.returncode == 0 and not run.timed_out
    assert run.json() == {"ok": 1}
    assert run.wall_s >= 0.2  # the sleep is inside the measured interval
    assert run.cpu_s is not None and 0 <= run.cpu_s < run.wall_s  # asleep, not busy: less CPU than wall
    assert run.peak_rss_mb is not None and run.peak_rss_mb > 1  # an interpreter is megabytes
    rec = run.record()
    assert {"returncode", "wall_s", "peak_rss_mb", "cpu_s", "timed_out"} == set(rec)
    json.dumps(rec)


def test_fresh_process_timer_sees_the_bigger_child_and_failures():
    small = h.run_python("pass")
    big = h.run_python("b = bytearray(200 * 2**20); b[::4096] = b'x' * len(b[::4096])")
    assert big.peak_rss_mb > small.peak_rss_mb + 100  # per child (os.wait4), not the max over all children
    bad = h.run_python("import sys; sys.stderr.write('no'); sys.exit(3)")
    assert bad.returncode == 3 and bad.stderr == "no"
    with pytest.raises(Exception):
        h.run_python("raise SystemExit(2)", check=True)
    slow = h.run_python("import time; time.sleep(30)", timeout=0.5)
    assert slow.timed_out and slow.returncode != 0 and slow.wall_s < 30
