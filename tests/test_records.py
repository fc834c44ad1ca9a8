"""Files a sweep reads back are untrusted: run summaries, error records, the manifest, events.jsonl rows.

Each kind is fuzzed from a genuine file (keys dropped, wrong types, NaN/inf/huge numbers, path-like strings,
deep nesting, non-UTF-8 bytes, truncation): the command either exits 2 with exactly one stderr line, or gives
the genuine file's result; never a traceback, and no file appears outside the sweep folder. Names derived
from file contents stay inside their folder.
"""

import json
import random
import re
import shutil
from pathlib import Path

import pytest

import skyharvest.experiments.report as report_module
import skyharvest.plotting as plotting
from skyharvest._io import atomic_write
from skyharvest.cli import main
from skyharvest.errors import SkyharvestError
from skyharvest.experiments.records import (check_event, check_run_summary, is_safe_name, load_manifest,
                                            run_id_of, safe_name, scenario_tag)
from skyharvest.experiments.report import load_runs
from skyharvest.experiments.run import RunSpec, run_one
from skyharvest.experiments.sweep import prepare_sweep, sweep

from conftest import write_tiny

FAST = {"dqn": {"hidden": [16], "learning_starts": 16, "updates_per_step": 1, "batch_size": 16}}
FAST_TOML = '[dqn]\nhidden = [16]\nlearning_starts = 16\nupdates_per_step = 1\nbatch_size = 16\n'
REPORT_FILES = ("curves.csv", "summary.csv", "summary.md")


@pytest.fixture(scope="module")
def sc(tmp_path_factory):
    return write_tiny(tmp_path_factory.mktemp("sc"))


@pytest.fixture(scope="module")
def genuine(sc, tmp_path_factory):
    """A finished sweep of two dqn seeds, 3 real episodes, plus a genuine error record of a third run."""
    out = tmp_path_factory.mktemp("genuine") / "sw"
    assert sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)["ok"] == 2
    missing = str(Path(sc).parent / "gone.toml")
    assert run_one(RunSpec(missing, "dqn", 0, 3), str(out), FAST)["status"] == "error"
    assert (out / "runs" / "gone__dqn__seed0.error.json").is_file()
    return out


@pytest.fixture
def cheap_figures(monkeypatch):
    """Figures as a few bytes: the fuzz is about what is read, and a PNG per mutant costs a second."""
    monkeypatch.setattr(report_module, "figure_curves", lambda curves, scenario: scenario)
    monkeypatch.setattr(report_module, "figure_localization", lambda curves, scenario: scenario)
    monkeypatch.setattr(report_module, "figure_trajectory", lambda run: run["run_id"])
    monkeypatch.setattr(report_module, "figure_cumulative", lambda runs, order: [r["run_id"] for r in runs])
    monkeypatch.setattr(plotting, "save_figure",
                        lambda fig, path, overwrite=False: atomic_write(path, lambda p: p.write_text(str(fig)),
                                                                        overwrite=overwrite))


def _tree(root: Path, skip: Path | None = None) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and not p.is_symlink() and (skip is None or skip not in p.parents)}


def _report_outputs(out: Path) -> dict:
    rep = out / "report"
    return {p.name: p.read_bytes() for p in sorted(rep.iterdir())} if rep.is_dir() else {}


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("skyharvest: error: "), err
    return err


# ---- mutations of a genuine JSON file ---------------------------------------------------------------------
BAD = [float("nan"), float("inf"), -float("inf"), 1e308, 10**30, 10**400, -1, -1e-9, 2.5, "abc", "", None, True,
       False, [], {}, [[1.0, 2.0]], "../../outside", "/etc/passwd", "a/b", "x\ny", "..", 2**63]


