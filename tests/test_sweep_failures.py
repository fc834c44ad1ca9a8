"""Sweep failure and recovery paths: parallel workers, redo of a failed run, duplicate run ids, files in the
sweep directory that are not what the sweep wrote. Each asserts the one-line message and that nothing
saved is lost."""

import json
import os
import pickle
from pathlib import Path

import pytest

import skyharvest.agents.train as train_module
from skyharvest.cli import main
from skyharvest.errors import SkyharvestError
from skyharvest.experiments.report import load_errors, load_runs, make_report
from skyharvest.experiments.sweep import sweep

from conftest import write_tiny

FAST = {"dqn": {"hidden": [16], "learning_starts": 16, "updates_per_step": 1, "batch_size": 16}}


@pytest.fixture(scope="module")
def sc(tmp_path_factory):
    return write_tiny(tmp_path_factory.mktemp("sc"))


@pytest.fixture(scope="module")
def reference(sc, tmp_path_factory):
    """An unbroken sweep of two dqn seeds, 3 real episodes each, one job."""
    out = tmp_path_factory.mktemp("ref") / "sw"
    assert sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)["ok"] == 2
    return out


def _curves(out):
    return {r["run_id"]: r["curve"] for r in load_runs(out)}


def _tree(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def _one_line(exc) -> str:
    msg = str(exc.value)
    assert "\n" not in msg, msg
    return msg


def test_two_jobs_give_the_runs_of_one_job(sc, reference, tmp_path):
    out = tmp_path / "sw"
    c = sweep([sc], ["dqn"], 2, 3, out, jobs=2, config=FAST, progress=False)
    assert c == {"total": 2, "skipped": 0, "ok": 2, "error": 0}
    assert _curves(out) == _curves(reference)


def test_a_failed_run_is_redone_from_its_checkpoint(sc, reference, tmp_path, monkeypatch):
    real = train_module.train
    failures = []

    def flaky(scenario, method, seed, real_episodes, *args, **kw):
        if seed == 1 and not failures:  # the first attempt dies after checkpointing episode 2
            real(scenario, method, seed, real_episodes, *args, **{**kw, "stop_after": 2})
            failures.append(seed)
            raise RuntimeError("node lost (simulated)")
        return real(scenario, method, seed, real_episodes, *args, **kw)

    monkeypatch.setattr(train_module, "train", flaky)
    out = tmp_path / "sw"
    assert sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False) == \
        {"total": 2, "skipped": 0, "ok": 1, "error": 1}
    err = out / "runs" / "tiny__dqn__seed1.error.json"
    assert json.loads(err.read_text())["error"] == "RuntimeError: node lost (simulated)"
    assert [e["run_id"] for e in load_errors(out)] == ["tiny__dqn__seed1"]
    assert (out / "work" / "tiny__dqn__seed1" / "checkpoint.pt").exists()
    ok0 = (out / "runs" / "tiny__dqn__seed0.json").read_bytes()
    # the same command again: the finished run is skipped, the failed one resumed and finished
    assert sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False) == \
        {"total": 2, "skipped": 1, "ok": 1, "error": 0}
    assert (out / "runs" / "tiny__dqn__seed0.json").read_bytes() == ok0
    assert not err.exists() and load_errors(out) == []
    assert _curves(out) == _curves(reference)  # resumed to exactly the unbroken run
    assert "failed run" not in Path(make_report(out)["summary_md"]).read_text()
    # and a third time there is nothing left to do
    assert sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)["skipped"] == 2


@pytest.mark.parametrize("methods, seeds, text", [
    (["dqn", "dqn"], 1, "run tiny__dqn__seed0 appears twice: a method or a seed is given twice"),
    (["dqn"], [0, 0], "run tiny__dqn__seed0 appears twice: a method or a seed is given twice"),
])
def test_duplicate_run_ids(sc, tmp_path, methods, seeds, text):
    out = tmp_path / "sw"
    with pytest.raises(SkyharvestError) as exc:
        sweep([sc], methods, seeds, 2, out, config=FAST, progress=False)
    assert text in _one_line(exc) and not out.exists()


