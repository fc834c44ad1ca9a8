"""Run checkpoints hold data only, and every refusal on resume says why in one line and loses nothing.

The crafted files carry a ``__reduce__`` that would create a marker file: the marker must never appear.
"""

import collections
import io
import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from skyharvest.agents.checkpoint import (CHECKPOINT, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, from_data,
                                          read_checkpoint, to_data)
from skyharvest.settings import TrainConfig
from skyharvest.agents.train import train
from skyharvest.errors import SkyharvestError
from skyharvest.scenario import load_scenario

from conftest import write_tiny

SMALL = {"dqn": {"hidden": [16], "learning_starts": 16, "batch_size": 16, "updates_per_step": 1},
         "model": {"sim_episodes": 8, "sim_parallel": 4},
         "learning": {"max_iter": 40, "warm_iter": 10, "grid_step": 15.0}}
CFG = TrainConfig.from_dict(SMALL)


@pytest.fixture(scope="module")
def sc(tmp_path_factory):
    return load_scenario(write_tiny(tmp_path_factory.mktemp("sc")))


class Evil:
    """Unpickling this runs code: it would create the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _crafted(kind: str, marker: Path) -> bytes:
    evil = Evil(marker)
    if kind == "raw-pickle":
        return pickle.dumps(evil)
    buf = io.BytesIO()
    if kind == "torch-archive":
        torch.save(evil, buf)
    else:  # a plausible checkpoint with the payload hidden in the runner state
        torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "method": "dqn", "seed": 0,
                    "runner": {"agent": evil}, "done": 1}, buf)
    return buf.getvalue()


def _snapshot(out: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()}


def _one_line(exc) -> str:
    msg = str(exc.value)
    assert "\n" not in msg, msg
    return msg


@pytest.fixture(scope="module")
def partial_run(sc, tmp_path_factory):
    """A dqn run of 3 real episodes stopped after 2 (checkpoint and events of 2 episodes)."""
    out = tmp_path_factory.mktemp("partial") / "run"
    train(sc, "dqn", 0, 3, CFG, out=out, stop_after=2)
    return out


# ---- data only ------------------------------------------------------------------------------------------
def test_data_round_trip_keeps_dtypes_big_ints_and_containers():
    rng = np.random.default_rng(2**70 + 3)
    state = {"f32": np.arange(3, dtype=np.float32), "f64": np.linspace(0, 1, 4), "i64": np.arange(5),
             "b": np.array([True, False]), "empty": np.zeros((0, 2)), "scalar": np.float64(1.5), "i": np.int64(7),
             "rng": rng.bit_generator.state, "tup": (1, "a", None), "od": collections.OrderedDict(w=torch.ones(2)),
             "nested": [{"x": np.eye(2)}]}
    buf = io.BytesIO()
    torch.save(to_data(state), buf)
    buf.seek(0)
    back = from_data(torch.load(buf, weights_only=True))
    for k in ("f32", "f64", "i64", "b", "empty"):
        assert isinstance(back[k], np.ndarray) and back[k].dtype == state[k].dtype
        np.testing.assert_array_equal(back[k], state[k])
    assert back["scalar"] == 1.5 and type(back["scalar"]) is float and back["i"] == 7 and type(back["i"]) is int
    assert back["rng"] == state["rng"] and back["rng"]["state"]["state"] > 2**64  # 128-bit ints survive
    other = np.random.default_rng()
    other.bit_generator.state = back["rng"]
    assert other.random() == rng.random()
    assert back["tup"] == (1, "a", None) and isinstance(back["od"], collections.OrderedDict)
    np.testing.assert_array_equal(back["nested"][0]["x"], np.eye(2))
    with pytest.raises(TypeError, match="object"):
        to_data({"x": np.array(["a", None], dtype=object)})
    with pytest.raises(TypeError, match="Path"):
        to_data({"x": Path("/")})


@pytest.mark.parametrize("method", ["model-aided", "model-aided-dp", "map-dqn"])
def test_every_method_checkpoints_data_only(sc, tmp_path, method):
    out = tmp_path / "run"
    train(sc, method, 1, 2, CFG, out=out, stop_after=1)
    raw = torch.load(out / CHECKPOINT, weights_only=True)  # would raise on any pickled object
    assert raw["format"] == CHECKPOINT_FORMAT and raw["version"] == CHECKPOINT_VERSION == 2

    def leaves(x):
        if isinstance(x, dict):
            for v in x.values():
                yield from leaves(v)
        elif isinstance(x, (list, tuple)):
            for v in x:
                yield from leaves(v)
        else:
            yield x

    kinds = {type(v) for v in leaves(raw)}
    assert kinds <= {str, int, float, bool, type(None), torch.Tensor}, kinds
    state = read_checkpoint(out / CHECKPOINT)
    assert isinstance(state["env_rng"]["state"]["state"], int) and state["done"] == 1


# ---- files that are not what we wrote -------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["raw-pickle", "torch-archive", "hidden-in-state"])
def test_crafted_checkpoint_never_runs(sc, tmp_path, kind, capsys):
    from skyharvest.cli import main

    marker = tmp_path / "pwned"
    out = tmp_path / "run"
    out.mkdir()
    (out / CHECKPOINT).write_bytes(_crafted(kind, marker))
    before = _snapshot(out)
    with pytest.raises(SkyharvestError) as exc:
        train(sc, "dqn", 0, 3, CFG, out=out, resume=True)
    assert "refused" in _one_line(exc) and "nothing in it was run" in str(exc.value)
    assert not marker.exists()
    assert _snapshot(out) == before  # the file is kept for inspection, nothing else written
    assert main(["train", sc.source, "--method", "dqn", "--real-episodes", "3", "--out", str(out), "--resume",
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("skyharvest: error:") and len(err.splitlines()) == 1 and "refused" in err
    assert not marker.exists() and _snapshot(out) == before


def test_old_format_checkpoint_is_refused_by_version(sc, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    # what version 1 wrote: numpy objects pickled next to the state (here with a code payload, too)
    torch.save({"version": 1, "method": "dqn", "seed": 0, "runner": {"buf": np.zeros(3)},
                "env_rng": np.random.default_rng(0).bit_generator.state, "x": Evil(tmp_path / "pwned")},
               out / CHECKPOINT)
    with pytest.raises(SkyharvestError) as exc:
        train(sc, "dqn", 0, 3, CFG, out=out, resume=True)
    assert "version 1, from an older skyharvest" in _one_line(exc)
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize("payload, text", [
    ({"format": CHECKPOINT_FORMAT, "version": 3}, "checkpoint version 3 (this skyharvest reads version 2)"),
    ({"format": "something-else", "version": 2}, "not a skyharvest run checkpoint"),
    ([1, 2, 3], "not a skyharvest run checkpoint"),
])
def test_foreign_data_files_are_refused(sc, tmp_path, payload, text):
    out = tmp_path / "run"
    out.mkdir()
    torch.save(payload, out / CHECKPOINT)
    with pytest.raises(SkyharvestError) as exc:
        train(sc, "dqn", 0, 3, CFG, out=out, resume=True)
    assert text in _one_line(exc)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_unreadable_checkpoint_is_refused_and_kept(sc, partial_run, tmp_path, damage):
    out = tmp_path / "run"
    out.mkdir()
    good = (partial_run / CHECKPOINT).read_bytes()
    data = {"garbage": os.urandom(4096), "truncated": good[: len(good) // 2], "empty": b""}[damage]
    (out / CHECKPOINT).write_bytes(data)
    with pytest.raises(SkyharvestError) as exc:
        train(sc, "dqn", 0, 3, CFG, out=out, resume=True)
    assert "refused, not a data-only checkpoint" in _one_line(exc)
    assert (out / CHECKPOINT).read_bytes() == data


def test_checkpoint_of_ours_with_a_broken_state_is_refused(sc, partial_run, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    raw = torch.load(partial_run / CHECKPOINT, weights_only=True)
    del raw["runner"]["real_buffer"]
    torch.save(raw, out / CHECKPOINT)
    with pytest.raises(SkyharvestError) as exc:
        train(sc, "dqn", 0, 3, CFG, out=out, resume=True)
    assert _one_line(exc) == f"{out / CHECKPOINT}: runner: missing field 'real_buffer'"


# ---- compatibility checks on resume ---------------------------------------------------------------------
@pytest.mark.parametrize("change, text", [
    ({"method": "map-dqn"}, "another method"),
    ({"seed": 1}, "another seed"),
    ({"scenario": "other"}, "another scenario"),
    ({"cfg": {"dqn": {"lr": 5e-4}}}, "another config"),
    ({"total": 1}, "already has 2 real episodes (> 1)"),
], ids=["method", "seed", "scenario", "config", "done>total"])
def test_resume_refuses_another_run_and_loses_nothing(sc, partial_run, tmp_path, change, text):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(partial_run, out)
    before = _snapshot(out)
    scenario = load_scenario(write_tiny(tmp_path, battery=5.0)) if "scenario" in change else sc
    cfg = CFG
    if "cfg" in change:
        d = json.loads(json.dumps(SMALL))
        d["dqn"].update(change["cfg"]["dqn"])
        cfg = TrainConfig.from_dict(d)
    with pytest.raises(SkyharvestError) as exc:
        train(scenario, change.get("method", "dqn"), change.get("seed", 0), change.get("total", 3), cfg, out=out,
              resume=True)
    assert text in _one_line(exc)
    assert _snapshot(out) == before


def test_resume_without_a_checkpoint_starts_the_run(sc, tmp_path):
    whole = train(sc, "dqn", 0, 3, CFG)
    res = train(sc, "dqn", 0, 3, CFG, out=tmp_path / "new", resume=True)
    assert [c["actions"] for c in res.curve] == [c["actions"] for c in whole.curve]
    assert (tmp_path / "new" / CHECKPOINT).exists() and (tmp_path / "new" / "result.json").exists()


def test_resume_of_a_finished_run_rewrites_nothing(sc, tmp_path):
    out = tmp_path / "run"
    first = train(sc, "model-aided-dp", 0, 2, CFG, out=out)
    before = _snapshot(out)
    saved = json.loads(before["result.json"])
    assert saved["estimated_positions"] == first.estimated_positions  # what the report's Fig. 2 draws
    assert np.array_equal(np.array(saved["estimated_positions"])[sc.known], sc.nodes_xy[sc.known])
    again = train(sc, "model-aided-dp", 0, 2, CFG, out=out, resume=True)
    assert again.curve == first.curve and 0 < again.seconds <= first.seconds  # the run's time, not this call's
    assert _snapshot(out) == before
    # killed between the last checkpoint and result.json: resume writes the missing result only
    (out / "result.json").unlink()
    train(sc, "model-aided-dp", 0, 2, CFG, out=out, resume=True)
    assert json.loads((out / "result.json").read_text())["curve"] == json.loads(before["result.json"])["curve"]
    assert {k: v for k, v in _snapshot(out).items() if k != "result.json"} == \
        {k: v for k, v in before.items() if k != "result.json"}


# ---- the other files the tool reads back ---------------------------------------------------------------
def test_a_measurement_log_with_pickled_objects_never_runs(sc, tmp_path):
    from skyharvest.errors import LearningError
    from skyharvest.learn.log import MeasurementLog

    marker = tmp_path / "pwned"
    path = tmp_path / "log.npz"
    good = MeasurementLog.for_scenario(sc).state_dict()
    np.savez(path, **{**good, "gain_db": np.array([Evil(marker)], dtype=object)})
    with pytest.raises(LearningError) as exc:
        MeasurementLog.load(path)
    msg = _one_line(exc)
    assert str(path) in msg and "gain_db" in msg and not marker.exists()  # refused naming the field, never run


@pytest.mark.parametrize("name, reader", [("config.toml", "config"), ("city.json", "city"),
                                          ("scenario.toml", "scenario")])
def test_other_inputs_refuse_binary_garbage_in_one_line(tmp_path, name, reader):
    from skyharvest.settings import load_settings
    from skyharvest.city import load_city
    from skyharvest.scenario import load_scenario as load

    path = tmp_path / name
    path.write_bytes(pickle.dumps(Evil(tmp_path / "pwned")) + b"\xff\xfe")
    with pytest.raises(SkyharvestError) as exc:
        {"config": load_settings, "city": load_city, "scenario": load}[reader](path)
    _one_line(exc)
    assert not (tmp_path / "pwned").exists()


def test_training_settings_errors_name_their_file_and_section():
    from skyharvest.settings import parse_settings

    for section in ("dqn", "model"):
        with pytest.raises(SkyharvestError) as exc:
            parse_settings({section: {"nope": 1}}, where="config run.toml")
        assert _one_line(exc).startswith(f"config run.toml: {section}.nope: unknown key")


# ---- crafted values: the whole state is checked before any of it is restored -----------------------------
def test_a_refused_state_restores_nothing(sc, partial_run, tmp_path):
    """The last field checked is wrong: the runner still holds its fresh state (nothing restored first)."""
    from skyharvest.agents.checkpoint import load_checkpoint
    from skyharvest.agents.context import RunContext
    from skyharvest.agents.registry import make_method
    from skyharvest.agents.train import RunResult

    state = read_checkpoint(partial_run / CHECKPOINT)
    state["estimated_positions"] = [[1.0, 2.0]]  # a dqn run estimates nothing
    path = tmp_path / CHECKPOINT
    torch.save(to_data(state), path)
    ctx = RunContext(sc, 0, CFG)
    runner = make_method("dqn", ctx)
    fresh = {k: v.clone() for k, v in runner.agent.q.state_dict().items()}
    result = RunResult("dqn", 0, ctx.optimum)
    with pytest.raises(SkyharvestError) as exc:
        load_checkpoint(path, runner, ctx, result, "dqn", 0, 3, CFG)
    assert _one_line(exc) == f"{path}: estimated_positions: a list, but the method estimates nothing"
    assert all(torch.equal(v, fresh[k]) for k, v in runner.agent.q.state_dict().items())
    assert len(runner.real_buffer) == 0 and runner.t == 0 and result.curve == []


@pytest.mark.parametrize("field, value, text", [
    ("t", 3, "runner.t: value 3 outside 2..2"),  # a baseline ticks once per real episode
    ("t", 2.0, "runner.t: 2.0 is not an integer"),
    ("done", -1, "done: value -1 outside 1..3"),
])
def test_counters_of_a_baseline_must_match_its_episodes(sc, partial_run, tmp_path, field, value, text):
    state = read_checkpoint(partial_run / CHECKPOINT)
    (state["runner"] if field == "t" else state)[field] = value
    out = tmp_path / "run"
    out.mkdir()
    torch.save(to_data(state), out / CHECKPOINT)
    with pytest.raises(SkyharvestError) as exc:
        train(sc, "dqn", 0, 3, CFG, out=out, resume=True)
    assert _one_line(exc) == f"{out / CHECKPOINT}: {text}"