def _nodes(obj, path=()):
    yield path
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _nodes(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _nodes(v, path + (i,))


def _set(obj, path, value):
    if not path:
        return value
    parent = obj
    for k in path[:-1]:
        parent = parent[k]
    parent[path[-1]] = value
    return obj


def mutate(text: str, rng: random.Random) -> bytes:
    """One crafted variant of a genuine JSON object file."""
    op = rng.choice(["drop", "drop", "bad", "bad", "bad", "nest", "truncate", "bytes", "path"])
    if op == "truncate":
        return text.encode()[: rng.randrange(len(text))]
    if op == "bytes":
        b = text.encode()
        i = rng.randrange(len(b))
        return b[:i] + rng.choice([b"\xff\xfe", b"\x80", b"\xc3"]) + b[i:]
    obj = json.loads(text)
    paths = list(_nodes(obj))
    if op == "drop":
        holders = [p for p in paths if isinstance(_get(obj, p), dict) and _get(obj, p)]
        p = rng.choice(holders)
        del _get(obj, p)[rng.choice(sorted(_get(obj, p)))]
    elif op == "nest":  # spliced in as text: json.dumps itself would recurse too deep
        n = rng.choice([70, 500, 5000])
        obj = _set(obj, rng.choice(paths[1:]), "@NEST@")
        return json.dumps(obj).replace('"@NEST@"', "[" * n + "0" + "]" * n).encode()
    elif op == "path":
        strings = [p for p in paths if isinstance(_get(obj, p), str)] or paths[1:]
        obj = _set(obj, rng.choice(strings), rng.choice(["../../../victim", "/tmp/x/../../y", "a/b/c", "..",
                                                         "C:\\x", "x\x00y"]))
    else:
        obj = _set(obj, rng.choice(paths[1:]), rng.choice(BAD))
    return json.dumps(obj).encode()


def _get(obj, path):
    for k in path:
        obj = obj[k]
    return obj


# ---- names ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("arg, tag", [
    ("paper", "paper"), ("suites/s0/s0_004.toml", "s0_004"), ("../../../some/where/victim", "victim"),
    ("x/my.scenario.toml", "my.scenario"), ("x/scen.txt", "scen.txt"), ("x/.hidden.toml", "hidden"),
    ("../..", "_"), ("a b\nc.toml", "a b_c"), ("..toml", "scenario"), ("a..b.toml", "a_b"), ("städte.toml", "städte"), ("", "scenario"),
])
def test_scenario_tags_are_safe_file_names(arg, tag):
    assert scenario_tag(arg) == tag and is_safe_name(tag)
    assert run_id_of(arg, "dqn", 3) == f"{tag}__dqn__seed3"


@pytest.mark.parametrize("bad", ["", ".", "..", "a/b", "a\\b", "a..b", ".x", "x\x00", "x\n", "x.", "a|b",
                                 "x" * 161, 3, None])
def test_unsafe_names_are_refused(bad):
    assert not is_safe_name(bad)
    if isinstance(bad, str):
        assert is_safe_name(safe_name(bad))


# ---- the cases ------------------------------------------------------------------------------------
def _summary(genuine, seed=0) -> dict:
    return json.loads((genuine / "runs" / f"tiny__dqn__seed{seed}.json").read_text())


def test_report_never_writes_where_a_summary_points(genuine, tmp_path, capsys, monkeypatch, cheap_figures):
    import skyharvest.scenario as scenario_module

    root = tmp_path / "a" / "b" / "c"
    out = root / "sw"
    shutil.copytree(genuine, out)
    victim = tmp_path / "some" / "where" / "victim.png"
    victim.parent.mkdir(parents=True)
    victim.write_bytes(b"precious")
    d = _summary(genuine, 1)
    d["scenario_arg"] = "../../../some/where/victim"
    (out / "runs" / "tiny__dqn__seed1.json").write_text(json.dumps(d))
    assert main(["report", str(out)]) == 2
    err = _one_error_line(capsys)
    assert "tiny__dqn__seed1.json: not a valid run summary: run_id: is not the run of its scenario" in err
    # the same values made consistent (file and run id renamed): reported, the figure named by a safe tag
    (out / "runs" / "tiny__dqn__seed1.json").unlink()
    d["run_id"] = "victim__dqn__seed1"
    (out / "runs" / "victim__dqn__seed1.json").write_text(json.dumps(d))
    (out / "report").mkdir(exist_ok=True)

    def never(*a, **k):
        raise AssertionError("report rebuilt a scenario")

    monkeypatch.setattr(scenario_module, "load_scenario", never)
    before = _tree(tmp_path, skip=out / "report")
    assert main(["report", str(out)]) == 0
    assert (out / "report" / "fig1_victim.png").is_file() and victim.read_bytes() == b"precious"
    assert _tree(tmp_path, skip=out / "report") == before


