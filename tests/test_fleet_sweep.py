"""Fleet runs in sweeps and reports (docs/model.md section 15): `skyharvest sweep` of a fleet method writes
run summaries that validate as strictly as a single UAV's (one action list per UAV), a tampered one is refused
in one line naming the field, and `skyharvest report` lists the fleet's yardstick and draws each UAV's final
trajectory in its own colour.

The scenario: two UAVs at 60 and 70 m over a 200 x 150 m corner of the paper's city (asymmetric, non-square;
small enough for the exact joint DP), three nodes."""

from __future__ import annotations

import copy
import json
import shutil

import numpy as np
import pandas as pd
import pytest

from skyharvest.cli import main
from skyharvest.errors import SkyharvestError
from skyharvest.experiments.records import check_run_summary, figure_inputs, load_run_summary
from skyharvest.experiments.report import figure_trajectory, make_report
from skyharvest.scenario import load_scenario

from test_fleet_cli import _paper_as_fleet, _toml

METHOD = "fleet-model-aided-dp"
PNG = b"\x89PNG\r\n\x1a\n"
STARTS = ([0.0, 0.0], [50.0, 0.0])
ENDS = ([150.0, 100.0], [200.0, 150.0])
ALTITUDES = (60.0, 70.0)
STEP = 50.0
MOVE = {0: (0, 0), 1: (1, 0), 2: (-1, 0), 3: (0, 1), 4: (0, -1)}  # hover, +x, -x, +y, -y (docs/model.md section 6)


def _scenario(folder) -> str:
    d = _paper_as_fleet()
    d["city"] = {"generator": {"size": [200.0, 150.0], "block": [40.0, 60.0], "street": 20.0, "lots": [1, 1],
                               "seed": 3}}
    d["uavs"] = [{"start": s, "end": e, "altitude": a, "step": STEP, "battery": b, "samples_per_step": 3}
                 for s, e, a, b in zip(STARTS, ENDS, ALTITUDES, (7.0, 6.5))]
    d["nodes"] = [{"position": [10.0, 140.0], "known": True}, {"position": [190.0, 5.0]},
                  {"position": [100.0, 90.0]}]
    path = folder / "two.toml"
    path.write_text(_toml(d))
    return str(path)


def _walk(start, actions) -> list[list[float]]:
    """A UAV's positions by hand: its start, then one 50 m move (or none) per action."""
    out = [list(start)]
    for a in actions:
        dx, dy = MOVE[a]
        out.append([out[-1][0] + dx * STEP, out[-1][1] + dy * STEP])
    return out


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """A finished sweep: the fleet method, seeds 0 and 1, two real episodes each, through the command line."""
    root = tmp_path_factory.mktemp("fleet")
    sc = _scenario(root)
    out = root / "sw"
    args = ["sweep", sc, "--methods", METHOD, "--seeds", "2", "--real-episodes", "2", "--out", str(out), "--quiet"]
    assert main(args) == 0
    return sc, out


def _summary(out, seed: int) -> dict:
    return json.loads((out / "runs" / f"two__{METHOD}__seed{seed}.json").read_text())


def test_figure_inputs_of_a_fleet_by_hand(tmp_path):
    sc = load_scenario(_scenario(tmp_path))
    fig = figure_inputs(sc, [[1, 1, 3], [3, 0]])
    assert set(fig) == {"city_size", "city_boxes", "nodes_xy", "known", "trajectories", "altitudes"}
    assert fig["trajectories"] == [[[0.0, 0.0], [50.0, 0.0], [100.0, 0.0], [100.0, 50.0]],
                                   [[50.0, 0.0], [50.0, 50.0], [50.0, 50.0]]]
    assert fig["altitudes"] == [60.0, 70.0] and fig["city_size"] == [200.0, 150.0]
    assert fig["known"] == [True, False, False]
    with pytest.raises(SkyharvestError, match=r"one action list per UAV \(2\)"):
        figure_inputs(sc, [[1, 1, 3]])
    with pytest.raises(SkyharvestError, match="leaves the lattice"):
        figure_inputs(sc, [[2], []])  # -x from x = 0


