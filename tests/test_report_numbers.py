"""The report's numbers against hand-computed ones: a sweep folder of hand-written summaries (2 methods x 3
seeds, 4 real episodes, curves chosen so that each column comes from one episode and one group of runs),
and every cell of summary.csv, summary.md and curves.csv checked against literal values worked out by hand."""

import json

import pandas as pd
import pytest

import skyharvest.experiments.report as report_module
import skyharvest.plotting as plotting
from skyharvest._io import atomic_write
from skyharvest.agents import registry
from skyharvest.cli import main
from skyharvest.experiments.records import figure_inputs
from skyharvest.experiments.report import make_report

SCENARIO = "suite/hand.toml"
# method -> seed -> (scores, expected data, localization errors per episode or None, seconds)
RUNS = {
    "model-aided": {
        0: ([0.50, 0.96, 0.97, 0.98], [100.0, 192.0, 194.0, 196.0], [[8, 9, 19], [4, 5, 12], [2, 3, 9], [1, 2, 6]], 10.0),
        1: ([0.90, 0.94, 0.96, 0.99], [180.0, 188.0, 192.0, 198.0], [[10, 20, 60], [6, 8, 20], [3, 5, 11], [2, 4, 12]], 20.0),
        2: ([0.96, 0.80, 0.95, 0.97], [192.0, 160.0, 190.0, 194.0], [[20, 30, 70], [12, 14, 30], [8, 9, 25], [4, 7, 16]], 30.0),
    },
    "dqn": {
        0: ([0.20, 0.50, 0.70, 0.96], [40.0, 100.0, 140.0, 192.0], None, 5.0),
        1: ([0.30, 0.60, 0.90, 0.80], [60.0, 120.0, 180.0, 160.0], None, 7.0),
        2: ([0.96, 0.97, 0.50, 0.60], [192.0, 194.0, 100.0, 120.0], None, 9.0),
    },
}
# expected data of the flights flown in episodes 1..4 (optimum 200); None: a summary written before flights were
# scored (left out of the flown columns)
FLOWN = {("model-aided", 0): [40.0, 180.0, 180.0, 200.0], ("model-aided", 1): [100.0, 180.0, 200.0, 200.0],
         ("model-aided", 2): [160.0, 200.0, 180.0, 100.0], ("dqn", 0): [20.0, 40.0, 60.0, 80.0],
         ("dqn", 1): [60.0, 100.0, 160.0, 200.0], ("dqn", 2): None}
# real episodes to 95 % (score >= 0.95 from that episode on), worked out by hand from the scores above
TO95 = {("model-aided", 0): 2, ("model-aided", 1): 3, ("model-aided", 2): 3, ("dqn", 0): 4, ("dqn", 1): None,
        ("dqn", 2): None}


@pytest.fixture
def hand_sweep(tmp_path, monkeypatch):
    monkeypatch.setattr(report_module, "figure_curves", lambda curves, scenario: scenario)
    monkeypatch.setattr(report_module, "figure_localization", lambda curves, scenario: scenario)
    monkeypatch.setattr(report_module, "figure_cumulative", lambda runs, order: f"{len(runs)} runs, {order}")
    monkeypatch.setattr(plotting, "save_figure",
                        lambda fig, path, overwrite=False: atomic_write(path, lambda p: p.write_text(str(fig)),
                                                                        overwrite=overwrite))
    runs = tmp_path / "sw" / "runs"
    runs.mkdir(parents=True)
    for method, seeds in RUNS.items():
        for seed, (scores, data, loc, seconds) in seeds.items():
            flown = FLOWN[method, seed]
            curve = [{"real_episodes": e + 1, "score": s, "expected_data": x, "actions": [1, 0],
                      "localization_error_m": None if loc is None else loc[e],
                      **({} if flown is None else {"flown_actions": [3, 0], "flown_expected_data": flown[e],
                                                   "flown_score": flown[e] / 200.0})}
                     for e, (s, x) in enumerate(zip(scores, data))]
            run_id = f"hand__{method}__seed{seed}"
            (runs / f"{run_id}.json").write_text(json.dumps({
                "status": "ok", "run_id": run_id, "scenario_arg": SCENARIO, "method": method, "seed": seed,
                "optimum": 200.0, "real_episodes_to_95": TO95[method, seed], "curve": curve,
                "localization_error_m": None if loc is None else loc[-1],
                "estimated_positions": None if loc is None else [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], "seconds": seconds}))
    return tmp_path / "sw"


