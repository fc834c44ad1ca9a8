"""Localization from imported measurement campaigns on the paper scenario (issue 10's target).

    .venv/bin/python benchmarks/bench_campaign.py [--seeds 10] [--flights 5]

For each seed s, three campaigns are written as CSV files (docs/model.md section 11) and read back with
``read_campaign``, then learned from with ``run_pipeline(scenario, 0, seed, log=campaign)`` (no flight):

1. ``exported``: the measurements of 5 random safe flights (seed s), exported and imported; learned with
   seed s (must equal flying them: the round trip is exact) and with another learner seed (1000 + s).
2. ``off-lattice``: as many measurement points as the 5 flights had, drawn uniformly over the map (none
   on the lattice), each measured S times from the channel formula with i.i.d. shadowing, written here
   from the formula rather than by the simulator.

Targets: median localization error <= 3 m and worst <= 10 m over every unknown node and seed. Prints a
markdown table and writes ``benchmarks/results/campaign.json`` atomically; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

RESULTS = harness.RESULTS
TARGETS = {"median_error_m": 3.0, "worst_error_m": 10.0}


def off_lattice_campaign(scenario, n_points: int, rng: np.random.Generator, path: Path) -> None:
    """CSV rows at uniform random points, gains from g = beta - 10 alpha log10(d) + N(0, sigma^2)."""
    lx, ly = scenario.city.size
    h, S = scenario.uav.altitude, scenario.uav.samples_per_step
    xy = rng.uniform([0, 0], [lx, ly], (n_points, 2))
    nodes = scenario.nodes_xy
    uav = np.column_stack([xy, np.full(n_points, h)])
    los = scenario.los_index.los_matrix(uav, np.column_stack([nodes, np.full(len(nodes), scenario.node_height)]))
    d = np.sqrt(((xy[:, None] - nodes[None]) ** 2).sum(-1) + (h - scenario.node_height) ** 2)
    c = scenario.spec.channel
    par = {k: np.where(los, getattr(c.los, k), getattr(c.nlos, k)) for k in ("alpha", "beta_db", "sigma_db")}
    mean = par["beta_db"] - 10 * par["alpha"] * np.log10(d)
    lines = ["flight,x,y,node,gain_db,z"]
    for u in range(n_points):
        x, y = (float(v) for v in xy[u])
        for _ in range(S):
            g = (mean[u] + par["sigma_db"][u] * rng.standard_normal(len(nodes))).tolist()
            lines += [f"{u * 5 // n_points},{x!r},{y!r},{k},{g[k]!r},{float(h)!r}" for k in range(len(nodes))]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--flights", type=int, default=5)
    args = ap.parse_args()

    from skyharvest.learn.campaign import read_campaign, write_campaign
    from skyharvest.learn.pipeline import run_pipeline
    from skyharvest.scenario import load_scenario

    scenario = load_scenario("paper")
    world = scenario.world()
    rows = {"exported": [], "exported-other-seed": [], "off-lattice": []}
    same_as_flying = []
    with tempfile.TemporaryDirectory() as tmp:
        for s in range(args.seeds):
            t0 = time.perf_counter()
            flown = run_pipeline(scenario, args.flights, s, true_world=world)
            path = write_campaign(flown.log, Path(tmp) / f"c{s}.csv", scenario.uav.altitude)
            camp = read_campaign(path, scenario)
            for key, seed in (("exported", s), ("exported-other-seed", 1000 + s)):
                res = run_pipeline(scenario, 0, seed, log=camp, true_world=world)
                rows[key].append({"seed": s, "learner_seed": seed,
                                  "errors_m": [float(e.error_m) for e in res.report.estimates],
                                  "seconds": float(res.report.seconds)})
                if key == "exported":
                    same_as_flying.append([e.position.tolist() for e in res.report.estimates]
                                          == [e.position.tolist() for e in flown.report.estimates])
            n_points = len(np.unique(camp.uav_xy, axis=0))
            off = Path(tmp) / f"off{s}.csv"
            off_lattice_campaign(scenario, n_points, np.random.default_rng([s, 77]), off)
            res = run_pipeline(scenario, 0, s, log=read_campaign(off, scenario), true_world=world)
            rows["off-lattice"].append({"seed": s, "points": n_points,
                                        "errors_m": [float(e.error_m) for e in res.report.estimates],
                                        "seconds": float(res.report.seconds)})
            print(f"seed {s}: {time.perf_counter() - t0:.1f} s", flush=True)
    summary = {}
    for key, rs in rows.items():
        errs = np.concatenate([r["errors_m"] for r in rs])
        summary[key] = {"estimates": len(errs), "median_error_m": float(np.median(errs)),
                        "worst_error_m": float(errs.max()), "beyond_10_m": int((errs > 10).sum())}
    out = {**harness.header("campaign"), "cpus": os.cpu_count(), "seeds": args.seeds, "flights": args.flights,
           "targets": TARGETS, "import_equals_flying": all(same_as_flying), "summary": summary, "runs": rows}
    harness.write_json(RESULTS / "campaign.json", out, overwrite=True)
    print("\n| campaign | estimates | median error (m) | worst error (m) | > 10 m |\n|---|---:|---:|---:|---:|")
    for key, v in summary.items():
        print(f"| {key} | {v['estimates']} | {v['median_error_m']:.2f} | {v['worst_error_m']:.2f} | "
              f"{v['beyond_10_m']} |")
    print(f"import with the same seed equals flying: {all(same_as_flying)} (targets: median <= 3 m, worst <= 10 m)")


if __name__ == "__main__":
    main()
