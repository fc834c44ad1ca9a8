"""The generalization benchmark's pure summaries (benchmarks/bench_summary.py) on hand-made run dicts."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


bs = _load("bench_summary")


def run(rid, scores, **extra_per_episode):
    curve = [{"real_episodes": i + 1, "score": s} for i, s in enumerate(scores)]
    for key, values in extra_per_episode.items():
        for c, v in zip(curve, values):
            if v is not ...:
                c[key] = v
    return {"run": rid, "curve": curve}


def test_relapse_then_recovery():
    r = run("a/seed0", [0.96, 0.89, 0.97])
    assert bs.for_good(r) == 3
    assert bs.first_reached(r) == 1
    assert bs.relapse(r) == pytest.approx(0.89)


@pytest.mark.parametrize("scores, good, first, lowest", [
    ([0.5, 0.8, 0.9], None, None, None),          # never reached
    ([0.5, 0.8, 0.95], 3, 3, None),               # reached at the last episode: nothing after it
    ([0.97], 1, 1, None),                         # one episode
    ([0.96, 0.98, 0.99], 1, 1, 0.98),             # never relapses: lowest later score, above 0.95
    ([0.96, 0.99, 0.90], None, 1, 0.90),          # ends below 0.95: not for good
    ([0.2, 0.95, 0.949, 0.96], 4, 2, 0.949),      # exactly at the threshold counts; 0.949 is a relapse
])
def test_for_good_and_relapse_edge_cases(scores, good, first, lowest):
    r = run("x", scores)
    assert bs.for_good(r) == good
    assert bs.first_reached(r) == first
    assert bs.relapse(r) == (None if lowest is None else pytest.approx(lowest))


def test_for_good_agrees_with_the_package_definition():
    from skyharvest.agents.evaluate import real_episodes_to

    for scores in ([0.96, 0.89, 0.97], [0.1, 0.96, 0.97], [0.99, 0.5], [0.95, 0.95], [0.2]):
        assert bs.for_good(run("x", scores)) == real_episodes_to(scores, 0.95)


def test_for_good_within_rates_and_failures():
    runs = [run("a", [0.96, 0.97]), run("b", [0.5, 0.6, 0.96, 0.97]), run("c", [0.5] * 4 + [0.99]),
            run("d", [0.5, 0.6]), run("e", [0.96, 0.89, 0.97])]
    w = bs.for_good_within(runs, (3, 10))
    assert w["3"] == {"rate": 0.6, "runs_ok": 3, "runs": 5, "failures": ["c", "d"]}  # e: for good at 3
    assert w["10"]["rate"] == pytest.approx(0.8) and w["10"]["failures"] == ["d"]
    assert bs.for_good_within([], (3,))["3"]["rate"] is None


def test_relapse_summary_counts_and_worst_run():
    runs = [run("a", [0.96, 0.89, 0.97]), run("b", [0.96, 0.93, 0.99]), run("c", [0.96, 0.97]),
            run("d", [0.5, 0.6]), run("e", [0.5, 0.96])]
    s = bs.relapse_summary(runs)
    assert s["deepest"] == pytest.approx(0.89) and s["deepest_run"] == "a"
    assert s["runs_below_95"] == 2 and s["runs_below_90"] == 1 and s["relapsed"] == ["a", "b"]
    assert s["runs_reached"] == 4 and s["runs_with_later_evaluations"] == 3 and s["runs"] == 5
    none = bs.relapse_summary([run("d", [0.5]), run("e", [0.2, 0.96])])
    assert none["deepest"] is None and none["deepest_run"] is None and none["runs_below_90"] == 0


def test_sim_convergence_rate_failures_and_missing_keys():
    runs = [run("a", [0.9, 0.96, 0.97], sim_gap=[0.0, 0.04, 0.001], sim_converged=[True, False, True]),
            run("b", [0.9, 0.96], sim_gap=[0.0, ...], sim_converged=[True, ...]),  # 2nd episode without keys
            run("c", [0.9, 0.97])]  # no sim keys at all (older runs)
    s = bs.sim_convergence(runs)
    assert s["episodes"] == 4 and s["converged"] == 3 and s["rate"] == pytest.approx(0.75)
    assert s["failed"] == [{"run": "a", "real_episodes": 2, "sim_gap": 0.04}]
    assert s["runs_with_keys"] == 2 and s["runs"] == 3 and s["sim_gap_max"] == pytest.approx(0.04)
    missing = bs.sim_convergence([run("c", [0.9, 0.97])])
    assert missing["rate"] is None and missing["episodes"] == 0 and missing["failed"] == []
    assert missing["sim_gap_max"] is None
    # a non-boolean sim_converged (null, 0/1) is not counted as a verdict
    odd = bs.sim_convergence([run("d", [0.9, 0.9], sim_converged=[None, 1])])
    assert odd["rate"] is None


def test_calibration_coverage_gross_and_median():
    rows = [{"scenario": "s0_000", "seed": 0, "errors_m": [1.0, 5.0, 40.0], "radius90_m": [2.0, 4.0, 10.0]},
            {"scenario": "s0_001", "seed": 1, "errors_m": [3.0, 2.0], "radius90_m": [3.0, None]}]
    c = bs.calibration(rows)
    assert c["available"] and c["estimates"] == 4 and c["missing_radius"] == 1
    assert c["covered"] == 2 and c["coverage"] == pytest.approx(0.5)  # 1 <= 2 and 3 <= 3 (boundary counts)
    assert c["gross"] == 1 and c["gross_estimates"] == [  # 40 > 3 * 10 + 5; 5 > 4 but not > 17
        {"scenario": "s0_000", "seed": 0, "estimate": 2, "error_m": 40.0, "radius90_m": 10.0}]
    assert c["radius90_median_m"] == pytest.approx(3.5)
    edge = bs.calibration([{"errors_m": [35.0], "radius90_m": [10.0]}])  # exactly 3 r + 5: not gross
    assert edge["gross"] == 0 and edge["coverage"] == 0.0


def test_calibration_without_radii_is_null():
    for rows in ([{"errors_m": [1.0, 2.0], "radius90_m": [None, None]}], [{"errors_m": [1.0]}], []):
        c = bs.calibration(rows)
        assert not c["available"] and c["coverage"] is None and c["gross"] is None
        assert c["radius90_median_m"] is None


def test_final_estimates_of_runs():
    with_r = {"run": "a", "seed": 0, "scenario_stem": "s0_000", "localization_error_m": [1.0, 9.0],
              "curve": [{"real_episodes": 1, "score": 1.0, "radius90_m": [2.0, 3.0]}]}
    without = {"run": "b", "seed": 1, "localization_error_m": [1.0], "curve": [{"real_episodes": 1, "score": 1.0}]}
    dqn = {"run": "c", "seed": 0, "localization_error_m": None, "curve": [{"real_episodes": 1, "score": 1.0}]}
    rows = bs.run_final_estimates([with_r, without, dqn])
    assert [r["run"] for r in rows] == ["a", "b"] and rows[1]["radius90_m"] is None
    c = bs.calibration(rows)
    assert c["estimates"] == 2 and c["missing_radius"] == 1 and c["coverage"] == 0.5 and c["gross"] == 0


def test_method_extras_and_target_table():
    ma = [run("a", [0.9, 0.96, 0.89, 0.97], sim_converged=[True, True, False, True], sim_gap=[0, 0, 0.1, 0]),
          run("b", [0.96, 0.97, 0.98, 0.99], sim_converged=[True] * 4)]
    dp = [run("c", [0.5, 0.96, 0.97]), run("d", [0.99, 0.99, 0.99])]
    methods = {"model-aided-dp": bs.method_extras("model-aided-dp", dp), "model-aided": bs.method_extras("model-aided", ma)}
    assert set(methods["model-aided-dp"]["for_good_within"]) == {"3"} and "sim" not in methods["model-aided-dp"]
    assert set(methods["model-aided"]["for_good_within"]) == {"3", "10"}
    assert methods["model-aided"]["sim"]["rate"] == pytest.approx(7 / 8)
    assert methods["model-aided"]["relapse"]["deepest_run"] == "a"
    json.dumps(methods)  # the summary goes into a JSON file as is
    loc = bs.calibration([{"errors_m": [1.0] * 9 + [50.0], "radius90_m": [2.0] * 10}])
    rows = bs.target_rows(methods, loc)
    text = bs.markdown_table(rows)
    assert text.startswith("| target | measured | met |")
    by_target = {t: (m, ok) for t, m, ok in rows}
    dp3 = by_target["planning: >= 0.95 for good within 3 real episodes in >= 97% of runs"]
    assert dp3 == ("100.0 % (2/2)", "yes")
    relapse = by_target["model-aided DQN: no run below 0.90 after first reaching 0.95"]
    assert relapse[1] == "**NO**" and "0.890 (a)" in relapse[0]
    sim = next(v for t, v in by_target.items() if "learned-world greedy" in t)
    assert sim[1] == "**NO**" and "a@3" in sim[0]
    cover = next(v for t, v in by_target.items() if t.startswith("localization") and "coverage" in t)
    assert cover == ("90.0 % (9/10)", "yes")
    gross = next(v for t, v in by_target.items() if t.startswith("localization") and "3 x radius90" in t)
    assert gross == ("1", "**NO**")


def test_target_table_with_nothing_recorded():
    ma = [run("a", [0.96])]
    methods = {"model-aided": bs.method_extras("model-aided", ma)}
    rows = bs.target_rows(methods, bs.calibration([{"errors_m": [1.0], "radius90_m": [None]}]))
    verdicts = {t: ok for t, _, ok in rows}
    assert verdicts["model-aided DQN: no run below 0.90 after first reaching 0.95"] == "n/a"
    assert next(ok for t, ok in verdicts.items() if "learned-world greedy" in t) == "n/a"
    assert next(ok for t, ok in verdicts.items() if "coverage" in t) == "n/a"


def test_raytraced_variant_keys_and_event_merge(tmp_path):
    gen = _load("generalization")
    toml = """[city]