def test_summary_table_cell_by_cell(hand_sweep):
    notes = []
    written = make_report(hand_sweep, notes=notes)
    s = pd.read_csv(written["summary_csv"])
    assert list(s["method"]) == ["model-aided", "dqn"] and list(s["scenario"]) == [SCENARIO] * 2
    ma, dq = s.iloc[0], s.iloc[1]
    # model-aided: to95 [2, 3, 3]; final scores [0.98, 0.99, 0.97]; final loc. medians [2, 4, 7] (means 3, 6, 9)
    want_ma = {"runs": 3, "real_episodes": 4, "reached_95": 3, "to95_median": 3.0, "to95_q25": 2.5, "to95_q75": 3.0,
               "final_score_median": 0.98, "final_score_q25": 0.975, "final_score_q75": 0.985,
               "final_score_min": 0.97, "final_localization_error_median_m": 4.0, "seconds_median": 20.0}
    # dqn: to95 [4, never, never]; final scores [0.96, 0.80, 0.60]; no localization
    want_dq = {"runs": 3, "real_episodes": 4, "reached_95": 1, "to95_median": float("inf"), "to95_q25": 4.0,
               "to95_q75": 4.0, "final_score_median": 0.80, "final_score_q25": 0.70, "final_score_q75": 0.88,
               "final_score_min": 0.60, "seconds_median": 7.0}
    for row, want in ((ma, want_ma), (dq, want_dq)):
        for col, value in want.items():
            assert row[col] == pytest.approx(value, rel=1e-12), col
    assert pd.isna(dq["final_localization_error_median_m"])
    md = (hand_sweep / "report" / "summary.md").read_text().splitlines()
    assert md[2] == (f"| {SCENARIO} | {registry.label('model-aided')} | 3 | 3 [2–3] | 3/3 | "
                     "0.980 [0.975–0.985] | 4.00 | 20.0 |")
    assert md[3] == (f"| {SCENARIO} | {registry.label('dqn')} | 3 | not reached [4–4] | 1/3 | "
                     "0.800 [0.700–0.880] | — | 7.0 |")
    # the model-aided runs have estimates but no stored figure inputs and a scenario that is not builtin
    assert notes == ["Fig. 2 of hand not drawn: runs/hand__model-aided__seed0.json has no figure inputs "
                     "(written by an older version) and its scenario is not builtin (rebuild_figures loads it)",
                     "1 run summary without flown flights (written by an older version) left out of the flown "
                     "columns and cumulative_data.png: runs/hand__dqn__seed2.json"]
    assert f"Note: {notes[0]}." in md and f"Note: {notes[1]}." in md and "fig2_hand" not in written
    assert sorted(written) == ["cumulative_data", "curves", "fig1_hand", "flown_csv", "localization_hand",
                               "summary_csv", "summary_md"]
    # the figure is given every run (it keeps those with flown flights) and the registry's order
    assert written["cumulative_data"].read_text() == "6 runs, ['model-aided', 'dqn']"


