"""Run tracking: the structured log matches the result after a resume; TensorBoard scalars; Ray backend."""

import json

import pandas as pd
import pytest

from skyharvest.settings import TrainConfig
from skyharvest.agents.train import train
from skyharvest.experiments.sweep import sweep
from skyharvest.scenario import load_scenario

from conftest import write_tiny

FAST = {"dqn": {"hidden": [16], "learning_starts": 16, "updates_per_step": 1, "batch_size": 16}}


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory):
    return write_tiny(tmp_path_factory.mktemp("sc"))


def test_events_log_matches_the_curve_after_resume(tiny_file, tmp_path):
    sc = load_scenario(tiny_file)
    cfg = TrainConfig.from_dict(FAST)
    train(sc, "dqn", 0, 5, cfg, out=tmp_path / "r", stop_after=3)
    res = train(sc, "dqn", 0, 5, cfg, out=tmp_path / "r", resume=True)
    ev = pd.read_json(tmp_path / "r" / "events.jsonl", lines=True)
    assert list(ev["real_episodes"]) == [1, 2, 3, 4, 5]  # no duplicate, none lost
    assert list(ev["score"]) == pytest.approx([c["score"] for c in res.curve], rel=1e-12)
    # what each episode flew, not the greedy flight after it (the dqn's epsilon-greedy flights differ from it)
    assert list(ev["flown_score"]) == pytest.approx([c["flown_score"] for c in res.curve], rel=1e-12)
    assert list(ev["flown_score"]) != list(ev["score"])
    assert ev["seconds"].notna().all() and (ev["seconds"].diff().dropna() >= 0).all()
    assert set(ev["method"]) == {"dqn"}


def test_tensorboard_scalars(tiny_file, tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    sc = load_scenario(tiny_file)
    res = train(sc, "dqn", 0, 4, TrainConfig.from_dict(FAST), out=tmp_path / "r", tensorboard=True)
    acc = EventAccumulator(str(tmp_path / "r" / "tb"))
    acc.Reload()
    scores = acc.Scalars("score")
    assert [s.step for s in scores] == [1, 2, 3, 4]
    assert [s.value for s in scores] == pytest.approx([c["score"] for c in res.curve], rel=1e-6)
    flown = acc.Scalars("flown_score")
    assert [s.step for s in flown] == [1, 2, 3, 4]
    assert [s.value for s in flown] == pytest.approx([c["flown_score"] for c in res.curve], rel=1e-6)


@pytest.mark.ray
def test_ray_backend_matches_the_local_one(tiny_file, tmp_path):
    pytest.importorskip("ray")
    c = sweep([tiny_file], ["dqn", "model-aided-dp"], 1, 2, tmp_path / "ray", backend="ray", jobs=1,
              config=FAST, progress=False)
    assert c == {"total": 2, "skipped": 0, "ok": 2, "error": 0}
    sweep([tiny_file], ["dqn", "model-aided-dp"], 1, 2, tmp_path / "local", config=FAST, progress=False)
    for run in ("tiny__dqn__seed0", "tiny__model-aided-dp__seed0"):
        a = json.loads((tmp_path / "ray" / "runs" / f"{run}.json").read_text())
        b = json.loads((tmp_path / "local" / "runs" / f"{run}.json").read_text())
        assert a["curve"] == b["curve"]


def test_a_first_episode_tracker_never_reads_the_old_log(tmp_path):
    """Before episode 1 there is nothing to keep: the tracker starts an empty log without reading events.jsonl,
    so one it could not read (a FIFO left in the folder) does not stop the run, and the first episode's write
    replaces it with the one row."""
    # catches: tracking.py `if first_episode <= 1 or ...: return []` -> `first_episode < 1` (the FIFO read and
    # refused: "unreadable run log")
    import os

    from skyharvest.agents.tracking import EVENTS, RunTracker

    os.mkfifo(tmp_path / EVENTS)
    tracker = RunTracker(tmp_path, "dqn", 3, first_episode=1, curve=[])
    assert tracker.rows == []
    tracker.episode({"real_episodes": 1, "score": 0.5, "expected_data": 2.0, "actions": [1, 0, 2],
                     "flown_actions": [0, 1], "flown_expected_data": 1.0, "flown_score": 0.25}, 1.25)
    assert [json.loads(line) for line in (tmp_path / EVENTS).read_text().splitlines()] == [
        {"method": "dqn", "seed": 3, "real_episodes": 1, "score": 0.5, "expected_data": 2.0, "steps": 3,
         "flown_score": 0.25, "localization_error_m": None, "seconds": 1.25}]