def test_sweep_of_a_scenario_without_toml_suffix_stays_in_out(sc, tmp_path, capsys, cheap_figures):
    folder = tmp_path / "scenarios"
    folder.mkdir()
    scen = folder / "tinyscen"
    shutil.copy(sc, scen)
    out = tmp_path / "sw"
    assert sweep([str(scen)], ["dqn"], 1, 2, out, config=FAST, progress=False)["ok"] == 1
    assert sorted(p.name for p in folder.iterdir()) == ["tinyscen"]
    assert [r["run_id"] for r in load_runs(out)] == ["tinyscen__dqn__seed0"]
    assert (out / "work" / "tinyscen__dqn__seed0" / "checkpoint.pt").is_file()
    assert main(["report", str(out)]) == 0 and (out / "report" / "fig1_tinyscen.png").is_file()


def test_an_ok_summary_without_a_curve_is_redone_and_refused_by_report(sc, genuine, tmp_path, capsys):
    out = tmp_path / "sw"
    shutil.copytree(genuine, out)
    bad = b'{"status": "ok", "run_id": "tiny__dqn__seed1"}'
    (out / "runs" / "tiny__dqn__seed1.json").write_bytes(bad)
    assert main(["report", str(out)]) == 2
    assert "tiny__dqn__seed1.json: not a valid run summary: scenario_arg: missing" in _one_error_line(capsys)
    c = sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)
    assert c == {"total": 2, "skipped": 1, "ok": 1, "error": 0}
    assert (out / "runs" / "tiny__dqn__seed1.json.damaged").read_bytes() == bad  # kept, never lost
    assert _summary(out, 1)["curve"] == _summary(genuine, 1)["curve"]


@pytest.mark.parametrize("change", [
    lambda d: d.update(curve=d["curve"][:2], real_episodes_to_95=None),  # fewer episodes than the sweep's
    lambda d: d["curve"][1].update(score=float("nan")),
    lambda d: d.update(real_episodes_to_95=1),  # does not match the curve
])
def test_a_damaged_summary_of_the_sweep_is_redone(sc, genuine, tmp_path, change):
    out = tmp_path / "sw"
    shutil.copytree(genuine, out)
    d = _summary(genuine, 0)
    change(d)
    (out / "runs" / "tiny__dqn__seed0.json").write_text(json.dumps(d))
    assert sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)["ok"] == 1
    assert _summary(out, 0)["curve"] == _summary(genuine, 0)["curve"]


def test_an_error_record_without_run_id_is_refused_in_one_line(genuine, tmp_path, capsys):
    out = tmp_path / "sw"
    shutil.copytree(genuine, out)
    p = out / "runs" / "gone__dqn__seed0.error.json"
    d = json.loads(p.read_text())
    del d["run_id"]
    p.write_text(json.dumps(d))
    assert main(["report", str(out)]) == 2
    assert "gone__dqn__seed0.error.json: not a valid error record: run_id: missing" in _one_error_line(capsys)


def test_a_symlinked_report_or_work_folder_is_refused(sc, genuine, tmp_path, capsys):
    out = tmp_path / "sw"
    shutil.copytree(genuine, out)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (out / "report").symlink_to(elsewhere)
    assert main(["report", str(out)]) == 2
    assert "report: not a folder of the sweep" in _one_error_line(capsys) and not any(elsewhere.iterdir())
    (out / "runs" / "tiny__dqn__seed1.json").unlink()
    shutil.rmtree(out / "work" / "tiny__dqn__seed1")
    (out / "work" / "tiny__dqn__seed1").symlink_to(elsewhere)
    assert sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)["error"] == 1
    rec = json.loads((out / "runs" / "tiny__dqn__seed1.error.json").read_text())
    assert "is a symbolic link" in rec["error"] and not any(elsewhere.iterdir())


