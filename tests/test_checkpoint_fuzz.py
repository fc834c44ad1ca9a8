"""Crafted values in data-only run checkpoints: `train --resume` refuses each in one line naming the file
(and, for the listed cases, the field), leaving the run directory as it was, or resumes exactly as from the
genuine checkpoint; never a traceback.

One genuine checkpoint per method (a tiny model-aided run, and a model-aided planning run for its stored
plan), stopped after real episode 1 of 2; every case edits its state and saves it with ``torch.save``.
"""

import copy
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from skyharvest import limits
from skyharvest.agents.checkpoint import CHECKPOINT, from_data, to_data
from skyharvest.agents.train import train
from skyharvest.cli import main
from skyharvest.settings import load_settings

from conftest import write_tiny

SETTINGS = """\
[dqn]
hidden = [16]
learning_starts = 16
batch_size = 16
updates_per_step = 1
[model]
sim_schedule = "fixed"
sim_episodes = 4
sim_parallel = 4
plan_samples = 1
[learning]
max_iter = 40
warm_iter = 10
grid_step = 15.0
"""
METHODS = ("model-aided", "model-aided-dp")


class Base:
    def __init__(self, root: Path):
        self.root = root
        self.scenario = write_tiny(root)
        self.settings = root / "settings.toml"
        self.settings.write_text(SETTINGS)
        cfg = load_settings(self.settings)
        self.runs = {}
        for m in METHODS:
            self.runs[m] = root / m
            train(self.scenario, m, 0, 2, cfg, out=self.runs[m], stop_after=1)
        self._genuine = {}

    def state(self, method: str) -> dict:
        return from_data(torch.load(self.runs[method] / CHECKPOINT, weights_only=True))

    def resume(self, method: str, out: Path, capsys) -> tuple[int, str]:
        capsys.readouterr()
        rc = main(["train", str(self.scenario), "--method", method, "--real-episodes", "2", "--out", str(out),
                   "--resume", "--quiet", "--config", str(self.settings)])
        return rc, capsys.readouterr().err

    def genuine(self, method: str, tmp_path: Path, capsys) -> dict:
        """The result of resuming the unmodified checkpoint (computed once; that it equals an unbroken run is
        test_train's ``test_resume_equals_the_unbroken_run``)."""
        if method not in self._genuine:
            out = tmp_path / "genuine"
            shutil.copytree(self.runs[method], out)
            rc, err = self.resume(method, out, capsys)
            assert rc == 0, err
            self._genuine[method] = _result(out)
        return self._genuine[method]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return Base(tmp_path_factory.mktemp("ckpt"))


@pytest.fixture(autouse=True)
def _no_png(monkeypatch):
    """The run's final.png is not what is tested here, and drawing it would dominate the file's time."""
    import skyharvest.plotting

    monkeypatch.setattr(skyharvest.plotting, "save_figure", lambda *a, **k: None)
    monkeypatch.setattr("skyharvest.experiments.report.figure_trajectory", lambda run: None)


def _result(out: Path) -> dict:
    res = json.loads((out / "result.json").read_text())
    res.pop("seconds")
    return res


def _snapshot(out: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()}


