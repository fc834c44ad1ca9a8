"""Whole training runs on the tiny scenario: learning, scoring, stored transitions, determinism, resume."""

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from skyharvest.settings import TrainConfig
from skyharvest.agents import registry
from skyharvest.agents.train import RunContext, StandardDQN, train

METHODS = [s.name for s in registry.specs() if not s.fleet]  # one-UAV methods (fleets: test_fleet_train.py)
from skyharvest.planner import optimal_plan
from skyharvest.scenario import load_scenario

import reference as ref
from conftest import write_tiny
from waiting import rows, wait_for

SMALL = {"dqn": {"hidden": [32, 32], "learning_starts": 32, "batch_size": 32, "updates_per_step": 2},
         "map_dqn": {"hidden": [32, 32], "local_size": 3, "global_scaling": 1, "conv_layers": 1, "conv_kernels": 4,
                     "learning_starts": 16, "batch_size": 16},
         "model": {"sim_episodes": 20, "sim_parallel": 8, "sim_max_episodes": 64},
         "learning": {"max_iter": 100, "warm_iter": 30, "grid_step": 10.0}}


def cfg(extra=None) -> TrainConfig:
    d = json.loads(json.dumps(SMALL))
    for k, v in (extra or {}).items():
        d.setdefault(k, {}).update(v) if isinstance(v, dict) else d.__setitem__(k, v)
    return TrainConfig.from_dict(d)


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory):
    return write_tiny(tmp_path_factory.mktemp("sc"), battery=6.0)


@pytest.fixture(scope="module")
def tiny6(tiny_file):
    return load_scenario(tiny_file)


def _curve(res):
    """What a run scored after each episode and what the episode flew (``flown_*``)."""
    return [(c["score"], c["expected_data"], tuple(c["actions"]), tuple(c["flown_actions"]), c["flown_score"])
            for c in res.curve]


@pytest.mark.parametrize("method", METHODS)
def test_evaluation_is_the_true_value_of_the_flown_actions(tiny6, method):
    res = train(tiny6, method, 0, 3, cfg())
    assert res.optimum == pytest.approx(ref.trajectory_value(tiny6, optimal_plan(tiny6.world()).actions), rel=1e-9)
    for c in res.curve:
        # the stored actions are as executed (flying them again is never overridden: the reference asserts
        # it), and their value is recomputed from docs/model.md alone, not by planner.fly
        assert c["expected_data"] == pytest.approx(ref.trajectory_value(tiny6, c["actions"]), rel=1e-9)
        assert c["score"] == pytest.approx(c["expected_data"] / res.optimum, rel=1e-12)
        assert 0.0 <= c["score"] <= 1.0 + 1e-12
        # the flight the episode flew, valued the same way
        assert c["flown_expected_data"] == pytest.approx(ref.trajectory_value(tiny6, c["flown_actions"]), rel=1e-9)
        assert c["flown_score"] == pytest.approx(c["flown_expected_data"] / res.optimum, rel=1e-12)
    if method.startswith("model-aided"):
        assert res.localization_error_m is not None and len(res.localization_error_m) == int((~tiny6.known).sum())


def test_standard_dqn_learns_on_the_tiny_scenario(tiny6):
    res = train(tiny6, "dqn", 0, 60, cfg())
    scores = [c["score"] for c in res.curve]
    assert np.mean(scores[-10:]) > np.mean(scores[:10]) + 0.1
    assert scores[-1] >= 0.9


def test_model_aided_methods_reach_the_optimum_quickly(tiny6):
    dp = train(tiny6, "model-aided-dp", 0, 3, cfg())
    assert dp.curve[-1]["score"] >= 0.95
    # the adaptive schedule trains until the greedy flight is near the learned optimum: near-optimal at once
    ma = train(tiny6, "model-aided", 0, 3, cfg({"model": {"sim_schedule": "adaptive", "sim_max_episodes": 2400}}))
    assert min(c["score"] for c in ma.curve) >= 0.95
    # the paper's fixed I = 150: the untrained first flight is scored after its 150 simulated episodes
    fixed = train(tiny6, "model-aided", 0, 4, cfg({"model": {"sim_schedule": "fixed", "sim_episodes": 150}}))
    assert min(c["score"] for c in fixed.curve[1:]) >= 0.95


def test_overridden_steps_store_the_chosen_action_and_the_penalty(tiny6):
    ctx = RunContext(tiny6, 0, cfg())
    runner = StandardDQN(ctx)
    store = runner._store(runner.real_buffer)
    overridden = []

    def on_step(obs, a, r, next_obs, term, info):
        store(obs, a, r, next_obs, term, info)
        overridden.append((a, info["action"], info["overridden"], r, info["data"]))

    ctx.fly_real(lambda o: 0, on_step)  # hover until the controller forces the way to the end
    n = len(overridden)
    assert any(o[2] for o in overridden), "hovering to the end must be overridden at some step"
    stored = runner.real_buffer.state_dict()
    acts = np.asarray(stored["action"])[:n]
    rewards = np.asarray(stored["reward"])[:n]
    for k, (chosen, executed, over, r, data) in enumerate(overridden):
        assert acts[k] == chosen == 0
        if over:
            assert executed != chosen
            assert rewards[k] == pytest.approx(data - ctx.penalty)
        else:
            assert rewards[k] == pytest.approx(data)