def test_every_field_check_names_its_field(genuine):
    d = _summary(genuine)
    path = genuine / "runs" / "tiny__dqn__seed0.json"
    assert check_run_summary(json.loads(json.dumps(d)), path)["run_id"] == "tiny__dqn__seed0"
    cases = [(("curve", 2, "score"), float("inf"), "curve[2].score: must be a finite number in [0, 1.5]"),
             (("curve", 1, "real_episodes"), 3, "curve[1].real_episodes: must be 2"),
             (("curve", 0, "actions", 0), 5, "curve[0].actions[0]: must be in [0, 4]"),
             (("seed",), True, "seed: must be a whole number"),
             (("optimum",), -1.0, "optimum: must be a finite number"),
             (("optimum",), 10**400, "optimum: must be a finite number"),  # beyond any float: no OverflowError
             (("seconds",), float("nan"), "seconds: must be a finite number"),
             (("curve", 1, "expected_data"), 0.0, "curve[1].expected_data: must be score x optimum"),
             (("localization_error_m",), [1.0], "localization_error_m: must be the last curve entry's"),
             (("real_episodes_to_95",), 4, "real_episodes_to_95: does not match the curve"),
             (("figure", "trajectory", 0, 0), 1e6, "figure.trajectory[0][0]: must be a finite number in [0, 150]"),
             (("figure", "known"), [True], "figure.known: must hold 3 to 3 entries"),
             (("method",), "../dqn", "method: must be a safe name"),
             (("curve", 1, "flown_score"), 2.0, "curve[1].flown_score: must be a finite number in [0, 1.5]"),
             (("curve", 0, "flown_actions", 0), 7, "curve[0].flown_actions[0]: must be in [0, 4]"),
             (("curve", 0, "flown_actions"), [], "curve[0].flown_actions: must hold 1 to"),
             (("curve", 2, "flown_expected_data"), 0.0, "curve[2].flown_expected_data: must be flown_score x optimum"),
             (("curve", 2, "flown_expected_data"), -1.0, "curve[2].flown_expected_data: must be a finite number")]
    for path_in, value, text in cases:
        bad = _set(json.loads(json.dumps(d)), path_in, value)
        with pytest.raises(SkyharvestError, match="^" + str(path).replace(".", r"\.") + ": not a valid run summary: ") as exc:
            check_run_summary(bad, path)
        assert text in str(exc.value)


def test_a_summary_stores_every_flown_flight_or_none(sc, genuine, tmp_path):
    """A summary of this version carries the three flown keys in every curve point; one of an older version
    none (it loads, and the sweep counts it finished); a summary with some of them is refused, naming the point
    and the key."""
    # catches: records.py _check_flown deciding per point (`any(k in e ...)`) instead of by curve[0]: a point
    # without its flown flight would load, and the report's cumulative would skip that flight
    d = _summary(genuine)
    path = genuine / "runs" / "tiny__dqn__seed0.json"
    assert all({"flown_actions", "flown_expected_data", "flown_score"} <= set(c) for c in d["curve"])
    old = json.loads(json.dumps(d))
    for c in old["curve"]:
        for k in ("flown_actions", "flown_expected_data", "flown_score"):
            del c[k]
    assert check_run_summary(json.loads(json.dumps(old)), path)["curve"] == old["curve"]
    for broken, text in ((("curve", 1, "flown_score"), "curve[1].flown_score: missing"),
                         (("curve", 0, "flown_actions"), "curve[0].flown_actions: missing")):
        bad = json.loads(json.dumps(d))
        del _get(bad, broken[:-1])[broken[-1]]
        with pytest.raises(SkyharvestError, match=re.escape(text)):
            check_run_summary(bad, path)
    partial = json.loads(json.dumps(old))
    partial["curve"][2]["flown_score"] = d["curve"][2]["flown_score"]
    with pytest.raises(SkyharvestError, match=re.escape("curve[2].flown_score: must be absent, as in curve[0]")):
        check_run_summary(partial, path)
    # an older finished summary in a sweep folder is a finished run: kept as it is, not redone
    out = tmp_path / "sw"
    shutil.copytree(genuine, out)
    (out / "runs" / "tiny__dqn__seed0.json").write_text(json.dumps(old))
    before = _tree(out)
    assert sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False) == {"total": 2, "skipped": 2, "ok": 0,
                                                                              "error": 0}
    assert _tree(out) == before