def _crafted(base, method: str, state: dict, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(base.runs[method], out)
    torch.save(to_data(state), out / CHECKPOINT)
    return out


def _refused(rc: int, err: str, out: Path, before: dict, field: str | None = None) -> str:
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, err
    assert lines[0].startswith("skyharvest: error: ") and str(out / CHECKPOINT) in lines[0], lines[0]
    if field is not None:
        assert f": {field}" in lines[0], lines[0]
    assert _snapshot(out) == before  # nothing restored, nothing written: the run is as it was
    return lines[0]


def _nan_at(a, v=math.nan):
    a = np.array(a, dtype=np.float64 if a.dtype.kind in "iub" else a.dtype)
    with np.errstate(over="ignore"):  # 1e308 in float32 is inf: refused all the same
        a.reshape(-1)[0] = v
    return a


# ---- the cases of the issue, each refused naming its field ------------------------------------------
def _set(path: str, value):
    def edit(s):
        *head, last = _keys(path)
        node = s
        for k in head:
            node = node[k]
        node[last] = value(node[last]) if callable(value) else value
    return edit


def _keys(path: str) -> list:
    """``a.b[0].c``; after a ``|`` one key with dots (a module's ``net.0.weight``)."""
    path, _, tail = path.partition("|")
    out = []
    for part in path.replace("[", ".[").split("."):
        if part:
            out.append(int(part[1:-1]) if part.startswith("[") else (int(part) if part.isdigit() else part))
    return out + ([tail] if tail else [])


def _two_entry_curve(s):
    c = copy.deepcopy(s["curve"][0])
    c["real_episodes"] = 2
    s["curve"].append(c)


def _finished_empty(s):
    s["done"], s["curve"] = 2, []


def _deep(n: int) -> list:
    x: list = []
    for _ in range(n):
        x = [x]
    return x


def _finished_short(s):
    s["done"] = 2


def _drop(path: str):
    def edit(s):
        *head, last = _keys(path)
        node = s
        for k in head:
            node = node[k]
        del node[last]
    return edit


def _flown_is_the_scored_flight(s):
    """A valid safe flight in flown_actions (the greedy one), its recorded value left: not what it collects."""
    s["curve"][0]["flown_actions"] = list(s["curve"][0]["actions"])


CASES = [
    ("model-aided", "runner.t", _set("runner.t", math.inf)),
    ("model-aided", "runner.t", _set("runner.t", 10**30)),
    ("model-aided", "runner.t", _set("runner.t", -1)),
    ("model-aided", "runner.t", _set("runner.t", 2.0)),
    ("model-aided", "runner.agent.gradient_steps", _set("runner.agent.gradient_steps", 2**70)),
    ("model-aided", "done", _set("done", True)),
    ("model-aided", "curve", _two_entry_curve),  # done = 1, two curve entries: refused, not duplicated
    ("model-aided", "curve", _finished_empty),  # an empty curve on a finished run
    ("model-aided", "curve", _finished_short),
    ("model-aided-dp", "runner.plan[0]", _set("runner.plan[0]", 9)),
    ("model-aided-dp", "runner.plan", _set("runner.plan", lambda p: p[:-1])),  # not a whole flight
    ("model-aided", "runner.explore_plan[0]", _set("runner.explore_plan[0]", 9)),
    ("model-aided", "curve[0].actions[0]", _set("curve[0].actions[0]", 9)),
    ("model-aided", "curve[0].score", _set("curve[0].score", 0.5)),  # not the value of its actions
    ("model-aided", "env_rng.state.state", _set("env_rng.state.state", 2**200)),
    ("model-aided", "env_rng.state.inc", _set("env_rng.state.inc", -3)),
    ("model-aided", "env_rng.bit_generator", _set("env_rng.bit_generator", "MT19937")),
    ("model-aided", "runner.agent.rng.has_uint32", _set("runner.agent.rng.has_uint32", 7)),
    ("model-aided", "torch_rng", _set("torch_rng", lambda t: t[:100])),
    ("model-aided", "torch_rng", _set("torch_rng", lambda t: t.to(torch.float32))),
    ("model-aided", "runner.real_buffer.action: value 99 outside 0..4",
     _set("runner.real_buffer.action[0]", 99)),
    ("model-aided", "runner.real_buffer.obs", _set("runner.real_buffer.obs", lambda a: a[:, :2].copy())),
    ("model-aided", "runner.sim_buffer.obs[0]", _set("runner.sim_buffer.obs[0]", lambda a: a * 0 + 0.5)),
    ("model-aided", "runner.real_buffer.reward", _set("runner.real_buffer.reward", _nan_at)),
    ("model-aided", "runner.real_buffer.size", _set("runner.real_buffer.size", 10**12)),
    ("model-aided", "runner.agent.optimizer.param_groups[0].lr",
     _set("runner.agent.optimizer.param_groups[0].lr", "abc")),
    ("model-aided", "runner.learner.estimates[0].position",
     _set("runner.learner.estimates[0].position", np.array([1e9, 1e9]))),
    ("model-aided", "runner.agent.q.net.0.weight", _set("runner.agent.q|net.0.weight",
                                                        lambda t: torch.full_like(t, math.nan))),
    ("model-aided", "runner.agent.q_target.net.2.bias", _set("runner.agent.q_target|net.2.bias",
                                                             lambda t: t + math.inf)),
    ("model-aided", "runner.learner.channel.net.body.0.weight", _set("runner.learner.channel.net|body.0.weight",
                                                                     _nan_at)),
    ("model-aided", "runner.agent.q.net.0.weight", _set("runner.agent.q|net.0.weight", lambda t: t[:-1])),
    ("model-aided", "runner.learner", _set("runner.learner.channel.net|body.0.weight", lambda a: a[:-1])),
    ("model-aided", "runner.agent.optimizer.state.0.exp_avg",
     _set("runner.agent.optimizer.state.0.exp_avg", lambda t: t.T)),
    ("model-aided", "runner.learner.updates", _set("runner.learner.updates", 5)),
    ("model-aided", "runner.learner.correction[0]", _set("runner.learner.correction", lambda c: c * 0)),
    ("model-aided", "runner.learner.estimates[0].posterior.weights",
     _set("runner.learner.estimates[0].posterior.weights", lambda w: w * 2)),
    ("model-aided", "runner.learner.estimates[0].uncertainty_m",
     _set("runner.learner.estimates[0].uncertainty_m", lambda u: u + 1.0)),
    ("model-aided", "estimated_positions", _set("estimated_positions[2][0]", lambda x: x + 1.0)),
    ("model-aided", "runner.log", _set("runner.log.uav_xy", lambda xy: xy + 1e6)),  # 1000 km off the map
    ("model-aided", "runner.log.flight", _set("runner.log.flight", lambda f: f + 1)),
    ("model-aided", "runner.log", _set("runner.log.gain_db", _nan_at)),
    ("model-aided", "curve[0].deep", _set("curve[0].deep", _deep(limits.MAX_NESTING))),
    # the flight the episode flew: a complete safe flight, its value the true one (the first dp flight is random)
    ("model-aided-dp", "curve[0].flown_score", _set("curve[0].flown_score", lambda x: x + 0.01)),
    ("model-aided-dp", "curve[0].flown_expected_data", _set("curve[0].flown_expected_data", lambda x: 2 * x)),
    ("model-aided-dp", "curve[0].flown_expected_data", _flown_is_the_scored_flight),
    ("model-aided-dp", "curve[0].flown_actions[0]", _set("curve[0].flown_actions[0]", 9)),
    ("model-aided-dp", "curve[0].flown_actions", _set("curve[0].flown_actions", lambda a: a[:-1])),
    ("model-aided-dp", "curve[0].flown_score", _set("curve[0].flown_score", "0.5")),
    ("model-aided", "curve[0]: missing field 'flown_actions'", _drop("curve[0].flown_actions")),
    ("model-aided", "curve[0]: missing field 'flown_score'", _drop("curve[0].flown_score")),
]


@pytest.mark.parametrize("method, field, edit", CASES,
                         ids=[f"{i}-{c[1].split(':')[0]}" for i, c in enumerate(CASES)])
def test_each_crafted_value_is_refused_naming_its_field(base, tmp_path, capsys, method, field, edit):
    state = base.state(method)
    edit(state)
    out = _crafted(base, method, state, tmp_path)
    before = _snapshot(out)
    rc, err = base.resume(method, out, capsys)
    _refused(rc, err, out, before, field)


def test_any_array_over_the_limit_is_refused(base, tmp_path, capsys, monkeypatch):
    out = _crafted(base, "model-aided", base.state("model-aided"), tmp_path)
    before = _snapshot(out)
    monkeypatch.setattr(limits, "MAX_ARRAY_ELEMENTS", 50)  # the sim buffer holds 20 x 3 observations
    rc, err = base.resume("model-aided", out, capsys)
    assert "elements, over the limit of 50" in _refused(rc, err, out, before)


def test_a_fifo_or_an_oversized_checkpoint_is_refused_without_reading_it(base, tmp_path, capsys, monkeypatch):
    out = _crafted(base, "model-aided", base.state("model-aided"), tmp_path)
    size = (out / CHECKPOINT).stat().st_size
    monkeypatch.setattr(limits, "MAX_BINARY_FILE_BYTES", size - 1)
    before = _snapshot(out)
    rc, err = base.resume("model-aided", out, capsys)
    assert f"checkpoint of {size} bytes is over the limit" in _refused(rc, err, out, before)
    (out / CHECKPOINT).unlink()
    os.mkfifo(out / CHECKPOINT)  # opened by torch.load, it would block for ever
    rc, err = base.resume("model-aided", out, capsys)
    assert rc == 2 and "not a regular file" in err and len(err.strip().splitlines()) == 1


# ---- random mutations of leaves -------------------------------------------------------------------------
# Leaves holding free real values (weights, moments, rewards, an objective, fit diagnostics): another
# finite value of the same type is a valid checkpoint of another run, so a sign flip there may resume with
# a different result. Every other kind of mutation must still be refused there.
FREE = ("runner.agent.q.", "runner.agent.q_target.", "runner.agent.optimizer.state.", "runner.learner.channel.net.",
        "runner.learner.channel.feature_mean", "runner.learner.channel.target_mean", "runner.learner.channel.info.",
        ".objective", "runner.real_buffer.reward", "runner.sim_buffer.reward", "elapsed")


def _leaves(x, path=()):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(x, (list, tuple)) and x:
        for i, v in enumerate(x):
            yield from _leaves(v, (*path, i))
    else:
        yield path


def _get(s, path):
    for k in path:
        s = s[k]
    return s


def _put(s, path, value):
    parent = _get(s, path[:-1])
    if isinstance(parent, tuple):
        _put(s, path[:-1], tuple(value if i == path[-1] else v for i, v in enumerate(parent)))
    else:
        parent[path[-1]] = value


def _mutate(v, kind: str):
    if isinstance(v, (np.ndarray, torch.Tensor)):
        a = v.numpy().copy() if isinstance(v, torch.Tensor) else v.copy()
        back = (lambda x: torch.from_numpy(np.ascontiguousarray(x))) if isinstance(v, torch.Tensor) else (lambda x: x)
        if a.size == 0 or kind in ("str", "none", "huge"):
            return {"str": "abc", "none": None, "huge": 2**200}.get(kind, [1, 2])
        if kind in ("nan", "inf", "big"):
            return back(_nan_at(a, {"nan": math.nan, "inf": -math.inf, "big": 1e308}[kind]))
        if kind == "neg":
            if a.dtype.kind == "f":
                return back(-a if np.any(a != 0) else a - 1.0)
            a = a.astype(np.int64) if a.dtype.kind == "u" else a  # no -1 in an unsigned array
            a.reshape(-1)[0] = -1 if a.dtype.kind == "i" else 2
            return back(a)
        return back(a[:-1] if a.ndim else a.reshape(1, 1))  # wrong shape
    if kind == "neg":
        if isinstance(v, bool) or v is None or isinstance(v, str):
            return 1 if isinstance(v, bool) else 0  # a number where a flag, nothing or a name belongs
        return -v if v else -1
    return {"str": "abc", "none": None if v is not None else 0, "nan": math.nan, "inf": math.inf, "big": 1e308,
            "huge": 2**200, "shape": [v]}[kind]


def _random_cases(state: dict, n: int, seed: int):
    paths = sorted(_leaves(state), key=repr)
    rng = np.random.default_rng(seed)
    kinds = ("str", "none", "nan", "inf", "big", "neg", "huge", "shape")
    return [(paths[i], kinds[k]) for i, k in zip(rng.integers(0, len(paths), n), rng.integers(0, len(kinds), n))]


def _dotted(path) -> str:
    return "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path).lstrip(".")


def test_random_leaf_mutations_are_refused_or_resume_exactly(base, tmp_path, capsys):
    """A seeded generator: random leaves of the model-aided checkpoint set to a wrong type, NaN, inf,
    1e308, a negative or huge value, or a wrong shape; each is refused in one line naming the checkpoint, or
    resumes to the genuine result (or, for a sign flip in a free real value, resumes without a traceback)."""
    method = "model-aided"
    outcomes = {"refused": 0, "identical": 0, "free": 0}
    for i, (path, kind) in enumerate(_random_cases(base.state(method), 30, seed=19)):
        state = base.state(method)
        _put(state, path, _mutate(_get(state, path), kind))
        case = tmp_path / f"case{i}"
        out = _crafted(base, method, state, case)
        before = _snapshot(out)
        rc, err = base.resume(method, out, capsys)
        where = f"{_dotted(path)} <- {kind}: {err.strip()}"
        if rc == 2:
            _refused(rc, err, out, before)
            outcomes["refused"] += 1
            continue
        assert rc == 0 and not err.strip(), where
        if _result(out) == base.genuine(method, tmp_path, capsys):
            outcomes["identical"] += 1
        else:
            assert kind == "neg" and any(f in _dotted(path) for f in FREE), f"resumed differently: {where}"
            outcomes["free"] += 1
    assert outcomes["refused"] >= 24, outcomes  # the generator reaches the validation, not only harmless leaves