def test_fleet_summaries_validate_and_a_rerun_skips_them(swept, capsys):
    sc, out = swept
    for seed in (0, 1):
        path = out / "runs" / f"two__{METHOD}__seed{seed}.json"
        d = load_run_summary(path)  # validates
        assert d["fleet"] is True and d["uavs"] == 2 and d["exact"] is True
        assert d["optimum"] == d["best_expected_data"] == d["upper_bound"] > 0
        assert [c["real_episodes"] for c in d["curve"]] == [1, 2]
        for c in d["curve"]:
            for key in ("actions", "flown_actions"):
                assert len(c[key]) == 2 and all(isinstance(a, int) and 0 <= a <= 4 for u in c[key] for a in u)
                # every UAV's flight ends where its scenario says (the safety controller lands it there)
                for u in range(2):
                    assert _walk(STARTS[u], c[key][u])[-1] == ENDS[u]
            assert 0 < c["score"] <= 1 + 1e-9 and 0 < c["flown_score"] <= 1 + 1e-9  # exact: nothing beats it
        # the figure inputs: each UAV's final trajectory, stepped by hand from the last greedy joint flight
        last = d["curve"][-1]["actions"]
        assert d["figure"]["trajectories"] == [_walk(STARTS[u], last[u]) for u in range(2)]
        assert d["figure"]["altitudes"] == list(ALTITUDES)
    # the sweep reads its fleet summaries back as finished runs (a refused one would be moved aside and redone)
    capsys.readouterr()
    assert main(["sweep", sc, "--methods", METHOD, "--seeds", "2", "--real-episodes", "2", "--out", str(out),
                 "--quiet"]) == 0
    assert "2 runs, 2 already finished, 0 ran, 0 failed" in capsys.readouterr().out
    assert not list((out / "runs").glob("*.damaged"))


def _drop_uav(d):
    d["curve"][1]["actions"].pop()


def _fractional(d):
    d["curve"][0]["flown_actions"][1][2] = 2.5


def _above_exact(d):
    d["curve"][1]["score"] = 1.2
    d["curve"][1]["expected_data"] = 1.2 * d["optimum"]


TAMPER = [
    (_drop_uav, "curve[1].actions: must hold one action list per UAV (2) (got 1)"),
    (_fractional, "curve[0].flown_actions[1][2]: must be a whole number (got 2.5)"),
    (_above_exact, "curve[1].score: must be a finite number in [0, 1] (got 1.2)"),
    (lambda d: d.update(uavs=3), "curve[0].actions: must hold one action list per UAV (3) (got 2)"),
    (lambda d: d.update(upper_bound=d["optimum"] * 0.9), "upper_bound: must be at least best_expected_data"),
    (lambda d: d.update(best_expected_data=d["optimum"] * 1.01), "best_expected_data: must be the optimum"),
    (lambda d: d.update(exact="yes"), "exact: must be true or false (got 'yes')"),
    (lambda d: d.update(exact=True, upper_bound=d["optimum"] * 1.1), "exact: must be false: the upper bound"),
    (lambda d: d.pop("fleet"), "fleet: missing: fleet-model-aided-dp is a fleet method"),
    (lambda d: d["figure"]["trajectories"].pop(), "figure.trajectories: must hold 2 to 2 entries (got 1)"),
    (lambda d: d["figure"]["trajectories"][1].pop(), "figure.trajectories[1]: must hold"),
    (lambda d: d["figure"].pop("altitudes"), "figure.altitudes: missing"),
    (lambda d: d["figure"].update(trajectory=[[0.0, 0.0]]), "figure.trajectory: unknown key"),
]


@pytest.mark.parametrize("tamper, needle", TAMPER, ids=[n.split(":")[0] for _, n in TAMPER])
def test_a_tampered_fleet_summary_is_refused_naming_the_field(swept, tamper, needle, tmp_path):
    _, out = swept
    d = copy.deepcopy(_summary(out, 1))
    path = out / "runs" / f"two__{METHOD}__seed1.json"
    check_run_summary(copy.deepcopy(d), path)  # the genuine one passes
    tamper(d)
    with pytest.raises(SkyharvestError) as info:
        check_run_summary(d, path)
    msg = str(info.value)
    assert needle in msg and "\n" not in msg and msg.startswith(f"{path}: not a valid run summary: ")


