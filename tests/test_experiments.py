"""Sweeps (skip finished, isolate failures, survive SIGKILL), reports, and the training CLI's contract."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from skyharvest.cli import main
from skyharvest.experiments.report import load_runs, make_report, summary_frame
from skyharvest.experiments.sweep import parse_real_episodes, sweep
from skyharvest.errors import SkyharvestError

from conftest import write_tiny
from waiting import rows, wait_for

FAST = {"dqn": {"hidden": [16], "learning_starts": 16, "updates_per_step": 1, "batch_size": 16}}




def test_parse_real_episodes():
    assert parse_real_episodes("20", ["dqn", "model-aided"]) == {"dqn": 20, "model-aided": 20}
    assert parse_real_episodes("5,dqn=30", ["dqn", "map-dqn"]) == {"dqn": 30, "map-dqn": 5}
    for bad in ("x", "0", "dqn=3", "foo=3,4"):
        with pytest.raises(SkyharvestError):
            parse_real_episodes(bad, ["dqn", "map-dqn"] if bad != "dqn=3" else ["dqn", "map-dqn"])
    # a mapping, as reproduce passes its plan: no text round trip, the same checks
    assert parse_real_episodes({"dqn": 30, "map-dqn": 5}, ["dqn", "map-dqn"]) == {"dqn": 30, "map-dqn": 5}
    for bad in ({"dqn": 3}, {"dqn": 3, "map-dqn": 0}, {"dqn": 3, "map-dqn": 2.5}, {"dqn": 3, "map-dqn": True},
                {"dqn": 3, "map-dqn": 4, "foo": 1}):
        with pytest.raises(SkyharvestError, match="^`real_episodes`: "):
            parse_real_episodes(bad, ["dqn", "map-dqn"])


def test_sweep_skips_finished_and_redoes_missing(tmp_path):
    sc = write_tiny(tmp_path)
    out = tmp_path / "sw"
    c = sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)
    assert c == {"total": 2, "skipped": 0, "ok": 2, "error": 0}
    files = sorted((out / "runs").glob("*.json"))
    assert [f.name for f in files] == ["tiny__dqn__seed0.json", "tiny__dqn__seed1.json"]
    before = files[0].read_text()
    files[1].unlink()
    c = sweep([sc], ["dqn"], 2, 3, out, config=FAST, progress=False)
    assert c == {"total": 2, "skipped": 1, "ok": 1, "error": 0}
    assert files[0].read_text() == before  # a finished run is never redone
    with pytest.raises(SkyharvestError, match="other settings"):
        sweep([sc], ["dqn"], 3, 3, out, config=FAST, progress=False)


def test_same_seed_same_run_in_a_sweep(tmp_path):
    sc = write_tiny(tmp_path)
    sweep([sc], ["dqn"], 1, 3, tmp_path / "a", config=FAST, progress=False)
    sweep([sc], ["dqn"], 1, 3, tmp_path / "b", config=FAST, progress=False)
    a = json.loads((tmp_path / "a/runs/tiny__dqn__seed0.json").read_text())
    b = json.loads((tmp_path / "b/runs/tiny__dqn__seed0.json").read_text())
    assert a["curve"] == b["curve"]


def test_failing_run_is_isolated_and_recorded(tmp_path, monkeypatch):
    from skyharvest.learn.learner import WorldLearner

    def broken_update(self, log):
        raise RuntimeError("planted failure in the learner")

    good = write_tiny(tmp_path, "good.toml")
    broken = tmp_path / "sw"
    # A learner that fails: the model-aided run raises inside train (in this process: one job), the DQN run,
    # which learns no world, is unaffected. (Bad settings are refused before any run: tests/test_settings.py.)
    monkeypatch.setattr(WorldLearner, "update", broken_update)
    c = sweep([good], ["dqn", "model-aided-dp"], 1, 2, broken, config=FAST, progress=False)
    errs = sorted((broken / "runs").glob("*.error.json"))
    oks = sorted(p for p in (broken / "runs").glob("*.json") if not p.name.endswith(".error.json"))
    assert c["error"] == 1 and c["ok"] == 1 and len(errs) == 1 and len(oks) == 1
    rec = json.loads(errs[0].read_text())
    assert rec["method"] == "model-aided-dp" and rec["error"] and "Traceback" in rec["traceback"]


@pytest.mark.slow
def test_sweep_survives_sigkill(tmp_path):
    from skyharvest.settings import TrainConfig
    from skyharvest.agents.train import train
    from skyharvest.scenario import load_scenario

    sc = write_tiny(tmp_path)
    out = tmp_path / "sw"
    cfg = tmp_path / "fast.toml"
    cfg.write_text('[dqn]\nhidden = [16]\nlearning_starts = 16\nupdates_per_step = 1\nbatch_size = 16\n')
    cmd = [sys.executable, "-m", "skyharvest.cli", "sweep", sc, "--methods", "dqn", "--seeds", "3",
           "--real-episodes", "30", "--out", str(out), "--config", str(cfg), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)

    def finished():
        return sorted(p.name for p in (out / "runs").glob("*.json") if not p.name.endswith(".error.json"))

    def in_flight():  # a run with no summary yet that has checkpointed 3 episodes
        done = {n[: -len(".json")] for n in finished()}
        return [w for w in (out / "work").glob("*") if w.name not in done and rows(w / "events.jsonl") >= 3
                and (w / "checkpoint.pt").exists()]

    wait_for(lambda: len(finished()) >= 1 and in_flight(), proc, "one finished run and one run in flight")
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = {n: (out / "runs" / n).read_text() for n in finished()}
    assert 1 <= len(done_before) < 3 and not list((out / "runs").glob("*.error.json"))
    interrupted = in_flight()[0].name
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    after = {n: (out / "runs" / n).read_text() for n in finished()}
    assert sorted(after) == [f"tiny__dqn__seed{s}.json" for s in range(3)]  # nothing lost, nothing doubled
    for name, text in done_before.items():
        assert after[name] == text
    ev = [json.loads(line)["real_episodes"] for line in (out / "work" / interrupted / "events.jsonl").read_text().splitlines()]
    assert ev == list(range(1, 31))  # the interrupted run's log: every episode once
    # The interrupted runs resumed from their checkpoints to the same result as unbroken runs.
    conf = TrainConfig.from_dict({"dqn": {"hidden": [16], "learning_starts": 16, "updates_per_step": 1,
                                          "batch_size": 16}})
    scenario = load_scenario(sc)
    for s in range(3):
        a = json.loads(after[f"tiny__dqn__seed{s}.json"])
        assert a["curve"] == train(scenario, "dqn", s, 30, conf).to_json()["curve"]


def test_report_on_synthetic_sweep(tmp_path):
    runs = tmp_path / "sw" / "runs"
    runs.mkdir(parents=True)
    for method, base in (("dqn", 0.3), ("model-aided", 0.9)):
        for seed in range(3):
            curve = [{"real_episodes": e, "score": min(1.0, base + 0.02 * e * (seed + 1)),
                      "expected_data": 100 * min(1.0, base + 0.02 * e * (seed + 1)), "actions": [],
                      "localization_error_m": [3.0 / e, 5.0 / e] if method == "model-aided" else None}
                     for e in range(1, 11)]
            scores = [c["score"] for c in curve]
            from skyharvest.agents.evaluate import real_episodes_to
            (runs / f"paper__{method}__seed{seed}.json").write_text(json.dumps({
                "status": "ok", "run_id": f"paper__{method}__seed{seed}", "scenario_arg": "paper",
                "method": method, "seed": seed, "optimum": 100.0, "curve": curve,
                "real_episodes_to_95": real_episodes_to(scores), "localization_error_m": curve[-1]["localization_error_m"],
                "estimated_positions": None, "seconds": 1.0}))
    written = make_report(tmp_path / "sw")
    for key in ("fig1_paper", "localization_paper"):
        data = Path(written[key]).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    s = summary_frame(load_runs(tmp_path / "sw"))
    assert list(s["method"]) == ["model-aided", "dqn"]
    ma = s[s["method"] == "model-aided"].iloc[0]
    assert ma["runs"] == 3 and ma["reached_95"] == 3 and ma["to95_median"] == 2  # seed 1: 0.9 + 0.04e
    dq = s[s["method"] == "dqn"].iloc[0]
    assert dq["reached_95"] == 0 and dq["to95_median"] == float("inf")  # best seed tops out at 0.9
    md = Path(written["summary_md"]).read_text()
    table = md.split("\n\n")[0]
    assert table.count("\n") == 3 and "standard DQN" in table and "model-aided DQN" in table  # header, rule, 2 rows
    assert "### What the real flights collected" in md
    csv = Path(written["summary_csv"]).read_text().splitlines()
    assert len(csv) == 3 and csv[0].startswith("scenario,method,runs")


def test_report_errors(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "not a sweep directory" in capsys.readouterr().err
    (tmp_path / "runs").mkdir()
    assert main(["report", str(tmp_path)]) == 2
    assert "no finished runs" in capsys.readouterr().err


def test_reproduce_runs_the_published_plan(monkeypatch, tmp_path):
    """`reproduce` sweeps exactly the plan of the published study (README's table and the manifest in
    benchmarks/results/reproduce/, written out here: the paper scenario, five methods, seeds 0..9, 300 real
    episodes for the baselines, 20 for the model-aided methods); --quick takes 3 seeds (its help text), and both
    plans give the two model-aided methods the same budget (they are compared episode for episode)."""
    # catches: reproduce.py FULL `"seeds": 10` -> 11, FULL `"model-aided": 20` -> 21, QUICK `"model-aided-dp": 5` -> 6
    import skyharvest.experiments.reproduce as rep

    calls = []
    monkeypatch.setattr(rep, "sweep", lambda scenarios, methods, seeds, episodes, out, **kw: calls.append(
        (scenarios, list(methods), seeds, episodes)) or {"total": 0, "skipped": 0, "ok": 0, "error": 0})
    monkeypatch.setattr(rep, "make_report", lambda out: {})
    rep.reproduce(tmp_path / "full", progress=False)
    rep.reproduce(tmp_path / "quick", quick=True, progress=False)
    published = {"map-dqn": 300, "dqn": 300, "dqn-raw": 300, "model-aided": 20, "model-aided-dp": 20}
    (scenarios, methods, seeds, episodes), quick = calls
    assert (scenarios, methods, seeds, episodes) == (["paper"], list(published), 10, published)
    assert quick[2] == 3 and quick[1] == methods
    for plan in (episodes, quick[3]):
        assert plan["model-aided"] == plan["model-aided-dp"]


def test_one_real_episode_is_the_smallest_budget_in_every_form():
    """1 real episode is a valid budget whether given as text, as METHOD=N or in a mapping; 0 is not."""
    # catches: sweep.py (the mapping's check) `if n < 1:` -> `n < 2`
    methods = ["dqn", "map-dqn"]
    for given in ("1", "dqn=1,map-dqn=1", {"dqn": 1, "map-dqn": 1}):
        assert parse_real_episodes(given, methods) == {"dqn": 1, "map-dqn": 1}
    for given in ("0", "dqn=0,map-dqn=1", {"dqn": 0, "map-dqn": 1}):
        with pytest.raises(SkyharvestError, match=r"^`real_episodes`: must be >= 1 \(got 0\)$"):
            parse_real_episodes(given, methods)
