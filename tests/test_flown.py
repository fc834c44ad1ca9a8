"""What each real episode flew (docs/model.md section 8): every curve point carries the actions the real flight
executed (``flown_actions``, after the safety controller) and their true value (``flown_expected_data``,
``flown_score``), in the result, events.jsonl, the sweep's summaries and the report, recomputed here from the
lattice's tables by hand and recorded from the environment itself."""

import json
import re
import shutil

import numpy as np
import pytest

from skyharvest.agents import context as context_module
from skyharvest.agents import registry
from skyharvest.agents.context import RunContext
from skyharvest.agents.train import train
from skyharvest.cli import main
from skyharvest.env import DataHarvestEnv
from skyharvest.experiments.sweep import sweep
from skyharvest.planner import optimal_plan
from skyharvest.scenario import load_scenario
from skyharvest.settings import TrainConfig

from conftest import write_tiny

FAST = {"dqn": {"hidden": [16], "learning_starts": 16, "updates_per_step": 1, "batch_size": 16},
        "map_dqn": {"hidden": [16], "local_size": 3, "global_scaling": 1, "conv_layers": 1, "conv_kernels": 4,
                    "learning_starts": 16, "batch_size": 16},
        "model": {"sim_schedule": "fixed", "sim_episodes": 4, "sim_parallel": 4, "plan_samples": 1},
        "learning": {"max_iter": 40, "warm_iter": 10, "grid_step": 15.0}}
FLOWN = ("flown_actions", "flown_expected_data", "flown_score")


def cfg(**model) -> TrainConfig:
    d = json.loads(json.dumps(FAST))
    d["model"].update(model)
    return TrainConfig.from_dict(d)


@pytest.fixture(scope="module")
def sc_file(tmp_path_factory):
    return write_tiny(tmp_path_factory.mktemp("sc"), battery=6.0)


@pytest.fixture(scope="module")
def sc(sc_file):
    return load_scenario(sc_file)


def walk_value(world, actions) -> float:
    """E[C] summed along ``actions`` by hand: each step's ``step_data[p, a]``, the next cell from the lattice's
    neighbour table, the battery in half units (a move costs 2, hovering 1); the flight must end at v_F with an
    empty battery and never leave the lattice. No planner, no safety controller."""
    lat = world.lattice
    p, b, total = lat.start_index, world.battery_half, 0.0
    for a in actions:
        assert b > 0, "actions after the battery is empty"
        total += float(world.step_data[p, a])
        p, b = int(lat.neighbor[p, a]), b - (1 if a == 0 else 2)
        assert p >= 0, "the flight leaves the lattice"
    assert b == 0 and p == lat.end_index, (b, p)
    return total


class RecordingEnv(DataHarvestEnv):
    """The real environment, recording what it executes (``info["action"]``), one list per episode."""

    made: list = []

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.flights: list[list[int]] = []
        RecordingEnv.made.append(self)

    def reset(self, **k):
        self.flights.append([])
        return super().reset(**k)

    def step(self, action):
        out = super().step(action)
        self.flights[-1].append(int(out[4]["action"]))
        return out


@pytest.fixture
def recording(monkeypatch):
    RecordingEnv.made = []
    monkeypatch.setattr(context_module, "DataHarvestEnv", RecordingEnv)
    return RecordingEnv.made


@pytest.mark.parametrize("method", [s.name for s in registry.specs() if not s.fleet])
def test_flown_is_what_the_env_executed_and_its_true_value(sc, recording, method):
    """Every method (any real flight goes through RunContext.fly_real): flown_actions are the actions the real
    environment executed in that episode, and their value is the hand-walked sum over the lattice."""
    # catches: train.py taking `ctx.flown` of another flight, and evaluate_flown scoring the greedy actions
    res = train(sc, method, 0, 2, cfg())
    (env,) = recording  # the run's one real environment
    flights = env.flights[1:]  # reset(seed) when the context is built, then one reset per real flight
    assert env.flights[0] == [] and len(flights) == 2
    world = sc.world()
    optimum = walk_value(world, optimal_plan(world).actions)
    assert res.optimum == pytest.approx(optimum, rel=1e-12)
    for c, executed in zip(res.curve, flights):
        assert c["flown_actions"] == executed
        value = walk_value(world, executed)
        assert c["flown_expected_data"] == pytest.approx(value, rel=1e-12)
        assert c["flown_score"] == pytest.approx(value / optimum, rel=1e-12)