def test_event_rows_with_and_without_flown_score(stopped, tmp_path):
    """A current row's flown_score is range-checked; a row of an older version (no flown_score) is read with it
    null; given the checkpoint's curve, such a row is rebuilt from the curve, so the log holds what was flown."""
    # catches: records.py check_event `c.number(row["flown_score"], "flown_score", 0.0, MAX_SCORE)` dropped
    from skyharvest.agents.tracking import EVENTS, RunTracker

    src, curve = stopped
    one, two = (json.loads(line) for line in (src / EVENTS).read_text().splitlines())
    assert one["flown_score"] == curve[0]["flown_score"] and check_event(one, "row") == one
    assert check_event({**one, "flown_score": None}, "row")["flown_score"] is None
    for bad in (1.6, -0.1, "0.5", True, float("nan")):
        with pytest.raises(SkyharvestError, match=r"^ev\.jsonl: line 1: not a valid run log row: flown_score: "):
            check_event({**one, "flown_score": bad}, "ev.jsonl: line 1")
    older = {k: v for k, v in one.items() if k != "flown_score"}
    assert check_event(older, "row") == {**older, "flown_score": None}
    out = tmp_path / "r"
    out.mkdir()
    (out / EVENTS).write_text(json.dumps(older) + "\n" + json.dumps(two) + "\n")
    assert [json.loads(r) for r in RunTracker(out, "dqn", 0, first_episode=3).rows] == [{**older, "flown_score": None}, two]
    rows = [json.loads(r) for r in RunTracker(out, "dqn", 0, first_episode=3, curve=curve).rows]
    assert [r["flown_score"] for r in rows] == [c["flown_score"] for c in curve[:2]] and rows[1] == two


# ---- fuzz: run summary and error record through `report` --------------------------------------------------
@pytest.mark.parametrize("target", ["tiny__dqn__seed1.json", "gone__dqn__seed0.error.json"])
def test_fuzzed_records_give_one_line_or_the_genuine_report(genuine, tmp_path, capsys, cheap_figures, target):
    ref = tmp_path / "ref"
    shutil.copytree(genuine, ref)
    assert main(["report", str(ref)]) == 0
    want = _report_outputs(ref)
    text = (genuine / "runs" / target).read_text()
    rng = random.Random(target)
    refused = 0
    for k in range(40):
        root = tmp_path / f"m{k}"
        out = root / "sw"
        shutil.copytree(genuine, out)
        (out / "runs" / target).write_bytes(mutate(text, rng))
        before = _tree(root, skip=out / "report")
        capsys.readouterr()
        rc = main(["report", str(out)])
        if rc == 2:
            refused += 1
            err = _one_error_line(capsys)
            assert target in err
        else:
            assert rc == 0 and _report_outputs(out) == want
        assert _tree(root, skip=out / "report") == before  # nothing written but the report
        shutil.rmtree(root)
    assert refused >= 20  # most variants are refused (the rest touch fields the report does not read)


# ---- fuzz: the manifest through `sweep` -------------------------------------------------------------------
def test_fuzzed_manifests_give_one_line_or_the_genuine_sweep(sc, genuine, tmp_path, capsys):
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST_TOML)
    text = (genuine / "manifest.json").read_text()
    assert load_manifest(genuine / "manifest.json")["settings"]["seeds"] == [0, 1]
    rng = random.Random(7)
    refused = 0
    for k in range(40):
        root = tmp_path / f"m{k}"
        out = root / "sw"
        shutil.copytree(genuine, out)
        (out / "manifest.json").write_bytes(mutate(text, rng))
        before = _tree(root)
        capsys.readouterr()
        rc = main(["sweep", sc, "--methods", "dqn", "--seeds", "2", "--real-episodes", "3", "--out", str(out),
                   "--config", str(cfg), "--quiet"])
        if rc == 2:
            refused += 1
            err = _one_error_line(capsys)
            assert "manifest.json: " in err or f"{out}: holds a sweep with other settings" in err
        else:
            assert rc == 0 and "2 already finished, 0 ran" in capsys.readouterr().out
        assert _tree(root) == before  # a finished sweep rewrites nothing, a refused one writes nothing
        shutil.rmtree(root)
    assert refused >= 25


# ---- fuzz: events.jsonl rows on resume --------------------------------------------------------------------
@pytest.fixture(scope="module")
def stopped(sc, tmp_path_factory):
    """A run stopped after episode 2 of 3 (checkpoint and events.jsonl of episodes 1, 2)."""
    from skyharvest.agents.train import train
    from skyharvest.settings import TrainConfig

    out = tmp_path_factory.mktemp("stopped") / "run"
    res = train(sc, "dqn", 0, 3, TrainConfig.from_dict(FAST), out=out, stop_after=2)
    return out, res.curve