def test_flown_table_cell_by_cell(hand_sweep):
    """The first flight's flown score and the cumulative data over the first N flights / (N x optimum),
    worked out by hand from FLOWN: the dqn run without flown flights is left out; N = 5 counts the 4 flights."""
    # catches: flown.py cumulative `np.cumsum(data) / (np.arange(1, len + 1) * optimum)` -> `/ optimum` (a sum,
    # not a share of n x the optimum), and has_flown ignored (an old summary counted as zero)
    written = make_report(hand_sweep)
    f = pd.read_csv(written["flown_csv"])
    assert list(f["method"]) == ["model-aided", "dqn"]
    # model-aided: first flights 40, 100, 160 of 200 -> 0.2, 0.5, 0.8; four flights: 600, 680, 640 of 800
    # -> 0.75, 0.85, 0.80. dqn: first 20, 60 -> 0.1, 0.3; four flights: 200, 520 of 800 -> 0.25, 0.65
    want = {"model-aided": {"runs": 3, "first_flown_score_median": 0.5, "first_flown_score_q25": 0.35,
                            "first_flown_score_q75": 0.65, "cumulative1_mean": 0.5, "cumulative1_q25": 0.35,
                            "cumulative1_q75": 0.65, "regret1_mean": 0.5, "cumulative5_mean": 0.8,
                            "cumulative5_q25": 0.775, "cumulative5_q75": 0.825, "regret5_mean": 0.2,
                            "cumulative1_flights_min": 1, "cumulative5_flights_min": 4, "cumulative5_flights_max": 4},
            "dqn": {"runs": 2, "first_flown_score_median": 0.2, "first_flown_score_q25": 0.15,
                    "first_flown_score_q75": 0.25, "cumulative1_mean": 0.2, "regret1_mean": 0.8,
                    "cumulative5_mean": 0.45, "cumulative5_q25": 0.35, "cumulative5_q75": 0.55, "regret5_mean": 0.55,
                    "cumulative5_flights_min": 4}}
    for _, row in f.iterrows():
        for col, value in want[row["method"]].items():
            assert row[col] == pytest.approx(value, rel=1e-12), (row["method"], col)
    md = (hand_sweep / "report" / "summary.md").read_text().splitlines()
    i = md.index("### What the real flights collected")
    assert md[i + 4] == ("| method | runs | first flight flown score (median [IQR]) | cumulative, N = 1 (mean [IQR]) | "
                         "regret, N = 1 | cumulative, N = 5 (mean [IQR]) | regret, N = 5 |")
    assert md[i + 6] == (f"| {registry.label('model-aided')} | 3 | 0.500 [0.350–0.650] | 0.500 [0.350–0.650] | "
                         "0.500 | 0.800 [0.775–0.825] (N = 4) | 0.200 |")
    assert md[i + 7] == (f"| {registry.label('dqn')} | 2 | 0.200 [0.150–0.250] | 0.200 [0.150–0.250] | 0.800 | "
                         "0.450 [0.350–0.550] (N = 4) | 0.550 |")
    assert f"Note: {registry.label('dqn')}: runs shorter than 5 real flights count all their flights (N = 4)." in md