def test_an_overridden_action_is_flown_as_executed(sc):
    """Hovering until the safety controller forces the way to the end: ``flown`` holds the controller's actions,
    not the chosen hovers (what fly_real returns)."""
    # catches: context.py `self.flown.append(int(info["action"]))` -> `append(a)` (the chosen action)
    ctx = RunContext(sc, 0, cfg())
    chosen = ctx.fly_real(lambda o: 0)
    assert set(chosen) == {0} and ctx.real_flights == 1
    assert ctx.flown != chosen and ctx.flown[-1] != 0
    walk_value(ctx.world, ctx.flown)  # a whole flight to v_F
    ctx.fly_plan(optimal_plan(ctx.world).actions)
    assert ctx.real_flights == 2 and ctx.flown == optimal_plan(ctx.world).actions  # reset for every flight


def test_model_aided_dp_flies_random_safe_first_then_the_plan_it_was_scored_by(sc):
    """The first real flight is random safe (its flown score far from the scored plan's); without exploration
    every later flight is the plan scored after the episode before."""
    # catches: train.py storing `runner.evaluation_actions()` (the plan after the flight) as flown_actions
    res = train(sc, "model-aided-dp", 3, 3, cfg(exploration="none"))
    random_safe = RunContext(sc, 3, cfg()).fly_random_safe(np.random.default_rng([3, 2]))
    curve = res.curve
    assert curve[0]["flown_actions"] == random_safe != curve[0]["actions"]
    assert curve[0]["flown_score"] < curve[0]["score"] - 0.1
    for before, c in zip(curve, curve[1:]):
        assert c["flown_actions"] == before["actions"]
        assert c["flown_score"] == pytest.approx(before["score"], rel=1e-12)


class _Flies:
    """A toy method flying the true optimum ``flights`` times per real episode."""

    flights = 1
    info: dict = {}

    def __init__(self, ctx):
        self.ctx, self.plan = ctx, optimal_plan(ctx.world, ctx.safety).actions

    def real_episode(self, e):
        for _ in range(self.flights):
            self.ctx.fly_plan(self.plan)

    def evaluation_actions(self):
        return list(self.plan)

    def episode_info(self):
        return dict(self.info)

    def localization_error(self):
        return None

    estimated_positions = measurement_log = localization_error

    def state_dict(self):
        return {}

    def load_state_dict(self, d):
        pass


@pytest.mark.parametrize("flights, info, text", [
    (0, {}, "method toy flew 0 real flights in real episode 1 (one expected)"),
    (2, {}, "method toy flew 2 real flights in real episode 1 (one expected)"),
    (1, {"flown_score": 1.0}, "episode_info field 'flown_score' reuses a curve field's name"),
])
def test_an_episode_without_exactly_one_real_flight_is_a_bug(sc, flights, info, text):
    """A method that flies no real flight (or two) in an episode, or names an episode_info field like a curve
    field, is stopped with an internal error: nothing is invented, nothing overwritten."""
    # catches: train.py `if flights != 1` -> `if flights == 0` (a second, unscored real flight passes)
    cls = type("Toy", (_Flies,), {"flights": flights, "info": info})
    registry.register(registry.MethodSpec("toy", "toy", None, False, cls))
    try:
        with pytest.raises(RuntimeError, match=re.escape(text)):
            train(sc, "toy", 0, 1, cfg())
    finally:
        registry.unregister("toy")


@pytest.fixture
def cheap_figures(monkeypatch):
    """Only cumulative_data.png is drawn for real: the other figures are not what is tested here."""
    import skyharvest.experiments.report as report_module
    import skyharvest.plotting as plotting

    real = plotting.save_figure
    for name in ("figure_curves", "figure_localization", "figure_trajectory"):
        monkeypatch.setattr(report_module, name, lambda *a: None)
    monkeypatch.setattr(plotting, "save_figure", lambda fig, path, overwrite=False: real(fig, path, overwrite=overwrite)
                        if fig is not None else path.write_text("not drawn") or path)


