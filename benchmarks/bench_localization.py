"""Channel learning and node localization on the paper scenario (paper section IV-A), against the targets.

    .venv/bin/python benchmarks/bench_localization.py [--seeds 10] [--flights 5] [--quick] [--no-ablation]

1. Main: for each seed, ``run_pipeline``: 5 real episodes in the true world with a seeded uniformly random
   safe policy, the channel and every unknown node learned jointly (``learn/joint.py``); then the paper's
   anchors-only recipe on the same logs for comparison. Targets (of the joint default):
   median localization error <= 3 m and worst <= 10 m over all unknown nodes and seeds; channel RMSE
   (docs/model.md section 8: every sample point of the lattice steps x every true node, LoS / NLoS apart)
   <= 0.5 dB LoS and <= 1.0 dB NLoS (checked on the worst seed); learning + localization <= 10 s wall per
   seed (worst seed; flying and evaluation excluded).
2. Error against the number of flights (1, 2, 5, 10), same seeds; plotted to
   ``benchmarks/results/localization_vs_flights.png``.
3. Ablation of the design choices on the main run's logs (``--no-ablation`` skips it): channel network
   variants (Adam instead of L-BFGS, raw distance instead of log-distance, no roughness prior, two
   initialisations) and localization variants (exact objective in the coarse scan, no zoom, and a plain
   PSO started uniformly over the map with no scan at all).

Prints markdown tables and writes ``benchmarks/results/localization.json`` atomically. Timings are wall
clock (``time.perf_counter``) on whatever else the machine is running; nothing is asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

RESULTS = harness.RESULTS
TARGETS = {"median_error_m": 3.0, "worst_error_m": 10.0, "rmse_los_db": 0.5, "rmse_nlos_db": 1.0,
           "seconds_per_seed": 10.0}


def _row(res) -> dict:
    r = res.report
    return {"errors_m": {int(e.node): float(e.error_m) for e in r.estimates},
            "estimates": {int(e.node): [float(v) for v in e.position] for e in r.estimates},
            "rmse_los_db": r.channel_rmse_db["los"], "rmse_nlos_db": r.channel_rmse_db["nlos"],
            "seconds": float(r.seconds), "measurements": int(r.measurements),
            "uncertainty_m": {int(e.node): float(e.uncertainty_m) for e in r.estimates},
            "joint_rounds": int(r.channel_info.get("joint", {}).get("rounds", 1)),
            "channel_iterations": int(r.channel_info.get("iterations", 0))}


def _summary(rows: list[dict]) -> dict:
    errs = np.array([e for r in rows for e in r["errors_m"].values()])
    los = np.array([r["rmse_los_db"] for r in rows])
    nlos = np.array([r["rmse_nlos_db"] for r in rows])
    sec = np.array([r["seconds"] for r in rows])
    return {"median_error_m": float(np.median(errs)), "worst_error_m": float(errs.max()),
            "p90_error_m": float(np.percentile(errs, 90)),
            "rmse_los_db_median": float(np.median(los)), "rmse_los_db_worst": float(los.max()),
            "rmse_nlos_db_median": float(np.median(nlos)), "rmse_nlos_db_worst": float(nlos.max()),
            "seconds_median": float(np.median(sec)), "seconds_worst": float(sec.max()),
            "n_errors": int(len(errs)), "n_seeds": len(rows)}


def run_main(sc, world, seeds, flights):
    from skyharvest.learn.pipeline import run_pipeline

    rows, logs = [], []
    for s in seeds:
        res = run_pipeline(sc, flights, s, true_world=world)
        row = _row(res)
        rows.append(row)
        logs.append(res.log)
        errs = ", ".join(f"{e:.2f}" for e in row["errors_m"].values())
        print(f"  seed {s}: errors [{errs}] m, RMSE LoS {row['rmse_los_db']:.3f} / NLoS {row['rmse_nlos_db']:.3f} dB,"
              f" learn + localize {row['seconds']:.2f} s ({row['joint_rounds']} rounds)", flush=True)
    return rows, logs


def run_anchors_only(sc, world, seeds, logs):
    """The paper's recipe (channel from the anchors only, eq. 18 exactly) on the main run's logs."""
    from skyharvest.learn.joint import JointConfig
    from skyharvest.learn.pipeline import run_pipeline
    from skyharvest.learn.learner import LearningConfig

    cfg = LearningConfig(joint=JointConfig(joint=False))
    return [_row(run_pipeline(sc, 0, s, log=log, config=cfg, true_world=world)) for s, log in zip(seeds, logs)]


def recipe_table(joint: dict, paper: dict) -> str:
    lines = ["| recipe | median / p90 / worst error [m] | RMSE LoS median / worst [dB] | RMSE NLoS median / worst [dB] |"
             " learn + localize worst [s] |", "|---|---:|---:|---:|---:|"]
    for name, s in (("joint (default)", joint), ("anchors only (the paper's)", paper)):
        lines.append(f"| {name} | {s['median_error_m']:.2f} / {s['p90_error_m']:.2f} / {s['worst_error_m']:.2f} | "
                     f"{s['rmse_los_db_median']:.3f} / {s['rmse_los_db_worst']:.3f} | "
                     f"{s['rmse_nlos_db_median']:.3f} / {s['rmse_nlos_db_worst']:.3f} | {s['seconds_worst']:.2f} |")
    return "\n".join(lines)


def main_table(seeds, rows, s: dict) -> str:
    nodes = list(rows[0]["errors_m"])
    head = "| seed | " + " | ".join(f"node {k} error [m]" for k in nodes) + \
        " | RMSE LoS [dB] | RMSE NLoS [dB] | learn + localize [s] |"
    lines = [head, "|" + "---:|" * (len(nodes) + 4)]
    for seed, r in zip(seeds, rows):
        lines.append(f"| {seed} | " + " | ".join(f"{r['errors_m'][k]:.2f}" for k in nodes) +
                     f" | {r['rmse_los_db']:.3f} | {r['rmse_nlos_db']:.3f} | {r['seconds']:.2f} |")
    return "\n".join(lines)


def targets_table(s: dict) -> tuple[str, dict]:
    checks = [
        ("median localization error (all unknown nodes, all seeds)", s["median_error_m"], "m", "median_error_m"),
        ("worst localization error", s["worst_error_m"], "m", "worst_error_m"),
        ("channel RMSE LoS (worst seed)", s["rmse_los_db_worst"], "dB", "rmse_los_db"),
        ("channel RMSE NLoS (worst seed)", s["rmse_nlos_db_worst"], "dB", "rmse_nlos_db"),
        ("learning + localization wall time (worst seed)", s["seconds_worst"], "s", "seconds_per_seed"),
    ]
    lines = ["| metric | measured | target | status |", "|---|---:|---:|:---:|"]
    ok = {}
    for name, v, unit, key in checks:
        ok[key] = bool(v <= TARGETS[key])
        lines.append(f"| {name} | {v:.3f} {unit} | <= {TARGETS[key]:g} {unit} | {'ok' if ok[key] else '**MISS**'} |")
    lines.append(f"| (medians: RMSE LoS {s['rmse_los_db_median']:.3f} dB, NLoS {s['rmse_nlos_db_median']:.3f} dB, "
                 f"time {s['seconds_median']:.2f} s; 90th percentile error {s['p90_error_m']:.2f} m) | | | |")
    return "\n".join(lines), ok


def run_sweep(sc, world, seeds, counts, main_flights, main_rows):
    from skyharvest.learn.pipeline import run_pipeline

    out = {}
    for n in counts:
        if n == main_flights:
            rows = main_rows
        else:
            rows = []
            for s in seeds:
                rows.append(_row(run_pipeline(sc, n, s, true_world=world)))
        out[n] = {"rows": rows, "summary": _summary(rows)}
        m = out[n]["summary"]
        print(f"  {n} flights: median {m['median_error_m']:.2f} m, worst {m['worst_error_m']:.2f} m, "
              f"RMSE LoS {m['rmse_los_db_median']:.3f} / NLoS {m['rmse_nlos_db_median']:.3f} dB (medians), "
              f"time median {m['seconds_median']:.2f} s", flush=True)
    return out


def sweep_table(sweep: dict) -> str:
    lines = ["| flights | measurements (median) | median error [m] | 90th pct [m] | worst error [m] | "
             "RMSE LoS median / worst [dB] | RMSE NLoS median / worst [dB] | time median / worst [s] |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n, v in sweep.items():
        s = v["summary"]
        meas = int(np.median([r["measurements"] for r in v["rows"]]))
        lines.append(f"| {n} | {meas} | {s['median_error_m']:.2f} | {s['p90_error_m']:.2f} | {s['worst_error_m']:.2f} |"
                     f" {s['rmse_los_db_median']:.3f} / {s['rmse_los_db_worst']:.3f} |"
                     f" {s['rmse_nlos_db_median']:.3f} / {s['rmse_nlos_db_worst']:.3f} |"
                     f" {s['seconds_median']:.2f} / {s['seconds_worst']:.2f} |")
    return "\n".join(lines)


def sweep_figure(sweep: dict, path: Path) -> None:
    from skyharvest.plotting import plt, save_figure

    ns = np.array(list(sweep))
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.8))
    for n, v in sweep.items():
        errs = [e for r in v["rows"] for e in r["errors_m"].values()]
        ax0.scatter(np.full(len(errs), n) * np.exp(np.random.default_rng(n).uniform(-0.06, 0.06, len(errs))), errs,
                    s=12, alpha=0.45, c="tab:gray")
    med = [v["summary"]["median_error_m"] for v in sweep.values()]
    worst = [v["summary"]["worst_error_m"] for v in sweep.values()]
    ax0.plot(ns, med, "o-", c="tab:blue", lw=2, label="median")
    ax0.plot(ns, worst, "s--", c="tab:red", lw=1.5, label="worst")
    ax0.axhline(TARGETS["median_error_m"], c="tab:blue", lw=0.8, ls=":", label="target median (5 flights)")
    ax0.axhline(TARGETS["worst_error_m"], c="tab:red", lw=0.8, ls=":", label="target worst (5 flights)")
    ax0.set_xscale("log")
    ax0.set_yscale("log")
    ax0.set_xticks(ns, [str(n) for n in ns])
    ax0.set_xlabel("random safe flights")
    ax0.set_ylabel("localization error [m]")
    ax0.set_title("unknown nodes, paper scenario (dots: every node and seed)")
    ax0.grid(True, which="both", alpha=0.3)
    ax0.legend(fontsize=8)
    for key, c, name in (("rmse_los_db", "tab:blue", "LoS"), ("rmse_nlos_db", "tab:red", "NLoS")):
        med = [np.median([r[key] for r in v["rows"]]) for v in sweep.values()]
        worst = [np.max([r[key] for r in v["rows"]]) for v in sweep.values()]
        ax1.plot(ns, med, "o-", c=c, lw=2, label=f"{name} median")
        ax1.plot(ns, worst, "s--", c=c, lw=1.2, label=f"{name} worst")
    ax1.axhline(TARGETS["rmse_los_db"], c="tab:blue", lw=0.8, ls=":")
    ax1.axhline(TARGETS["rmse_nlos_db"], c="tab:red", lw=0.8, ls=":")
    ax1.set_xscale("log")
    ax1.set_xticks(ns, [str(n) for n in ns])
    ax1.set_xlabel("random safe flights")
    ax1.set_ylabel("channel RMSE over the whole map [dB]")
    ax1.set_title("learned channel (dotted: targets)")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, overwrite=True)


def run_ablation(sc, world, seeds, logs):
    from skyharvest.learn.channel_net import ChannelNetConfig
    from skyharvest.learn.pipeline import channel_rmse, learn_channel
    from skyharvest.learn.localize import LocalizeConfig, localize_nodes
    from skyharvest.learn.log import MeasurementLog

    base = ChannelNetConfig()
    channel_variants = {
        "default (L-BFGS, log-distance, roughness 1e-2, 1 init)": base,
        "Adam 3000 epochs, lr 3e-3": dataclasses.replace(base, optimizer="adam", max_iter=3000, lr=3e-3),
        "raw distance input": dataclasses.replace(base, distance_feature="linear"),
        "no roughness prior": dataclasses.replace(base, roughness=0.0),
        "2 initialisations": dataclasses.replace(base, inits=2),
        "network only (no per-class line; the paper's plain psi)": dataclasses.replace(base, line=False),
        "no monotonicity / ordering penalties": dataclasses.replace(base, monotone=0.0, ordering=0.0),
    }
    out = {"channel": {}, "localize": {}}
    default_channels = []
    for name, cfg in channel_variants.items():
        los, nlos, secs = [], [], []
        for s, log in zip(seeds, logs):
            t = time.perf_counter()
            ch = learn_channel(log, sc, dataclasses.replace(cfg, seed=s))
            secs.append(time.perf_counter() - t)
            r = channel_rmse(world, ch)
            los.append(r["los"])
            nlos.append(r["nlos"])
            if cfg is base:
                default_channels.append(ch)
        _channel_row(out, name, los, nlos, secs)
    # As inside the agents' loop: fine-tuned flight by flight (WorldLearner), timed at the last flight.
    los, nlos, secs = [], [], []
    for s, log in zip(seeds, logs):
        ch = None
        for f in range(int(log.flight.min()), int(log.flight.max()) + 1):
            keep = log.flight <= f
            sub = MeasurementLog.for_scenario(sc)
            sub.add(log.uav_xy[keep], log.node[keep], log.gain_db[keep], log.flight[keep])
            t = time.perf_counter()
            ch = learn_channel(sub, sc, dataclasses.replace(base, seed=s), init=ch)
            dt = time.perf_counter() - t
        secs.append(dt)
        r = channel_rmse(world, ch)
        los.append(r["los"])
        nlos.append(r["nlos"])
    _channel_row(out, "fine-tuned flight by flight (warm start, as in the agents)", los, nlos, secs)
    loc_base = LocalizeConfig()
    loc_variants = {
        "default (robust scan, zoom, 2 swarms)": loc_base,
        "exact objective in the coarse scan": dataclasses.replace(loc_base, scan_cap=None),
        "no zoom (swarm seeded at the coarse starts)": dataclasses.replace(loc_base, zoom=(), seed_spread=5.0),
        "plain PSO, uniform start, no scan (40 x 100)": "naive",
    }
    for name, cfg in loc_variants.items():
        errs, secs = [], []
        for s, log, ch in zip(seeds, logs, default_channels):
            t = time.perf_counter()
            est = _naive_pso(sc, log, ch, s) if cfg == "naive" else localize_nodes(log, sc, ch, cfg, seed=s)
            secs.append(time.perf_counter() - t)
            errs += [float(math.dist(e.position, sc.nodes_xy[e.node])) for e in est]
        out["localize"][name] = {"errors_m": errs, "seconds": secs}
        print(f"  localize, {name}: median {np.median(errs):.2f} m, worst {np.max(errs):.2f} m, "
              f"> 10 m: {int(np.sum(np.array(errs) > 10))}/{len(errs)}, {np.mean(secs):.2f} s/seed", flush=True)
    return out


def _channel_row(out, name, los, nlos, secs):
    out["channel"][name] = {"rmse_los_db": los, "rmse_nlos_db": nlos, "seconds": secs}
    print(f"  channel, {name}: RMSE LoS median {np.median(los):.3f} worst {np.max(los):.3f}, NLoS median "
          f"{np.median(nlos):.3f} worst {np.max(nlos):.3f} dB, {np.mean(secs):.2f} s", flush=True)


def _naive_pso(sc, log, channel, seed):
    """A plain PSO (40 particles, 100 iterations) started uniformly over the map, no scan: the baseline."""
    from skyharvest.learn.localize import FeasibleMap, NodeEstimate, NodeObjective
    from skyharvest.learn.pso import PSOConfig, pso

    unknown = np.flatnonzero(~sc.known)
    points, count, mean, ss = log.point_statistics(unknown)
    h = sc.uav.altitude - sc.node_height
    table = channel.table(h, math.hypot(*sc.city.size) + 1.0)
    fmap = FeasibleMap(sc.city, sc.node_height)
    out = []
    for col, k in enumerate(unknown):
        obj = NodeObjective(points, count[:, col], mean[:, col], ss[:, col], table, channel.sigma_los,
                            channel.sigma_nlos, sc.los_index, sc.uav.altitude, sc.node_height)
        rng = np.random.default_rng([seed, int(k)])
        init = fmap.project(rng.uniform([0, 0], sc.city.size, (40, 2)), fmap.grid(50.0)[:40])
        res = pso(obj, np.zeros(2), np.asarray(sc.city.size), rng, PSOConfig(n_particles=40, iterations=100),
                  init=init, constraint=fmap.project)
        out.append(NodeEstimate(int(k), np.asarray(res.x, dtype=float), float(res.f), obj.n_measurements))
    return out


def ablation_tables(ab: dict) -> str:
    lines = ["| channel network variant | RMSE LoS median / worst [dB] | RMSE NLoS median / worst [dB] | "
             "training [s/seed] |", "|---|---:|---:|---:|"]
    for name, v in ab["channel"].items():
        lines.append(f"| {name} | {np.median(v['rmse_los_db']):.3f} / {np.max(v['rmse_los_db']):.3f} | "
                     f"{np.median(v['rmse_nlos_db']):.3f} / {np.max(v['rmse_nlos_db']):.3f} | "
                     f"{np.mean(v['seconds']):.2f} |")
    lines += ["", "| localization variant | median error [m] | worst error [m] | nodes > 10 m | time [s/seed] |",
              "|---|---:|---:|---:|---:|"]
    for name, v in ab["localize"].items():
        e = np.array(v["errors_m"])
        lines.append(f"| {name} | {np.median(e):.2f} | {e.max():.2f} | {int((e > 10).sum())}/{len(e)} | "
                     f"{np.mean(v['seconds']):.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper", help="scenario file or builtin name (default paper)")
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    ap.add_argument("--flights", type=int, default=5, help="flights of the main run (default 5)")
    ap.add_argument("--sweep", type=int, nargs="+", default=[1, 2, 5, 10], help="flight counts of the sweep")
    ap.add_argument("--quick", action="store_true", help="3 seeds, sweep 1 and 5 flights, no ablation")
    ap.add_argument("--no-ablation", action="store_true", help="skip the design ablation")
    ap.add_argument("--out", type=Path, default=RESULTS / "localization.json")
    ap.add_argument("--plot", type=Path, default=RESULTS / "localization_vs_flights.png")
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.sweep, args.no_ablation = 3, [1, args.flights], True

    import numba
    import torch

    import skyharvest
    from skyharvest.learn.channel_net import ChannelNetConfig
    from skyharvest.learn.localize import LocalizeConfig
    from skyharvest.scenario import load_scenario

    t_all = time.perf_counter()
    seeds = list(range(args.seeds))
    sc = load_scenario(args.scenario)
    world = sc.world()
    print(f"skyharvest {skyharvest.__version__}: {os.cpu_count()} CPUs, numba {numba.get_num_threads()} threads, "
          f"torch {torch.__version__}; {args.scenario}, seeds {seeds[0]}..{seeds[-1]}, {args.flights} flights")
    print("1. main run (joint learning)")
    rows, logs = run_main(sc, world, seeds, args.flights)
    summary = _summary(rows)
    print("1b. the paper's anchors-only recipe on the same logs")
    paper_rows = run_anchors_only(sc, world, seeds, logs)
    paper_summary = _summary(paper_rows)
    tmd, ok = targets_table(summary)
    print("2. error against the number of flights")
    sweep = run_sweep(sc, world, seeds, sorted(set(args.sweep)), args.flights, rows)
    sweep_figure(sweep, args.plot)
    ablation = None
    if not args.no_ablation:
        print("3. ablation")
        ablation = run_ablation(sc, world, seeds, logs)
    total = time.perf_counter() - t_all

    md = [f"## Localization and channel learning, {args.scenario}", "",
          f"{len(seeds)} seeds x {args.flights} random safe flights.", "", tmd, "",
          main_table(seeds, rows, summary), "", "### Joint learning against the paper's anchors-only recipe", "",
          recipe_table(summary, paper_summary), "", "### Against the number of flights", "", sweep_table(sweep)]
    if ablation is not None:
        md += ["", f"### Ablation (the {args.flights}-flight logs above)", "", ablation_tables(ablation)]
    md = "\n".join(md)
    print()
    print(md)
    print(f"\n(total benchmark time {total:.1f} s)")
    result = {
        **harness.header("localization", argv, machine_extra={
            "numba_threads": numba.get_num_threads(), "python": platform.python_version(), "numpy": np.__version__,
            "torch": torch.__version__}),
        "scenario": args.scenario, "seeds": seeds, "flights": args.flights,
        "config": {"channel": dataclasses.asdict(ChannelNetConfig()), "localize": dataclasses.asdict(LocalizeConfig())},
        "targets": TARGETS, "summary": summary, "ok": ok, "per_seed": rows,
        "anchors_only": {"summary": paper_summary, "per_seed": paper_rows},
        "vs_flights": {str(n): v for n, v in sweep.items()},
        "ablation": ablation, "total_seconds": total, "markdown": md,
        "timing": "wall clock (time.perf_counter); seconds = channel learning + localization, flying and "
                  "evaluation excluded",
    }
    harness.write_json(args.out, result, overwrite=True)
    print(f"wrote {args.out} and {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