def test_two_scenarios_with_one_file_name(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, b = write_tiny(tmp_path / "a"), write_tiny(tmp_path / "b", battery=5.0)
    with pytest.raises(SkyharvestError) as exc:
        sweep([a, b], ["dqn"], 1, 2, tmp_path / "sw", config=FAST, progress=False)
    assert "run tiny__dqn__seed0 appears twice: two scenarios share a file name" in _one_line(exc)
    assert not (tmp_path / "sw").exists()


@pytest.mark.parametrize("content, text", [
    (b"\xff\xfe\x00garbage", "unreadable manifest"),
    (b'{"settings": ', "unreadable manifest"),
    (b"[1, 2]", "unreadable manifest (not a JSON object)"),
    (b'{"version": 1}', "not a valid manifest: settings: missing"),
    (b'{"version": "1", "settings": {}}', "not a valid manifest: version: unsupported manifest version"),
])
def test_unreadable_manifest_is_refused_and_kept(sc, reference, tmp_path, content, text, capsys):
    import shutil

    out = tmp_path / "sw"
    shutil.copytree(reference, out)
    (out / "manifest.json").write_bytes(content)
    before = _tree(out)
    with pytest.raises(SkyharvestError) as exc:
        sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)
    assert text in _one_line(exc)
    assert main(["sweep", sc, "--methods", "dqn", "--seeds", "2", "--real-episodes", "3", "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("skyharvest: error:") and len(err.splitlines()) == 1 and text in err
    assert _tree(out) == before


@pytest.mark.parametrize("content, text", [
    (b"\x80\x04garbage", "unreadable run summary"),
    (b'{"status": "error", "run_id": "tiny__dqn__seed1"}', "not a finished run of this sweep"),
    (b'{"status": "ok", "run_id": "tiny__dqn__seed0"}', "not a finished run of this sweep"),
])
def test_foreign_run_summary_is_refused_not_overwritten(sc, reference, tmp_path, content, text):
    import shutil

    out = tmp_path / "sw"
    shutil.copytree(reference, out)
    (out / "runs" / "tiny__dqn__seed1.json").write_bytes(content)
    before = _tree(out)
    with pytest.raises(SkyharvestError) as exc:
        sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)
    assert text in _one_line(exc) and "tiny__dqn__seed1.json" in str(exc.value)
    assert _tree(out) == before


def test_report_refuses_garbage_in_one_line(reference, tmp_path, capsys):
    import shutil

    out = tmp_path / "sw"
    shutil.copytree(reference, out)
    (out / "runs" / "tiny__dqn__seed9.error.json").write_bytes(b"\xff\xff not json")
    with pytest.raises(SkyharvestError) as exc:
        load_errors(out)
    assert "unreadable error record" in _one_line(exc)
    (out / "runs" / "tiny__dqn__seed9.error.json").unlink()
    (out / "runs" / "tiny__dqn__seed9.json").write_bytes(b"\xff\xff not json")
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unreadable run summary" in err and "seed9" in err


def test_a_crafted_checkpoint_in_a_sweep_directory_never_runs(sc, reference, tmp_path):
    """The shared-filesystem case: anyone who can write work/<id>/ must not run code on the workers."""
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    out = tmp_path / "sw"
    (out / "work" / "tiny__dqn__seed1").mkdir(parents=True)
    (out / "work" / "tiny__dqn__seed1" / "checkpoint.pt").write_bytes(pickle.dumps(Evil()))
    c = sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)
    assert c == {"total": 2, "skipped": 0, "ok": 1, "error": 1}
    assert not marker.exists()
    rec = json.loads((out / "runs" / "tiny__dqn__seed1.error.json").read_text())
    assert rec["error"].startswith("SkyharvestError: ") and "refused" in rec["error"] and "\n" not in rec["error"]
    assert _curves(out)["tiny__dqn__seed0"] == _curves(reference)["tiny__dqn__seed0"]


def test_torn_or_foreign_event_rows_are_dropped_on_resume(sc, tmp_path):
    from skyharvest.settings import TrainConfig
    from skyharvest.scenario import load_scenario

    scenario, cfg = load_scenario(sc), TrainConfig.from_dict(FAST)
    out = tmp_path / "run"
    train_module.train(scenario, "dqn", 0, 4, cfg, out=out, stop_after=2)
    ev = out / "events.jsonl"
    ev.write_bytes(ev.read_bytes() + b'{"real_episodes": 3, "sco\n\xff\xfe binary\n')
    res = train_module.train(scenario, "dqn", 0, 4, cfg, out=out, resume=True)
    rows = [json.loads(line) for line in ev.read_text().splitlines()]
    assert [r["real_episodes"] for r in rows] == [1, 2, 3, 4]
    assert [r["score"] for r in rows] == [c["score"] for c in res.curve]


def test_prepared_runs_scheduled_by_the_caller_equal_the_sweeps(sc, reference, tmp_path):
    """prepare_sweep + run_one (a caller's own pool, as the generalization benchmark does) writes the runs
    the sweep writes; prepared again, a finished sweep has nothing to do, and other settings are refused."""
    from skyharvest.experiments.sweep import prepare_sweep, run_one

    out = tmp_path / "sw"
    todo, cfg, counts = prepare_sweep([sc], ["dqn"], 2, 3, out, config=FAST)
    assert [r.seed for r in todo] == [0, 1] and counts == {"total": 2, "skipped": 0, "ok": 0, "error": 0}
    assert [run_one(r, str(out), cfg)["status"] for r in todo] == ["ok", "ok"]
    assert _curves(out) == _curves(reference)
    todo, _, counts = prepare_sweep([sc], ["dqn"], 2, 3, out, config=FAST)
    assert todo == [] and counts["skipped"] == 2
    with pytest.raises(SkyharvestError):
        prepare_sweep([sc], ["dqn"], 3, 3, out, config=FAST)
