"""Compute budget of the scenario suite (issue 8): lattice sizes, world-build and DP times over a suite.

    .venv/bin/python benchmarks/suite_budget.py [--n 30] [--seed 0]

Writes the suite to a temporary directory with ``skyharvest scenarios``' own writer, loads every file with
``load_scenario`` (the user's path), and measures per scenario: lattice positions, unique measurement points,
K, the true-world build (``scenario.world()``, after one warm-up build so the numba JIT is not counted; the
LoS index is rebuilt every time), the DP optimum, and for the anchors beside a tall building the fraction
of measurement points they see in NLoS. Targets: lattice <= 300 positions, world build well under 1 s
(we ask <= 0.5 s for the worst scenario). Writes ``benchmarks/results/suite.json`` atomically; timings
are wall clock on whatever else the machine runs, nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

RESULTS = harness.RESULTS
TARGETS = {"max_lattice_positions": 300, "max_world_build_s": 0.5}
QUANTILES = ("min", "median", "p90", "max")


def _quantiles(values) -> dict:
    return harness.quantiles(values, QUANTILES)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=RESULTS / "suite.json")
    args = ap.parse_args(argv)

    from skyharvest.experiments.suite import write_suite
    from skyharvest.planner import optimal_plan
    from skyharvest.scenario import load_scenario

    load_scenario("paper").world()  # warm the numba JIT / cache once
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        suite = write_suite(tmp, args.n, args.seed)
        write_s = time.perf_counter() - t0
        for s in suite:
            t = time.perf_counter()
            sc = load_scenario(Path(tmp) / f"{s.stem}.toml")
            load_s = time.perf_counter() - t
            t = time.perf_counter()
            world = sc.world()
            build_s = time.perf_counter() - t
            t = time.perf_counter()
            plan = optimal_plan(world)
            dp_s = time.perf_counter() - t
            beside = s.params["beside_anchor"]
            rows.append({
                "index": s.index, "tags": list(s.tags), "lattice_positions": world.lattice.n,
                "points": len(world.points_xy), "nodes": world.n_nodes, "buildings": len(sc.city.boxes),
                "battery": sc.uav.battery, "samples_per_step": sc.uav.samples_per_step,
                "load_s": load_s, "world_build_s": build_s, "dp_s": dp_s, "optimum": plan.expected_data,
                "beside_anchor_nlos_fraction":
                    None if beside is None else float(1 - world.los[:, beside["node"]].mean()),
                "nlos_fraction_all_nodes": float(1 - world.los.mean()),
            })
    summary = {k: _quantiles([r[k] for r in rows]) for k in
               ("lattice_positions", "points", "nodes", "buildings", "world_build_s", "dp_s", "load_s")}
    beside = [r["beside_anchor_nlos_fraction"] for r in rows if r["beside_anchor_nlos_fraction"] is not None]
    summary["beside_anchor_nlos_fraction"] = _quantiles(beside) if beside else None
    summary["nlos_fraction_all_nodes"] = _quantiles([r["nlos_fraction_all_nodes"] for r in rows])
    tags = {}
    for r in rows:
        for t in r["tags"]:
            tags[t] = tags.get(t, 0) + 1
    result = {
        **harness.header("suite_budget", argv, machine_extra={"python": sys.version.split()[0],
                                                              "load_avg_1m": os.getloadavg()[0]}),
        "n": args.n, "seed": args.seed, "write_suite_s": write_s, "targets": TARGETS, "tags": tags,
        "met": {"max_lattice_positions": summary["lattice_positions"]["max"] <= TARGETS["max_lattice_positions"],
                "max_world_build_s": summary["world_build_s"]["max"] <= TARGETS["max_world_build_s"]},
        "summary": summary, "scenarios": rows,
    }
    harness.write_json(args.out, result, overwrite=True)
    print(f"suite seed {args.seed}, {args.n} scenarios (written in {write_s:.2f} s); tags {tags}")
    print("| measure | min | median | p90 | max |\n|---|---:|---:|---:|---:|")
    for k, q in summary.items():
        if q is not None:
            print(f"| {k} | " + " | ".join(f"{q[x]:.4g}" for x in ("min", "median", "p90", "max")) + " |")
    print(f"targets met: {result['met']}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
