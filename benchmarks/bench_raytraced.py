"""The ray-traced paper world (issue 12 targets): build time cold and from the cache, and what the truth is like.

    .venv/bin/python benchmarks/bench_raytraced.py [--scenario paper-raytraced] [--out benchmarks/results/raytraced.json]

1. Build times, each in a fresh interpreter (scenario load + ``scenario.world()``), with a private, empty
   ray-tracing cache:
   - cold, first ever: empty Dr.Jit kernel cache too (HOME pointed at an empty folder): every kernel is
     compiled by LLVM, then every node traced;
   - cold: Dr.Jit's kernel cache warm (the usual case after the first run on a machine), maps traced;
   - from the cache: the maps read back (target <= 2 s; the cold target is <= 60 s).
2. Validation (``--validate N``, default 50; 0 skips): at N sample points of one node (80 % NLoS), the mean
   gain (smoothed radio map + LoS ray) against Sionna's PathSolver, an exact image-method solver with
   diffraction (3e6 rays, incoherent sum of the paths it finds): independent of the radio-map estimate.
3. The truth: the optimum of the ray-traced world against the segmented paper world's; a least-squares
   log-distance fit per LoS class to the ray-traced mean gains (alpha, beta, residual sd: what a segmented
   model can and cannot capture), and the score, in the ray-traced world, of the plan that is optimal
   for that best segmented fit (how much a perfect segmented learner would lose).

Writes ``--out`` atomically and prints a markdown table. Nothing is asserted; timings are wall clock on a
shared machine (the load average is recorded).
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

_CHILD = """
import json, sys, time
t0 = time.perf_counter()
from skyharvest.scenario import load_scenario
sc = load_scenario(sys.argv[1])
t1 = time.perf_counter()
w = sc.world()
t2 = time.perf_counter()
print(json.dumps({"load_s": t1 - t0, "build_s": t2 - t1, "total_s": t2 - t0, "served": w.channel.last_build}))
"""


def timed_build(scenario: str, cache_dir: Path, home: Path | None = None) -> dict:
    env = dict(os.environ)
    env["SKYHARVEST_CACHE_DIR"] = str(cache_dir)
    env.pop("SKYHARVEST_NO_CACHE", None)
    if home is not None:
        env["HOME"] = str(home)
    r = harness.run_python(_CHILD, scenario, env=env)
    if r.returncode != 0:
        raise SystemExit(f"build failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    out = r.json()
    out["process_wall_s"] = r.wall_s
    out["process_peak_rss_mb"] = r.peak_rss_mb
    out["load_average"] = os.getloadavg()[0]
    return out


def fit_log_distance(world) -> dict:
    out = {}
    for name, m in (("los", world.los), ("nlos", ~world.los)):
        d, g = world.distance[m], world.mean_gain_db[m]
        x = np.column_stack([np.ones(m.sum()), -10.0 * np.log10(d)])
        (beta, alpha), *_ = np.linalg.lstsq(x, g, rcond=None)
        out[name] = {"alpha": float(alpha), "beta_db": float(beta), "residual_sd_db": float(np.std(g - x @ [beta, alpha])),
                     "links": int(m.sum())}
    return out


def validate(scenario_name: str, cache_dir: Path, points: int, node: int = 4, seed: int = 0) -> dict:
    os.environ["SKYHARVEST_CACHE_DIR"] = str(cache_dir)
    from skyharvest.raytracing import build_scene, import_sionna
    from skyharvest.scenario import load_scenario

    sc = load_scenario(scenario_name)
    w = sc.world()
    rt, mi, _ = import_sionna()
    rng = np.random.default_rng(seed)
    n_nlos = int(round(0.8 * points))
    pick = np.r_[rng.choice(np.flatnonzero(~w.los[:, node]), n_nlos, replace=False),
                 rng.choice(np.flatnonzero(w.los[:, node]), points - n_nlos, replace=False)]
    scene = build_scene(sc.city, sc.spec.channel.raytracing)
    x, y = sc.nodes_xy[node]
    scene.add(rt.Transmitter("tx", position=mi.Point3f(float(x), float(y), sc.node_height)))
    for i, (px, py) in enumerate(w.points_xy[pick]):
        scene.add(rt.Receiver(f"rx{i}", position=mi.Point3f(float(px), float(py), w.altitude)))
    rtc = sc.spec.channel.raytracing
    t = time.perf_counter()
    paths = rt.PathSolver()(scene, max_depth=rtc.max_depth, samples_per_src=3_000_000, diffraction=rtc.diffraction,
                            refraction=rtc.refraction, seed=seed)
    seconds = time.perf_counter() - t
    a = np.asarray(paths.a[0]) + 1j * np.asarray(paths.a[1])
    power = (np.abs(a) ** 2).reshape(len(pick), -1).sum(axis=1)
    found = power > 0
    diff = w.mean_gain_db[pick, node] - 10 * np.log10(np.where(found, power, 1.0))
    nl = np.arange(len(pick)) < n_nlos
    q = lambda m: [float(v) for v in np.percentile(diff[m & found], [25, 50, 75])] if (m & found).any() else None  # noqa: E731
    return {"node": node, "points": int(points), "nlos_points": n_nlos, "path_solver_seconds": seconds,
            "no_path_found": int((~found).sum()), "nlos_diff_q25_median_q75_db": q(nl),
            "los_diff_q25_median_q75_db": q(~nl), "los_diff_max_abs_db": float(np.abs(diff[~nl & found]).max())}


def truth_summary(scenario_name: str, cache_dir: Path) -> dict:
    os.environ["SKYHARVEST_CACHE_DIR"] = str(cache_dir)
    from skyharvest.channel import PathLoss, SegmentedChannel
    from skyharvest.planner import expected_data, optimal_plan
    from skyharvest.scenario import load_scenario
    from skyharvest.world import World

    sc = load_scenario(scenario_name)
    w = sc.world()
    opt = optimal_plan(w)
    seg = load_scenario("paper").world()
    fit = fit_log_distance(w)
    fitted = SegmentedChannel(*(PathLoss(fit[k]["alpha"], fit[k]["beta_db"], s) for k, s in
                                (("los", sc.channel.los.sigma_db), ("nlos", sc.channel.nlos.sigma_db))))
    plan_fit = optimal_plan(World.from_scenario(sc, channel=fitted, name="best segmented fit"))
    floored = int((w.mean_gain_db <= sc.spec.channel.raytracing.floor_db + 1e-9).sum())
    return {"optimum": opt.expected_data, "optimal_actions": [int(a) for a in opt.actions],
            "segmented_paper_optimum": optimal_plan(seg).expected_data, "fit": fit,
            "best_fit_plan_score": expected_data(w, plan_fit.actions) / opt.expected_data,
            "links": int(w.mean_gain_db.size), "links_at_floor": floored, "los_fraction": float(w.los.mean())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-raytraced")
    ap.add_argument("--out", type=Path, default=RESULTS / "raytraced.json")
    ap.add_argument("--no-first-ever", action="store_true", help="skip the empty-kernel-cache build")
    ap.add_argument("--validate", type=int, default=50, metavar="N", help="PathSolver check at N points (0: skip)")
    args = ap.parse_args(argv)

    import skyharvest

    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if not args.no_first_ever:
            rows["cold_first_ever"] = timed_build(args.scenario, tmp / "cache0", home=tmp / "home")
            print(f"cold, empty kernel cache: {rows['cold_first_ever']['build_s']:.1f} s", flush=True)
        rows["cold"] = timed_build(args.scenario, tmp / "cache1")
        print(f"cold: {rows['cold']['build_s']:.1f} s", flush=True)
        rows["from_cache"] = timed_build(args.scenario, tmp / "cache1")
        print(f"from the cache: {rows['from_cache']['build_s']:.2f} s", flush=True)
        truth = truth_summary(args.scenario, tmp / "cache1")
        check = validate(args.scenario, tmp / "cache1", args.validate) if args.validate > 0 else None
    f = truth["fit"]
    md = "\n".join([
        "| measure | measured | target |", "|---|---:|---:|",
        *(f"| world build, {k.replace('_', ' ')} (fresh process; load avg {v['load_average']:.1f}) | "
          f"{v['build_s']:.2f} s | {'<= 2 s' if k == 'from_cache' else '<= 60 s' if k == 'cold' else '—'} |"
          for k, v in rows.items()),
        f"| optimum, ray-traced / segmented paper | {truth['optimum']:.4f} / {truth['segmented_paper_optimum']:.4f} | — |",
        f"| log-distance fit LoS: alpha, beta, residual sd | {f['los']['alpha']:.2f}, {f['los']['beta_db']:.1f} dB, "
        f"{f['los']['residual_sd_db']:.2f} dB | — |",
        f"| log-distance fit NLoS: alpha, beta, residual sd | {f['nlos']['alpha']:.2f}, {f['nlos']['beta_db']:.1f} dB, "
        f"{f['nlos']['residual_sd_db']:.2f} dB | — |",
        f"| score of the best segmented fit's optimal plan | {truth['best_fit_plan_score']:.4f} | — |",
        f"| links at the floor | {truth['links_at_floor']} of {truth['links']} | — |",
    ])
    if check:
        nq, lq = check["nlos_diff_q25_median_q75_db"], check["los_diff_q25_median_q75_db"]
        md += (f"\n| mean gain - PathSolver, NLoS ({check['nlos_points']} points of node {check['node']}): median "
               f"[IQR] | {nq[1]:+.1f} [{nq[0]:+.1f}, {nq[2]:+.1f}] dB | — |\n| mean gain - PathSolver, LoS: median, max "
               f"abs | {lq[1]:+.2f}, {check['los_diff_max_abs_db']:.2f} dB | — |")
    print(md)
    harness.write_json(args.out, {
        **harness.header("raytraced", argv, machine_extra={"python": sys.version.split()[0],
                                                            "skyharvest": skyharvest.__version__}),
        "scenario": args.scenario, "builds": rows, "truth": truth, "validation": check, "markdown": md},
        overwrite=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