@pytest.fixture(scope="module")
def swept(sc_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "sw"
    assert sweep([sc_file], ["model-aided-dp", "dqn"], 1, 3, out, config=FAST, progress=False)["ok"] == 2
    return out


def test_events_result_and_summary_carry_the_flown_flights(swept):
    """events.jsonl has each episode's flown_score; result.json and the sweep's run summary the whole curve
    with its flown keys, equal to each other."""
    # catches: tracking.py event_row `"flown_score": entry["flown_score"]` -> entry["score"]
    for run_id in ("tiny__model-aided-dp__seed0", "tiny__dqn__seed0"):
        summary = json.loads((swept / "runs" / f"{run_id}.json").read_text())
        result = json.loads((swept / "work" / run_id / "result.json").read_text())
        assert summary["curve"] == result["curve"] and len(summary["curve"]) == 3
        assert all(set(FLOWN) <= set(c) for c in summary["curve"])
        rows = [json.loads(s) for s in (swept / "work" / run_id / "events.jsonl").read_text().splitlines()]
        assert [r["flown_score"] for r in rows] == [c["flown_score"] for c in summary["curve"]]
        # the first flight of either method is not the greedy flight scored after it
        assert rows[0]["flown_score"] != rows[0]["score"]


def test_report_carries_the_first_flight_and_the_cumulative_data(swept, tmp_path, capsys, cheap_figures):
    """flown.csv holds the summaries' own numbers (one seed: no spread), summary.md its section, and
    cumulative_data.png one median line per method whose points are the cumulative shares by hand."""
    import pandas as pd

    from skyharvest.experiments.flown import figure_cumulative
    from skyharvest.experiments.report import load_runs

    out = tmp_path / "sw"
    shutil.copytree(swept, out)
    assert main(["report", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"cumulative_data: {out / 'report' / 'cumulative_data.png'}" in printed and "note:" not in printed
    assert (out / "report" / "cumulative_data.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    runs = {r["method"]: r for r in load_runs(out)}
    f = pd.read_csv(out / "report" / "flown.csv").set_index("method")
    hand = {}
    for m, r in runs.items():
        data = [c["flown_expected_data"] for c in r["curve"]]
        hand[m] = [sum(data[:n]) / (n * r["optimum"]) for n in (1, 2, 3)]
        assert f.loc[m, "runs"] == 1
        assert f.loc[m, "first_flown_score_median"] == pytest.approx(r["curve"][0]["flown_score"], rel=1e-12)
        assert f.loc[m, "cumulative1_mean"] == pytest.approx(hand[m][0], rel=1e-12)
        assert f.loc[m, "cumulative5_mean"] == pytest.approx(hand[m][2], rel=1e-12)  # 3 flights: N = 3
        assert f.loc[m, "regret5_mean"] == pytest.approx(1 - hand[m][2], rel=1e-12)
    md = (out / "report" / "summary.md").read_text()
    assert "### What the real flights collected" in md and "(N = 3)" in md
    fig = figure_cumulative(list(runs.values()), ["model-aided-dp", "dqn"])
    lines = {ln.get_label(): np.asarray(ln.get_ydata()).tolist() for ln in fig.axes[0].get_lines()}
    for m in runs:
        assert lines[f"{registry.label(m)} (1 run)"] == pytest.approx(hand[m], rel=1e-12)


def test_an_older_summary_without_flown_flights_reports_with_a_note(swept, tmp_path, capsys, cheap_figures):
    """A summary of an older version (no flown keys) still loads and reports: its method's flown cells are
    missing, a note names it, the other method's flown data are reported as before."""
    # catches: flown.py flown_frame without the has_flown filter (KeyError: a traceback instead of a report)
    import pandas as pd

    out = tmp_path / "sw"
    shutil.copytree(swept, out)
    path = out / "runs" / "tiny__dqn__seed0.json"
    d = json.loads(path.read_text())
    for c in d["curve"]:
        for k in FLOWN:
            del c[k]
    path.write_text(json.dumps(d))
    assert main(["report", str(out)]) == 0
    notes = [s for s in capsys.readouterr().out.splitlines() if s.startswith("note:")]
    assert notes == ["note: 1 run summary without flown flights (written by an older version) left out of the "
                     "flown columns and cumulative_data.png: runs/tiny__dqn__seed0.json"]
    f = pd.read_csv(out / "report" / "flown.csv").set_index("method")
    assert f.loc["dqn", "runs"] == 0 and pd.isna(f.loc["dqn", "cumulative1_mean"])
    assert f.loc["model-aided-dp", "runs"] == 1 and f.loc["model-aided-dp", "cumulative1_mean"] > 0
    md = (out / "report" / "summary.md").read_text().splitlines()
    assert f"| {registry.label('dqn')} | 0 | — | — | — | — | — |" in md
    c = pd.read_csv(out / "report" / "curves.csv")
    assert c[c["method"] == "dqn"]["flown_score"].isna().all()
    assert c[c["method"] == "model-aided-dp"]["flown_score"].notna().all()


def test_train_cli_prints_what_was_flown(sc_file, capsys):
    """`train --json` carries the flown keys in every curve point; the text output says what the flights
    collected: the first flight's flown score and all flights' data over E x the optimum."""
    argv = ["train", sc_file, "--method", "dqn", "--seed", "2", "--real-episodes", "3", "--quiet"]
    assert main(argv + ["--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert all(set(FLOWN) <= set(c) for c in d["curve"])
    assert main(argv) == 0
    text = capsys.readouterr().out.splitlines()
    data = sum(c["flown_expected_data"] for c in d["curve"])
    assert text[1] == (f"flown: first flight {d['curve'][0]['flown_score']:.4f} of the optimum; all 3 flights "
                       f"{data:.3f} bits/s/Hz, {data / (3 * d['optimum']):.4f} of 3 x the optimum")