def test_fuzzed_event_rows_are_checked_or_dropped(stopped, tmp_path):
    from skyharvest.agents.tracking import EVENTS, RunTracker

    src, curve = stopped
    lines = (src / EVENTS).read_text().splitlines()
    assert len(lines) == 2
    rng = random.Random(3)
    for k in range(60):
        out = tmp_path / f"r{k}"
        out.mkdir()
        i = rng.randrange(2)
        bad = mutate(lines[i], rng)
        (out / EVENTS).write_bytes(b"\n".join(bad if j == i else s.encode() for j, s in enumerate(lines)) + b"\n")
        rows = [check_event(json.loads(r), "row") for r in RunTracker(out, "dqn", 0, first_episode=3).rows]
        eps = [r["real_episodes"] for r in rows]  # only valid rows survive, one per episode, in order
        assert 2 - i in eps and set(eps) <= {1, 2} and eps == sorted(set(eps))
        # given the checkpoint's curve, every earlier episode has exactly one row, agreeing with the curve
        full = [json.loads(r) for r in RunTracker(out, "dqn", 0, first_episode=3, curve=curve).rows]
        assert [r["real_episodes"] for r in full] == [1, 2]
        assert [r["score"] for r in full] == [c["score"] for c in curve[:2]]
        assert [r["steps"] for r in full] == [len(c["actions"]) for c in curve[:2]]
        shutil.rmtree(out)


def test_resume_with_fuzzed_events_gives_the_unbroken_curve(sc, stopped, tmp_path):
    from skyharvest.agents.train import train
    from skyharvest.settings import TrainConfig

    src, _ = stopped
    unbroken = train(sc, "dqn", 0, 3, TrainConfig.from_dict(FAST)).curve
    lines = (src / "events.jsonl").read_text().splitlines()
    rng = random.Random(11)
    for k in range(4):
        out = tmp_path / f"r{k}"
        shutil.copytree(src, out)
        (out / "events.jsonl").write_bytes(mutate(lines[0], rng) + b"\n" + lines[1].encode() + b"\n")
        res = train(sc, "dqn", 0, 3, TrainConfig.from_dict(FAST), out=out, resume=True)
        assert res.curve == unbroken
        rows = [check_event(json.loads(s), "row") for s in (out / "events.jsonl").read_text().splitlines()]
        eps = [r["real_episodes"] for r in rows]
        assert eps[-2:] == [2, 3] and len(set(eps)) == len(eps) and eps == sorted(eps)
        assert [r["score"] for r in rows] == [unbroken[e - 1]["score"] for e in eps]


def test_a_fifo_as_events_log_is_refused_without_blocking(stopped, tmp_path):
    import os

    from skyharvest.agents.tracking import RunTracker

    out = tmp_path / "r"
    out.mkdir()
    os.mkfifo(out / "events.jsonl")
    with pytest.raises(SkyharvestError, match="not a regular file"):
        RunTracker(out, "dqn", 0, first_episode=3)


# ---- the manifest records every setting -------------------------------------------------------------------
# One valid change in every section and top-level key of the settings tree.
CHANGES = {"dqn": {"dqn": {**FAST["dqn"], "lr": 0.002}}, "map_dqn": {"map_dqn": {"gamma": 0.9}},
           "model": {"model": {"sim_episodes": 151}}, "obs_encoding": {"obs_encoding": "onehot"},
           "learning": {"learning": {"max_iter": 601}}, "penalty": {"penalty": 0.5},
           "torch_threads": {"torch_threads": 2}}