@pytest.mark.parametrize("tamper, needle", TAMPER[:3], ids=["uav count", "non-integer action", "score"])
def test_report_refuses_a_tampered_fleet_summary_in_one_line(swept, tamper, needle, tmp_path, capsys):
    _, out = swept
    copy_dir = tmp_path / "sw"
    shutil.copytree(out / "runs", copy_dir / "runs")
    d = _summary(out, 0)
    tamper(d)
    (copy_dir / "runs" / f"two__{METHOD}__seed0.json").write_text(json.dumps(d))
    capsys.readouterr()
    assert main(["report", str(copy_dir)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and f"two__{METHOD}__seed0.json" in err
    assert not (copy_dir / "report").exists() or not list((copy_dir / "report").iterdir())


def test_a_plan_that_is_not_exact_bounds_the_score_by_the_upper_bound(swept):
    _, out = swept
    path = out / "runs" / f"two__{METHOD}__seed1.json"
    d = _summary(out, 1)
    best = d["optimum"]
    d.update(exact=False, upper_bound=1.1 * best, real_episodes_to_95=1 if d["curve"][0]["score"] >= 0.95 else 2)
    d["curve"][1].update(score=1.05, expected_data=1.05 * best)
    check_run_summary(copy.deepcopy(d), path)  # above the best-known plan, below the bound: possible
    d["curve"][1].update(score=1.12, expected_data=1.12 * best)
    with pytest.raises(SkyharvestError,
                       match=r"curve\[1\]\.score: must be a finite number in \[0, 1\.1\] \(got 1\.12\)$"):
        check_run_summary(d, path)


def _single_uav_summary() -> dict:
    curve = [{"real_episodes": 1, "score": 0.5, "expected_data": 65.4, "actions": [1, 1, 3, 0]}]
    return {"status": "ok", "run_id": "paper__model-aided__seed0", "scenario_arg": "paper", "method": "model-aided",
            "seed": 0, "optimum": 130.8, "real_episodes_to_95": None, "curve": curve, "seconds": 1.0}


def test_a_sweep_of_one_uav_and_fleet_runs_reports_both(swept, tmp_path, monkeypatch):
    import skyharvest.experiments.report as report_module
    import skyharvest.plotting as plotting

    for name in ("figure_curves", "figure_localization", "figure_cumulative", "figure_trajectory"):
        monkeypatch.setattr(report_module, name, lambda *a, n=name: n)  # the tables are the point here: no drawing
    monkeypatch.setattr(plotting, "save_figure", lambda fig, path, overwrite=False: path)
    sc, out = swept
    mixed = tmp_path / "sw"
    shutil.copytree(out / "runs", mixed / "runs")
    (mixed / "runs" / "paper__model-aided__seed0.json").write_text(json.dumps(_single_uav_summary()))
    written = make_report(mixed)
    md = (mixed / "report" / "summary.md").read_text().splitlines()
    assert md[2].startswith(f"| {sc} | ") and " † |" in md[2]
    assert md[3].startswith("| paper | ") and md[3].endswith("| 0.500 [0.500–0.500] | — | 1.0 |")  # no mark
    i = md.index("| fleet scenario | UAVs | best-known joint plan [bits/s/Hz] | upper bound [bits/s/Hz] | exact |")
    assert md[i + 2].startswith(f"| {sc} | 2 | ") and md[i + 3] == ""  # one UAV: no yardstick row
    c = pd.read_csv(written["curves"])
    assert list(c.loc[c["scenario"] == "paper", "fleet"]) == [False]
    assert c.loc[c["scenario"] == "paper", "upper_bound"].isna().all()
    assert "fig2_two" in written and "fig2_paper" not in written


def test_a_single_uav_summary_with_a_fleet_key_is_refused():
    d = _single_uav_summary()
    check_run_summary(copy.deepcopy(d), "paper__model-aided__seed0.json")
    with pytest.raises(SkyharvestError, match=r"upper_bound: only in a fleet summary \(fleet: true\)$"):
        check_run_summary({**d, "upper_bound": 131.0}, "paper__model-aided__seed0.json")
    with pytest.raises(SkyharvestError, match="method: is not a fleet method"):
        check_run_summary({**d, "fleet": True, "uavs": 1, "best_expected_data": 130.8, "upper_bound": 130.8,
                           "exact": True}, "paper__model-aided__seed0.json")


def test_report_lists_the_fleet_yardstick_and_draws_every_uav(swept, tmp_path, capsys):
    sc, out = swept
    runs = [_summary(out, seed) for seed in (0, 1)]
    best = runs[0]["best_expected_data"]
    report = tmp_path / "report"
    assert main(["report", str(out), "--report-dir", str(report)]) == 0
    capsys.readouterr()
    md = (report / "summary.md").read_text()
    finals = sorted(r["curve"][-1]["score"] for r in runs)
    # two runs: the median is the mean, the quartiles a quarter of the way in from either end
    gap = finals[1] - finals[0]
    q1, med, q3 = finals[0] + 0.25 * gap, sum(finals) / 2, finals[0] + 0.75 * gap
    row = next(line for line in md.splitlines() if line.startswith(f"| {sc} | fleet: "))
    assert f"| {med:.3f} [{q1:.3f}–{q3:.3f}] † |" in row
    assert "the score is the joint flight's expected data over the best-known joint plan" in md
    assert f"| {sc} | 2 | {best:.4f} | {best:.4f} | yes |" in md.splitlines()
    assert "For a fleet a flight is the joint flight of all its UAVs" in md
    s = pd.read_csv(report / "summary.csv").iloc[0]
    assert (s["fleet"], s["uavs"], s["exact"]) == (True, 2, True)
    assert s["best_expected_data"] == pytest.approx(best, rel=1e-12) and s["final_score_median"] == pytest.approx(med)
    c = pd.read_csv(report / "curves.csv")
    assert list(c["fleet"]) == [True] * 4 and np.allclose(c["upper_bound"], best)
    f = pd.read_csv(report / "flown.csv").iloc[0]
    firsts = [r["curve"][0]["flown_score"] for r in runs]
    assert f["method"] == METHOD and f["first_flown_score_median"] == pytest.approx(sum(firsts) / 2, rel=1e-12)
    both = [(r["curve"][0]["flown_expected_data"] + r["curve"][1]["flown_expected_data"]) / (2 * best) for r in runs]
    assert f["cumulative5_mean"] == pytest.approx(sum(both) / 2, rel=1e-12)
    for name in ("fig1_two.png", "fig2_two.png", "cumulative_data.png", "localization_two.png"):
        assert (report / name).read_bytes()[:8] == PNG, name


def test_the_fleet_figure_has_one_trajectory_line_per_uav(swept):
    import matplotlib.pyplot as plt

    _, out = swept
    run = load_run_summary(out / "runs" / f"two__{METHOD}__seed0.json")
    fig = figure_trajectory(run)
    try:
        ax = fig.axes[0]
        lines = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        assert [ln.get_label() for ln in lines] == ["UAV 0 (60 m)", "UAV 1 (70 m)"]
        last = run["curve"][-1]["actions"]
        for u, ln in enumerate(lines):
            assert np.column_stack(ln.get_data()).tolist() == _walk(STARTS[u], last[u])
        assert lines[0].get_color() != lines[1].get_color()
        legend = [t.get_text() for t in ax.get_legend().get_texts()]
        assert legend.count("start $v_I$") == 1 and legend.count("end $v_F$") == 1  # not one per UAV
        assert "best-known joint plan" in ax.get_title()
    finally:
        plt.close(fig)


def test_train_out_of_a_fleet_draws_its_final_figure(tmp_path, capsys):
    sc = _scenario(tmp_path)
    assert main(["train", sc, "--method", METHOD, "--real-episodes", "1", "--out", str(tmp_path / "run"),
                 "--quiet"]) == 0
    assert (tmp_path / "run" / "final.png").read_bytes()[:8] == PNG