def test_curves_csv_cell_by_cell(hand_sweep):
    written = make_report(hand_sweep)
    c = pd.read_csv(written["curves"])
    assert list(c.columns) == ["scenario", "method", "seed", "real_episodes", "score", "expected_data", "optimum",
                               "flown_score", "localization_error_median_m", "localization_error_max_m"]
    nan = float("nan")
    # (method, seed, episode, score, expected data, median and max localization error), files in name order
    want = [("dqn", 0, 1, 0.20, 40, nan, nan), ("dqn", 0, 2, 0.50, 100, nan, nan), ("dqn", 0, 3, 0.70, 140, nan, nan),
            ("dqn", 0, 4, 0.96, 192, nan, nan), ("dqn", 1, 1, 0.30, 60, nan, nan), ("dqn", 1, 2, 0.60, 120, nan, nan),
            ("dqn", 1, 3, 0.90, 180, nan, nan), ("dqn", 1, 4, 0.80, 160, nan, nan), ("dqn", 2, 1, 0.96, 192, nan, nan),
            ("dqn", 2, 2, 0.97, 194, nan, nan), ("dqn", 2, 3, 0.50, 100, nan, nan), ("dqn", 2, 4, 0.60, 120, nan, nan),
            ("model-aided", 0, 1, 0.50, 100, 9, 19), ("model-aided", 0, 2, 0.96, 192, 5, 12),
            ("model-aided", 0, 3, 0.97, 194, 3, 9), ("model-aided", 0, 4, 0.98, 196, 2, 6),
            ("model-aided", 1, 1, 0.90, 180, 20, 60), ("model-aided", 1, 2, 0.94, 188, 8, 20),
            ("model-aided", 1, 3, 0.96, 192, 5, 11), ("model-aided", 1, 4, 0.99, 198, 4, 12),
            ("model-aided", 2, 1, 0.96, 192, 30, 70), ("model-aided", 2, 2, 0.80, 160, 14, 30),
            ("model-aided", 2, 3, 0.95, 190, 9, 25), ("model-aided", 2, 4, 0.97, 194, 7, 16)]
    assert len(c) == len(want)
    for (_, row), (method, seed, e, score, data, med, mx) in zip(c.iterrows(), want):
        assert (row["scenario"], row["method"], row["seed"], row["real_episodes"]) == (SCENARIO, method, seed, e)
        assert row["score"] == score and row["expected_data"] == data and row["optimum"] == 200.0
        flown = FLOWN[method, seed]
        if flown is None:  # a summary without flown flights: missing, not 0
            assert pd.isna(row["flown_score"])
        else:
            assert row["flown_score"] == flown[e - 1] / 200.0
        for col, value in (("localization_error_median_m", med), ("localization_error_max_m", mx)):
            assert (pd.isna(row[col]) and value != value) or row[col] == value, (method, seed, e, col)


_OLD_FLOWN = ("note: 1 run summary without flown flights (written by an older version) left out of the flown "
              "columns and cumulative_data.png: runs/{}.json")


def _notes(out: str) -> list[str]:
    return [line for line in out.splitlines() if line.startswith("note:")]