@pytest.mark.parametrize("method", ["model-aided", "dqn", "map-dqn"])
def test_same_seed_same_curve(tiny6, method):
    a = train(tiny6, method, 3, 3, cfg())
    b = train(tiny6, method, 3, 3, cfg())
    assert _curve(a) == _curve(b)
    assert a.localization_error_m == b.localization_error_m
    c = train(tiny6, method, 4, 3, cfg())
    assert _curve(c) != _curve(a) or c.localization_error_m != a.localization_error_m


@pytest.mark.parametrize("method", METHODS)
def test_resume_equals_the_unbroken_run(tiny6, tmp_path, method):
    whole = train(tiny6, method, 1, 4, cfg(), out=tmp_path / "a")
    train(tiny6, method, 1, 4, cfg(), out=tmp_path / "b", stop_after=2)
    assert not (tmp_path / "b" / "result.json").exists()
    resumed = train(tiny6, method, 1, 4, cfg(), out=tmp_path / "b", resume=True)
    assert _curve(resumed) == _curve(whole)  # the flights after the resume fly as the unbroken run's did
    assert resumed.localization_error_m == whole.localization_error_m
    ra = json.loads((tmp_path / "a" / "result.json").read_text())
    rb = json.loads((tmp_path / "b" / "result.json").read_text())
    assert ra["curve"] == rb["curve"]


@pytest.mark.slow
def test_resume_after_sigkill_equals_the_unbroken_run(tiny_file, tiny6, tmp_path):
    from skyharvest.settings import settings_to_toml

    conf = tmp_path / "train.toml"
    conf.write_text(settings_to_toml(cfg()))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "skyharvest.cli", "train", tiny_file, "--method", "model-aided", "--seed", "2",
           "--real-episodes", "4", "--out", str(out), "--config", str(conf), "--json"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    ckpt = out / "checkpoint.pt"
    # Killed once episode 2 is logged: its checkpoint may or may not be written yet, episodes 3-4 are not.
    wait_for(lambda: rows(out / "events.jsonl") >= 2 and ckpt.exists(), proc, "episode 2 in events.jsonl")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert ckpt.exists() and not (out / "result.json").exists()
    done = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    resumed = json.loads(done.stdout)
    whole = train(tiny6, "model-aided", 2, 4, cfg())
    assert [c["score"] for c in resumed["curve"]] == [c["score"] for c in whole.curve]
    assert [c["actions"] for c in resumed["curve"]] == [c["actions"] for c in whole.curve]
    assert [c["flown_actions"] for c in resumed["curve"]] == [c["flown_actions"] for c in whole.curve]
    assert resumed["localization_error_m"] == whole.localization_error_m


def test_train_cli_json_contract(tiny_file, tmp_path, capsys):
    from skyharvest.settings import settings_to_toml
    from skyharvest.cli import main

    conf = tmp_path / "c.toml"
    conf.write_text(settings_to_toml(cfg()))
    out = tmp_path / "run"
    assert main(["train", tiny_file, "--method", "model-aided-dp", "--seed", "1", "--real-episodes", "2",
                 "--config", str(conf), "--out", str(out), "--json", "--quiet"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert {"method", "seed", "optimum", "real_episodes_to_95", "curve", "localization_error_m", "seconds"} <= set(d)
    assert d["method"] == "model-aided-dp" and d["seed"] == 1 and len(d["curve"]) == 2
    assert [c["real_episodes"] for c in d["curve"]] == [1, 2]
    assert all({"score", "expected_data", "actions", "flown_actions", "flown_expected_data", "flown_score"} <= set(c)
               for c in d["curve"])
    assert (out / "final.png").exists() and (out / "events.jsonl").exists()
    before = (out / "result.json").read_text()
    # an existing run directory is never overwritten without --resume
    assert main(["train", tiny_file, "--method", "model-aided-dp", "--real-episodes", "2", "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("skyharvest: error:") and len(err.splitlines()) == 1
    assert (out / "result.json").read_text() == before


@pytest.mark.parametrize("argv, text", [
    (["--real-episodes", "0"], "real-episodes"),
    (["--real-episodes", "2", "--resume"], "--resume needs --out"),
])
def test_train_cli_bad_input(tiny_file, capsys, argv, text):
    from skyharvest.cli import main

    assert main(["train", tiny_file, "--method", "dqn", "--quiet", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and text in err
