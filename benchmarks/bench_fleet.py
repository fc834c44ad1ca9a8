"""Fleets: the yardstick (exact vs best known vs upper bound) and the fleet methods' real episodes to 95 %.

    .venv/bin/python benchmarks/bench_fleet.py [--parts yardstick,planning,dqn,iql,suite,timing]
        [--seeds 10] [--small-cases 40] [--dqn-episodes 8] [--iql-seeds 3] [--iql-episodes 300] [--suite DIR] [--suite-methods fleet-model-aided-dp:2:10,fleet-model-aided-dqn:1:4]
        [--out benchmarks/results/fleet.json]

- yardstick: on ``--small-cases`` random 2-UAV scenarios small enough for the exact joint DP (generated
  cities, random starts/ends/batteries/altitudes, 3-6 nodes), whether iterated best response finds the exact
  optimum, and the bound's gap; on fleet-paper and fleet-city the best-known plan, the upper bound, the gap
  and the oracle's time (alone).
- planning / dqn / iql: ``train`` on fleet-paper (fleet-model-aided-dp 20 real episodes, fleet-model-aided-dqn
  ``--dqn-episodes``, fleet-iql ``--iql-episodes``): real episodes to 95 % of the best-known plan per seed, median.
- suite: ``--suite-methods`` on every scenario of ``--suite`` (``skyharvest scenarios --uavs U``).
- timing: a 20-real-episode fleet-model-aided-dp run on fleet-paper, 3 runs, median wall time (alone).

Targets (docs: issue): planning >= 0.95 within 3 real episodes (median of 10 seeds), multi-agent DQN within 10,
IQL's episodes (or its score after 300) and the ratio >= 100 x; best known = exact on every small case; the
20-episode planning run <= 3 min; oracle <= 30 s. Writes the JSON atomically; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402

TARGETS = {"planning_episodes": 3, "dqn_episodes": 10, "ratio": 100.0, "run_seconds": 180.0, "oracle_seconds": 30.0}


def small_case(rng: np.random.Generator) -> dict:
    """A random 2-UAV scenario whose joint DP fits: a generated city of 3-4 x 2-3 lattice cells."""
    nx, ny = int(rng.integers(3, 5)), int(rng.integers(2, 4))
    step = 50.0
    size = [step * (nx - 1), step * (ny - 1)]
    cells = [(i * step, j * step) for i in range(nx) for j in range(ny)]
    uavs = []
    alts = [60.0, 60.0] if rng.random() < 0.5 else [55.0, 65.0]
    starts = rng.choice(len(cells), 2, replace=False)
    for u in range(2):
        s = cells[starts[u]]
        e = cells[int(rng.integers(len(cells)))]
        moves = round((abs(e[0] - s[0]) + abs(e[1] - s[1])) / step)
        battery = moves + float(rng.integers(1, 7)) / 2 + 1
        uavs.append({"start": list(s), "end": list(e), "altitude": alts[u], "step": step, "battery": battery,
                     "samples_per_step": 3})
    nodes = []
    k = int(rng.integers(3, 7))
    for i in range(k):
        nodes.append({"position": [float(rng.uniform(0, size[0])), float(rng.uniform(0, size[1]))],
                      "known": i == 0})
    return {"city": {"generator": {"size": size, "block": [30.0, 30.0], "street": 20.0, "lots": [1, 1],
                                   "seed": int(rng.integers(100)), "fill": 0.5}},
            "uavs": uavs, "nodes": nodes,
            "channel": {"tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": 0.0,
                        "los": {"alpha": 2.27, "beta_db": -30.0, "sigma_db": 1.4142135623730951},
                        "nlos": {"alpha": 3.64, "beta_db": -35.0, "sigma_db": 2.23606797749979}}}


def yardstick(n_cases: int) -> dict:
    from skyharvest.errors import ScenarioError
    from skyharvest.fleet import Fleet
    from skyharvest.fleet_planner import best_plan, iterated_best_response, joint_optimum, upper_bound
    from skyharvest.scenario import load_scenario, scenario_from_dict

    rng = np.random.default_rng(2021)
    cases, tried = [], 0
    while len(cases) < n_cases and tried < 20 * n_cases:
        tried += 1
        try:
            sc = scenario_from_dict(small_case(rng))
        except ScenarioError:
            continue  # a node inside a building, an unreachable end: draw again
        fleet = Fleet.from_scenario(sc)
        exact, _ = joint_optimum(fleet)
        ibr_alone, _ = iterated_best_response(fleet)
        known = best_plan(fleet, exact=False)  # what a fleet too big for the exact DP gets
        ibr, ub = known.best_expected_data, known.upper_bound
        cases.append({"exact": exact, "best_known": ibr, "upper_bound": ub, "ibr_alone": ibr_alone,
                      "ibr_alone_equal": bool(abs(ibr_alone - exact) <= 1e-9 * max(1.0, exact)),
                      "equal": bool(abs(ibr - exact) <= 1e-9 * max(1.0, exact)),
                      "bound_holds": bool(ub >= exact - 1e-9), "bound_gap": (ub - exact) / exact})
    out = {"small_cases": len(cases), "best_known_equals_exact": sum(c["equal"] for c in cases),
           "best_response_alone_equals_exact": sum(c["ibr_alone_equal"] for c in cases),
           "bound_holds": sum(c["bound_holds"] for c in cases),
           "bound_gap_median": float(np.median([c["bound_gap"] for c in cases])) if cases else None,
           "worst_best_known_over_exact": float(min(c["best_known"] / c["exact"] for c in cases)) if cases else None,
           "builtin": {}}
    for name in ("fleet-paper", "fleet-city"):
        t = time.perf_counter()
        fleet = Fleet.from_scenario(load_scenario(name))
        plan = best_plan(fleet)
        seconds = time.perf_counter() - t
        solo = float(upper_bound(fleet, 0))
        out["builtin"][name] = {"best_known": plan.best_expected_data, "upper_bound": plan.upper_bound,
                                "sum_of_solo_optima": solo, "exact": plan.exact,
                                "gap": 1 - plan.best_expected_data / plan.upper_bound, "oracle_seconds": seconds}
        print(name, out["builtin"][name], flush=True)
    print({k: v for k, v in out.items() if k != "builtin"}, flush=True)
    return out


def one_run(scenario: str, method: str, seed: int, episodes: int) -> dict:
    import torch

    from skyharvest.agents.train import train

    torch.set_num_threads(1)
    t = time.perf_counter()
    res = train(scenario, method, seed, episodes)
    scores = [c["score"] for c in res.curve]
    return {"scenario": str(scenario), "method": method, "seed": seed, "scores": scores,
            "flown_scores": [c["flown_score"] for c in res.curve], "real_episodes_to_95": res.real_episodes_to_95,
            "for_good_95": next((i + 1 for i in range(len(scores)) if min(scores[i:]) >= 0.95), None),
            "seconds": time.perf_counter() - t, "optimum": res.optimum, "exact": res.exact}


def runs(scenario, method, seeds, episodes, jobs) -> list[dict]:
    from joblib import Parallel, delayed

    out = Parallel(n_jobs=jobs)(delayed(one_run)(scenario, method, s, episodes) for s in seeds)
    eps = [r["real_episodes_to_95"] for r in out]
    print(method, scenario, "episodes to 95 %:", eps, flush=True)
    return out


def summary(rs: list[dict], cap: int) -> dict:
    eps = [r["real_episodes_to_95"] if r["real_episodes_to_95"] is not None else np.inf for r in rs]
    med = float(np.median(eps))
    return {"runs": len(rs), "median_real_episodes_to_95": med if np.isfinite(med) else None,
            "reached": int(np.isfinite(eps).sum()), "episodes_flown": cap,
            "median_final_score": float(np.median([r["scores"][-1] for r in rs])),
            "median_first_flown_score": float(np.median([r["flown_scores"][0] for r in rs]))}


def figure(result: dict, out: Path) -> None:
    """Score against real episodes on fleet-paper (median and IQR over seeds), log x axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from skyharvest.agents import registry

    fig, ax = plt.subplots(figsize=(7, 4))
    for key, method in (("planning", "fleet-model-aided-dp"), ("dqn", "fleet-model-aided-dqn"), ("iql", "fleet-iql")):
        if key not in result:
            continue
        scores = np.array([r["scores"] for r in result[key]["runs"]])
        x = np.arange(1, scores.shape[1] + 1)
        q = np.percentile(scores, [25, 50, 75], axis=0)
        ax.plot(x, q[1], color=registry.color(method), label=f"{registry.label(method)} ({len(scores)} seeds)")
        ax.fill_between(x, q[0], q[2], color=registry.color(method), alpha=0.25)
    ax.axhline(0.95, color="grey", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("real episodes")
    ax.set_ylabel("score (over the best-known joint plan)")
    ax.set_title("fleet-paper: 3 UAVs, 10 nodes (3 anchors)", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    harness.write_file(out, lambda tmp: fig.savefig(tmp, format="png", dpi=120), overwrite=True)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="yardstick,planning,dqn,iql,timing")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--small-cases", type=int, default=40)
    ap.add_argument("--dqn-episodes", type=int, default=8)
    ap.add_argument("--iql-seeds", type=int, default=3)
    ap.add_argument("--iql-episodes", type=int, default=300)
    ap.add_argument("--suite", default=None)
    ap.add_argument("--suite-methods", default="fleet-model-aided-dp:2:10,fleet-model-aided-dqn:1:4",
                    help="METHOD:SEEDS:EPISODES,... run on every scenario of --suite")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(HERE / "results" / "fleet.json"))
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    path = Path(args.out)
    result = json.loads(path.read_text()) if path.exists() else {}  # parts run earlier are kept
    result.update(harness.header("fleet"))
    result["targets"] = TARGETS
    seeds = list(range(args.seeds))
    if "yardstick" in parts:
        result["yardstick"] = yardstick(args.small_cases)
    if "planning" in parts:
        rs = runs("fleet-paper", "fleet-model-aided-dp", seeds, 20, args.jobs)
        result["planning"] = {"summary": summary(rs, 20), "runs": rs}
    if "dqn" in parts:
        rs = runs("fleet-paper", "fleet-model-aided-dqn", seeds, args.dqn_episodes, args.jobs)
        result["dqn"] = {"summary": summary(rs, args.dqn_episodes), "runs": rs}
    if "iql" in parts:
        rs = runs("fleet-paper", "fleet-iql", list(range(args.iql_seeds)), args.iql_episodes, args.jobs)
        result["iql"] = {"summary": summary(rs, args.iql_episodes), "runs": rs}
    if "suite" in parts and args.suite:
        files = sorted(Path(args.suite).glob("*.toml"))
        result.setdefault("suite", {})["suite"] = args.suite
        for item in args.suite_methods.split(","):
            method, n_seeds, eps = item.split(":")
            from joblib import Parallel, delayed

            rs = Parallel(n_jobs=args.jobs)(delayed(one_run)(str(f), method, s, int(eps))  # every (scenario, seed)
                                            for f in files for s in range(int(n_seeds)))
            print(method, "suite episodes to 95 %:", [r["real_episodes_to_95"] for r in rs], flush=True)
            result["suite"][method] = {"summary": summary(rs, int(eps)), "runs": rs}
            harness.write_json(path, result, overwrite=True)  # each method's runs kept as soon as they are done
    if "timing" in parts:
        times = [one_run("fleet-paper", "fleet-model-aided-dp", 100 + i, 20)["seconds"] for i in range(3)]
        result["timing"] = {"planning_20_episodes_seconds": times, "median": float(np.median(times))}
        print("timing", result["timing"], flush=True)
    if "figure" in parts:
        figure(result, HERE.parent / "docs" / "figures" / "fleet-curves.png")
    if "planning" in result and "iql" in result:
        p = result["planning"]["summary"]["median_real_episodes_to_95"]
        q = result["iql"]["summary"]["median_real_episodes_to_95"]
        result["ratio"] = {"iql_over_planning": (q / p) if (p and q) else None,
                           "lower_bound_if_iql_never_reached": (args.iql_episodes / p) if p and q is None else None}
    harness.write_json(path, result, overwrite=True)


if __name__ == "__main__":
    main()