def test_a_builtin_scenario_of_an_older_summary_gets_its_figure(tmp_path, capsys):
    """An old summary (no figure inputs) of the builtin paper scenario: Fig. 2 rebuilt from the packaged
    file; the flight right, right, up from the start (100, 100) with 50 m steps, worked out by hand."""
    from skyharvest.scenario import load_scenario

    fig = figure_inputs(load_scenario("paper"), [1, 1, 3, 0])
    assert fig["trajectory"] == [[100.0, 100.0], [150.0, 100.0], [200.0, 100.0], [200.0, 150.0], [200.0, 150.0]]
    assert fig["city_size"] == [600.0, 800.0] and fig["known"] == [True, True, False, False, False, False]
    runs = tmp_path / "sw" / "runs"
    runs.mkdir(parents=True)
    curve = [{"real_episodes": 1, "score": 0.5, "expected_data": 65.4, "actions": [1, 1, 3, 0],
              "localization_error_m": [1.0, 2.0, 3.0, 4.0]}]
    (runs / "paper__model-aided__seed0.json").write_text(json.dumps({
        "status": "ok", "run_id": "paper__model-aided__seed0", "scenario_arg": "paper", "method": "model-aided",
        "seed": 0, "optimum": 130.8, "real_episodes_to_95": None, "curve": curve,
        "localization_error_m": [1.0, 2.0, 3.0, 4.0], "estimated_positions": [[50.0, 50.0]] * 6, "seconds": 1.0}))
    assert main(["report", str(tmp_path / "sw")]) == 0
    out = capsys.readouterr().out
    assert "fig2_paper: " in out and _notes(out) == [_OLD_FLOWN.format("paper__model-aided__seed0")]
    assert (tmp_path / "sw" / "report" / "fig2_paper.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_older_summaries_of_a_scenario_file_are_drawn_only_when_asked(tmp_path, capsys):
    from conftest import write_tiny

    sc = write_tiny(tmp_path)
    runs = tmp_path / "sw" / "runs"
    runs.mkdir(parents=True)
    curve = [{"real_episodes": 1, "score": 0.5, "expected_data": 10.0, "actions": [1, 3, 2],
              "localization_error_m": [1.0, 2.0]}]
    (runs / "tiny__model-aided__seed0.json").write_text(json.dumps({
        "status": "ok", "run_id": "tiny__model-aided__seed0", "scenario_arg": sc, "method": "model-aided",
        "seed": 0, "optimum": 20.0, "real_episodes_to_95": None, "curve": curve,
        "localization_error_m": [1.0, 2.0], "estimated_positions": [[10.0, 10.0]] * 3, "seconds": 1.0}))
    assert main(["report", str(tmp_path / "sw")]) == 0
    out = capsys.readouterr().out
    assert "fig2_tiny" not in out and "its scenario is not builtin (--rebuild-figures loads it)" in out
    assert main(["report", str(tmp_path / "sw"), "--rebuild-figures"]) == 0
    out = capsys.readouterr().out
    assert "fig2_tiny: " in out and _notes(out) == [_OLD_FLOWN.format("tiny__model-aided__seed0")]


def test_localization_figure_draws_only_its_scenario():
    """figure_localization(curves, S) plots the runs of S alone: with a second scenario in the frame, the median
    and worst-node lines are S's (medians over seeds worked out by hand), the other's values appear nowhere."""
    # catches: report.py `curves["scenario"] == scenario` -> `!=` (the other scenarios' errors drawn under S's title)
    from skyharvest.experiments.report import curves_frame, figure_localization

    def run(scenario, seed, errors):
        return {"scenario_arg": scenario, "method": "model-aided", "seed": seed, "optimum": 1.0,
                "curve": [{"real_episodes": e + 1, "score": 0.5, "expected_data": 0.5, "localization_error_m": err}
                          for e, err in enumerate(errors)]}

    curves = curves_frame([run("a.toml", 0, [[4, 8, 30], [2, 3, 9]]), run("a.toml", 1, [[6, 10, 50], [4, 5, 7]]),
                           run("b.toml", 0, [[400, 800, 900], [200, 300, 999]])])
    fig = figure_localization(curves, "a.toml")
    lines = {ln.get_label(): ln.get_ydata().tolist() for ln in fig.axes[0].get_lines()}
    label = registry.label("model-aided")
    # medians over nodes: seed 0 (8, 3), seed 1 (10, 5) -> over seeds (9, 4); worst node: max (50, 9)
    assert lines == {f"{label}: median over nodes": [9.0, 4.0], f"{label}: worst node": [50.0, 9.0]}


def test_fig1_band_is_the_interquartile_range_drawn_like_the_localization_band():
    """Fig. 1's band per method spans the quartiles over seeds (pandas' linear quantiles, by hand below), in the
    method's colour and as translucent as the localization figure's band: the report's two IQR bands look alike."""
    # catches: report.py figure_curves `fill_between(..., alpha=0.2, lw=0)` -> `alpha=0.4`
    import matplotlib.colors as mcolors

    from skyharvest.experiments.report import curves_frame, figure_curves, figure_localization

    def run(seed, scores):
        return {"scenario_arg": "a.toml", "method": "model-aided", "seed": seed, "optimum": 2.0,
                "curve": [{"real_episodes": e + 1, "score": s, "expected_data": 2.0 * s, "localization_error_m": [1.0]}
                          for e, s in enumerate(scores)]}

    curves = curves_frame([run(0, [0.2, 0.6]), run(1, [0.5, 0.9]), run(2, [0.8, 1.0])])
    (band,) = figure_curves(curves, "a.toml").axes[0].collections
    ys = sorted({round(float(y), 9) for y in band.get_paths()[0].vertices[:, 1]})
    assert ys == [0.35, 0.65, 0.75, 0.95]  # episode 1: quartiles of (0.2, 0.5, 0.8); episode 2: of (0.6, 0.9, 1.0)
    (loc_band,) = figure_localization(curves, "a.toml").axes[0].collections
    assert band.get_alpha() == loc_band.get_alpha() < 1.0
    assert mcolors.to_hex(band.get_facecolor()[0], keep_alpha=False) == mcolors.to_hex(registry.color("model-aided"))