def test_the_manifest_records_every_setting(sc, tmp_path):
    from skyharvest.settings import TrainConfig

    assert sorted(CHANGES) == sorted(TrainConfig().to_dict())  # every section of the tree is varied
    out = tmp_path / "sw"
    prepare_sweep([sc], ["dqn", "dqn-raw"], 2, "dqn=3,dqn-raw=4", out, config=FAST)
    manifest = json.loads((out / "manifest.json").read_text())["settings"]
    assert manifest["real_episodes"] == {"dqn": 3, "dqn-raw": 4} and manifest["seeds"] == [0, 1]
    assert manifest["config"] == json.loads(json.dumps(TrainConfig.from_dict(FAST).to_dict()))
    for section, change in CHANGES.items():
        cfg = {**FAST, **change}
        fresh = tmp_path / f"fresh-{section}"
        prepare_sweep([sc], ["dqn", "dqn-raw"], 2, "dqn=3,dqn-raw=4", fresh, config=cfg)
        other = json.loads((fresh / "manifest.json").read_text())["settings"]["config"]
        assert other[section] != manifest["config"][section], section  # the manifest holds the change
        with pytest.raises(SkyharvestError, match=r"other settings \(config\)"):
            prepare_sweep([sc], ["dqn", "dqn-raw"], 2, "dqn=3,dqn-raw=4", out, config=cfg)
    other = [((["dqn", "dqn-raw"], 2, "dqn=3,dqn-raw=5"), "real_episodes"),
             ((["dqn", "dqn-raw"], [0, 2], "dqn=3,dqn-raw=4"), "seeds"),
             ((["dqn-raw", "dqn"], 2, "dqn=3,dqn-raw=4"), "methods")]
    for (methods, seeds, eps), key in other:
        with pytest.raises(SkyharvestError, match=rf"other settings \({key}\)"):
            prepare_sweep([sc], methods, seeds, eps, out, config=FAST)
    copy = Path(sc).parent / "copy" / "tiny.toml"
    copy.parent.mkdir(exist_ok=True)
    shutil.copy(sc, copy)
    with pytest.raises(SkyharvestError, match=r"other settings \(scenarios\)"):
        prepare_sweep([str(copy)], ["dqn", "dqn-raw"], 2, "dqn=3,dqn-raw=4", out, config=FAST)


def test_duplicate_and_foreign_event_rows_are_dropped(stopped, tmp_path):
    from skyharvest.agents.tracking import EVENTS, RunTracker

    src, curve = stopped
    one, two = (src / EVENTS).read_text().splitlines()
    other_seed = json.dumps({**json.loads(two), "seed": 5})
    lying = json.dumps({**json.loads(one), "score": 0.123})  # valid, but not what the checkpoint holds
    out = tmp_path / "r"
    out.mkdir()
    (out / EVENTS).write_text("\n".join([one, one, other_seed, two, two]) + "\n")
    assert RunTracker(out, "dqn", 0, first_episode=3).rows == [one, two]
    (out / EVENTS).write_text("\n".join([lying, two]) + "\n")
    rows = [json.loads(r) for r in RunTracker(out, "dqn", 0, first_episode=3, curve=curve).rows]
    assert rows[0]["score"] == curve[0]["score"] and rows[0]["seconds"] is None and rows[1] == json.loads(two)


def test_negative_or_fractional_seeds_are_refused_before_anything_is_written(sc, tmp_path):
    for seeds in ([-1], [0, 1.5], [True]):
        with pytest.raises(SkyharvestError, match=r"^`seeds`: must be whole numbers >= 0"):
            prepare_sweep([sc], ["dqn"], seeds, 2, tmp_path / "sw", config=FAST)
    assert not (tmp_path / "sw").exists()


def test_a_refused_value_is_shown_whole_up_to_40_characters_then_cut():
    """A refusal quotes the value it got: its repr whole up to 40 characters, beyond that the first 37 and "..."
    (so one crafted value cannot make the line long)."""
    # catches: records.py _show `len(text) <= 40` -> `<= 41`
    row = {"method": "dqn", "seed": 0, "real_episodes": 1, "score": 0.5, "expected_data": 1.0, "steps": 3,
           "localization_error_m": None, "seconds": None}
    prefix = "ev.jsonl: line 2: not a valid run log row: seed: must be a whole number (got "
    for seed, shown in (("x" * 38, "'" + "x" * 38 + "'"), ("x" * 39, "'" + "x" * 36 + "..."),
                        ("x" * 40, "'" + "x" * 36 + "...")):  # reprs of 40, 41 and 42 characters
        with pytest.raises(SkyharvestError) as exc:
            check_event({**row, "seed": seed}, "ev.jsonl: line 2")
        assert str(exc.value) == prefix + shown + ")"