file = "s0_000.city.json"

[uav]
start = [10.0, 20.0]
end = [10.0, 20.0]
altitude = 60.0
step = 40.0
battery = 20.0
samples_per_step = 5

[channel]
tx_power_dbm = 20.0
noise_dbm = -80.0
node_height = 0.0
los = { alpha = 2.1, beta_db = -31.0, sigma_db = 1.5 }
nlos = { alpha = 3.1, beta_db = -36.0, sigma_db = 2.5 }

[[nodes]]
position = [5.0, 5.0]
known = true
"""
    raw, meta = gen.raytraced_variant(toml, samples=10_000)
    ch = raw["channel"]
    assert ch["model"] == "raytraced" and ch["los"] == {"sigma_db": 1.5} and ch["nlos"] == {"sigma_db": 2.5}
    assert ch["node_height"] == 0.1 and meta["node_height_raised_from_0"] and ch["raytracing"]["samples"] == 10_000
    assert "cell_size" not in ch["raytracing"] and ch["raytracing"]["frequency_ghz"] == 2.4
    import tomllib

    assert tomllib.loads(gen._toml(raw)) == raw  # the writer round-trips
    # sim keys from events.jsonl fill the curve entries that lack them, and nothing else
    work = tmp_path / "work" / "r1"
    work.mkdir(parents=True)
    (work / "events.jsonl").write_text(
        json.dumps({"real_episodes": 1, "sim_gap": 0.01, "sim_converged": True}) + "\n"
        + json.dumps({"real_episodes": 2, "sim_gap": 0.2, "sim_converged": False}) + "\nnot json\n")
    runs = [{"run_id": "r1", "curve": [{"real_episodes": 1, "score": 1.0, "sim_converged": False},
                                       {"real_episodes": 2, "score": 1.0}]},
            {"run_id": "absent", "curve": [{"real_episodes": 1, "score": 1.0}]}]
    gen.attach_events(runs, tmp_path)
    assert runs[0]["curve"][0] == {"real_episodes": 1, "score": 1.0, "sim_converged": False, "sim_gap": 0.01}
    assert runs[0]["curve"][1]["sim_converged"] is False and runs[0]["curve"][1]["sim_gap"] == 0.2
    assert "sim_gap" not in runs[1]["curve"][0]
