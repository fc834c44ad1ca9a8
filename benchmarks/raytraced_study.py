"""How much of the model-aided advantage survives a truer world (issue 12 study).

    .venv/bin/python benchmarks/raytraced_study.py [--out results/raytraced-study] [--seeds 10] [--jobs 2]
        [--methods model-aided,model-aided-dp,map-dqn,dqn] [--real-episodes model-aided=20,...]
        [--levels none,low,mid,high] [--diagnose-seeds 3] [--figure docs/figures/raytraced-vs-segmented.png]

The true world is the paper scenario ray-traced (builtin ``paper-raytraced``: Sionna RT over the EURECOM
city, ``raytracing.py``); the learner keeps its segmented model class (a network of d, phi per LoS class),
so the truth is no longer inside it. Map-error levels make the UAV's 3D map wrong as well (``[map_errors]``,
one fixed draw per level, seed 0; the truth is the same ray-traced world at every level):

    none: the true city    low: height sd 2 m, 5 % missing, 5 % phantoms
    mid:  5 m, 10 %, 10 %   high: 10 m, 20 %, 20 %    (default --levels none,mid,high)

Steps (each resumable; rerunning skips what is done):
1. write the scenario files into OUT/scenarios/ and trace the ray-traced world once (the on-disk cache
   then serves every run);
2. one sweep (``experiments.sweep``) per method, seeds x levels, into OUT/sweep/METHOD (standard DQN reads no
   map, so it runs at the first level only); every score is the docs/model.md section 8 evaluation in the
   true, ray-traced world over its own DP optimum;
3. learning diagnostics per level: ``run_pipeline`` with 5 random flights, the learned channel's RMSE
   against the ray-traced gains (LoS / NLoS by the true class) and the localization errors: where the
   model-aided methods lose (the NLoS fit, the map);
4. the figure: ray-traced vs segmented mean gain of one node over the map at the UAV altitude;
5. OUT/study.json (with ``--results FILE`` a copy there too, e.g. benchmarks/results/raytraced_study.json)
   and OUT/study.md (atomically): per level and method, real episodes to 95 % (median,
   IQR, runs that reached it), score after 5 real episodes (median), final score (median / min), final
   localization error (median); the target: model-aided planning >= 0.95 of the optimum within 5 real
   episodes (median over seeds) on the ray-traced paper scenario.

A smoke version: ``--seeds 1 --real-episodes model-aided=3,model-aided-dp=3,map-dqn=5,dqn=5 --levels none,mid``.
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

METHODS = ("model-aided", "model-aided-dp", "map-dqn", "dqn")
MAP_FREE = ("dqn",)  # reads no map: its runs are the same at every map-error level, so run once
EPISODES = "model-aided=20,model-aided-dp=20,map-dqn=300,dqn=300"
LEVELS = {
    "none": None,
    "low": {"height_sd": 2.0, "missing": 0.05, "added": 0.05, "seed": 0},
    "mid": {"height_sd": 5.0, "missing": 0.10, "added": 0.10, "seed": 0},
    "high": {"height_sd": 10.0, "missing": 0.20, "added": 0.20, "seed": 0},
}


def write_scenarios(folder: Path, levels: list[str]) -> dict[str, str]:
    """One scenario file per level (the builtin ray-traced paper scenario plus its [map_errors])."""
    base = (resources.files("skyharvest") / "data" / "scenarios" / "paper-raytraced.toml").read_text()
    out = {}
    for level in levels:
        errors = LEVELS[level]
        text = base if errors is None else base + "\n[map_errors]\n" + "".join(
            f"{k} = {json.dumps(v)}\n" for k, v in errors.items())
        path = folder / ("paper-raytraced.toml" if errors is None else f"paper-raytraced-map-{level}.toml")
        if not path.exists() or path.read_text() != text:
            harness.write_text(path, text, overwrite=True)
        out[level] = str(path)
    return out


def diagnose(scenario_path: str, seeds: int) -> dict:
    """Learning alone (5 random safe flights): channel RMSE vs the ray-traced truth, localization errors, and
    the anchors-only localization with the misfit sigmas (learn/residual.py) on the same measurements (the
    default joint learner already localizes with them)."""
    from skyharvest.learn.channel_net import anchor_training_set
    from skyharvest.learn.pipeline import run_pipeline
    from skyharvest.learn.localize import localize_nodes
    from skyharvest.learn.residual import with_misfit_sigmas
    from skyharvest.scenario import load_scenario

    sc = load_scenario(scenario_path)
    truth = sc.world()
    rows = []
    for seed in range(seeds):
        res = run_pipeline(sc, flights=5, seed=seed, true_world=truth)
        rep = res.report
        robust = with_misfit_sigmas(res.channel, anchor_training_set(res.log, sc))
        est = localize_nodes(res.log, sc, robust, seed=seed)
        rows.append({"seed": seed, "rmse_los_db": rep.channel_rmse_db["los"], "rmse_nlos_db": rep.channel_rmse_db["nlos"],
                     "errors_m": [float(e) for e in rep.errors_m], "misfit_db": robust.info["misfit_db"],
                     "errors_misfit_m": [float(np.hypot(*(e.position - sc.nodes_xy[e.node]))) for e in est]})
    errs = np.concatenate([r["errors_m"] for r in rows])
    errs2 = np.concatenate([r["errors_misfit_m"] for r in rows])
    return {"runs": rows, "rmse_los_median_db": float(np.median([r["rmse_los_db"] for r in rows])),
            "rmse_nlos_median_db": float(np.median([r["rmse_nlos_db"] for r in rows])),
            "loc_error_median_m": float(np.median(errs)), "loc_error_max_m": float(errs.max()),
            "loc_error_beyond_10m": int((errs > 10).sum()), "estimates": int(len(errs)),
            "misfit_loc_error_median_m": float(np.median(errs2)), "misfit_loc_error_max_m": float(errs2.max()),
            "misfit_loc_error_beyond_10m": int((errs2 > 10).sum())}


def radio_map_figure(node: int, path: Path):
    """Ray-traced vs segmented mean gain (dB) of one node at the UAV altitude, and their difference."""
    from skyharvest.channel import link_geometry
    from skyharvest.plotting import draw_nodes, plt, save_figure
    from skyharvest.scenario import load_scenario

    rt_sc, seg_sc = load_scenario("paper-raytraced"), load_scenario("paper")
    u = rt_sc.uav
    c = rt_sc.channel.cell_size
    lx, ly = rt_sc.city.size
    xs = u.start[0] + c * np.arange(-int(u.start[0] // c), int((lx - u.start[0]) // c) + 1)
    ys = u.start[1] + c * np.arange(-int(u.start[1] // c), int((ly - u.start[1]) // c) + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    uav = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, u.altitude)])
    nxyz = np.array([[*rt_sc.nodes_xy[node], rt_sc.node_height]])
    los = rt_sc.los_index.los_matrix(uav, nxyz)
    g_rt = rt_sc.channel.link_gains_db(uav, nxyz, los)[:, 0].reshape(gx.shape)
    d, phi = link_geometry(uav[:, None, :], nxyz[None, :, :])
    g_seg = seg_sc.channel.mean_gain_db(d, phi, los)[:, 0].reshape(gx.shape)
    fig, axes = plt.subplots(1, 3, figsize=(17, 7))
    lo, hi = np.percentile(np.r_[g_rt.ravel(), g_seg.ravel()], [1, 99.5])
    extent = (xs[0] - c / 2, xs[-1] + c / 2, ys[0] - c / 2, ys[-1] + c / 2)
    for ax, g, title in ((axes[0], g_rt, "ray-traced (Sionna RT)"), (axes[1], g_seg, "segmented (paper's law)")):
        im = ax.imshow(g.T, origin="lower", extent=extent, vmin=lo, vmax=hi, cmap="viridis")
        fig.colorbar(im, ax=ax, shrink=0.7, label="mean gain [dB]")
        ax.set_title(f"{title}, node {node}")
    diff = g_rt - g_seg
    lim = float(np.percentile(np.abs(diff), 99))
    im = axes[2].imshow(diff.T, origin="lower", extent=extent, vmin=-lim, vmax=lim, cmap="RdBu_r")
    fig.colorbar(im, ax=axes[2], shrink=0.7, label="ray-traced - segmented [dB]")
    axes[2].set_title("difference")
    for ax in axes:
        for x0, y0, x1, y1, _ in rt_sc.city.boxes:
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], c="w", lw=0.4, alpha=0.7)
        draw_nodes(ax, rt_sc.nodes_xy, rt_sc.known)
        ax.set_xlim(0, lx)
        ax.set_ylim(0, ly)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    axes[0].legend(loc="upper right", fontsize=7)
    fig.suptitle(f"UAV at {u.altitude:g} m, node {node} at {rt_sc.node_height:g} m: LoS where the exact geometry says "
                 f"so in both; NLoS difference sd {diff[~los[:, 0].reshape(gx.shape)].std():.1f} dB")
    fig.tight_layout()
    save_figure(fig, path, overwrite=True)
    return {"node": node, "path": str(path), "diff_sd_los_db": float(diff[los[:, 0].reshape(gx.shape)].std()),
            "diff_sd_nlos_db": float(diff[~los[:, 0].reshape(gx.shape)].std())}


def summarise(runs: list[dict], level_of: dict[str, str]) -> list[dict]:
    from skyharvest.experiments.report import summary_frame

    out = []
    order = list(LEVELS)
    rows = sorted(summary_frame(runs).to_dict("records"),
                  key=lambda r: order.index(level_of[r["scenario"]]) if r["scenario"] in level_of else len(order))
    for row in rows:
        rs = [r for r in runs if r["scenario_arg"] == row["scenario"] and r["method"] == row["method"]]
        at5 = [r["curve"][min(5, len(r["curve"])) - 1]["score"] for r in rs]
        out.append({"level": level_of.get(row["scenario"], row["scenario"]), "method": row["method"],
                    "runs": row["runs"], "real_episodes": row["real_episodes"],
                    "to95_median": row["to95_median"], "to95_q25": row["to95_q25"], "to95_q75": row["to95_q75"],
                    "reached_95": row["reached_95"], "score_at_5_median": float(np.median(at5)),
                    "final_score_median": row["final_score_median"], "final_score_min": row["final_score_min"],
                    "final_loc_error_median_m": row["final_localization_error_median_m"],
                    "seconds_median": row["seconds_median"], "seeds": sorted(r["seed"] for r in rs),
                    "to95": [r["real_episodes_to_95"] for r in rs]})
    return out


def markdown(summary: list[dict], diagnostics: dict, optimum: float) -> str:
    f = lambda v, d=0: "—" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{d}f}"  # noqa: E731
    lines = [f"True world: paper scenario ray-traced (optimum {optimum:.4f} bits/s/Hz); scores over that optimum.", "",
             "| map errors | method | runs | real episodes to 95 % (median [IQR]) | reached | score after 5 (median) |"
             " final score (median / min) | final loc. error (m, median) |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in summary:
        lines.append(f"| {r['level']} | {r['method']} | {r['runs']} | {f(r['to95_median'])} [{f(r['to95_q25'])}–"
                     f"{f(r['to95_q75'])}] | {r['reached_95']}/{r['runs']} | {r['score_at_5_median']:.3f} | "
                     f"{r['final_score_median']:.3f} / {r['final_score_min']:.3f} | {f(r['final_loc_error_median_m'], 2)} |")
    if diagnostics:
        lines += ["", "Learning alone (5 random flights): learned channel vs ray-traced truth, localization (as is, and "
                      "with the misfit sigmas of learn/residual.py).", "",
                  "| map errors | channel RMSE LoS / NLoS (dB, median) | loc. error median / max, > 10 m | with misfit "
                  "sigmas |", "|---|---:|---:|---:|"]
        for level, d in diagnostics.items():
            lines.append(f"| {level} | {d['rmse_los_median_db']:.2f} / {d['rmse_nlos_median_db']:.2f} | "
                         f"{d['loc_error_median_m']:.2f} / {d['loc_error_max_m']:.1f} m, {d['loc_error_beyond_10m']}/"
                         f"{d['estimates']} | {d['misfit_loc_error_median_m']:.2f} / {d['misfit_loc_error_max_m']:.1f} m, "
                         f"{d['misfit_loc_error_beyond_10m']}/{d['estimates']} |")
    free = sorted({r["method"] for r in summary} & set(MAP_FREE))
    if free:
        lines += ["", f"{', '.join(free)} reads no map, so its runs (at the first level) hold at every map-error level."]
    dp = [r for r in summary if r["level"] == "none" and r["method"] == "model-aided-dp"]
    if dp:
        ok = dp[0]["score_at_5_median"] >= 0.95
        lines += ["", f"Target (model-aided planning >= 0.95 of the optimum within 5 real episodes, median): "
                      f"{dp[0]['score_at_5_median']:.3f} over {dp[0]['runs']} seed(s): {'met' if ok else 'NOT met'}."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/raytraced-study"))
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--real-episodes", default=EPISODES)
    ap.add_argument("--levels", default="none,mid,high")
    ap.add_argument("--diagnose-seeds", type=int, default=3)
    ap.add_argument("--figure", type=Path, default=None, help="radio-map figure (default OUT/radio_map.png)")
    ap.add_argument("--figure-node", type=int, default=4)
    ap.add_argument("--config", type=Path, default=None, help="training settings (skyharvest config)")
    ap.add_argument("--summarise-only", action="store_true",
                    help="run nothing: summarise the runs already finished in OUT/sweep (a partial study)")
    ap.add_argument("--results", type=Path, default=None, metavar="FILE",
                    help="also write study.json here (e.g. benchmarks/results/raytraced_study.json; replaced)")
    args = ap.parse_args(argv)

    import skyharvest
    from skyharvest.settings import load_settings
    from skyharvest.experiments.report import load_runs
    from skyharvest.experiments.sweep import parse_real_episodes, sweep
    from skyharvest.planner import optimal_plan
    from skyharvest.scenario import load_scenario

    t0 = time.perf_counter()
    levels = [lv.strip() for lv in args.levels.split(",") if lv.strip()]
    unknown = [lv for lv in levels if lv not in LEVELS]
    if unknown:
        raise SystemExit(f"--levels: unknown level {unknown[0]!r} (choose from {', '.join(LEVELS)})")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    args.out.mkdir(parents=True, exist_ok=True)
    paths = write_scenarios(args.out / "scenarios", levels)
    level_of = {p: lv for lv, p in paths.items()}

    t = time.perf_counter()
    truth = load_scenario(paths[levels[0]]).world()  # traced once here, then served from the cache
    build_s = time.perf_counter() - t
    optimum = optimal_plan(truth).expected_data
    print(f"ray-traced world: {build_s:.1f} s ({truth.channel.last_build}), optimum {optimum:.4f}", flush=True)

    cfg = load_settings(args.config).to_dict()
    named = [p.partition("=")[0].strip() for p in args.real_episodes.split(",") if "=" in p]
    episodes = parse_real_episodes(args.real_episodes, list(dict.fromkeys(methods + [m for m in named if m in METHODS])))
    counts, runs = {}, []
    for method in methods:  # one sweep per method: a map-free method runs at the first level only
        lv_m = levels[:1] if method in MAP_FREE else levels
        folder = args.out / "sweep" / method
        if not args.summarise_only:
            counts[method] = sweep([paths[lv] for lv in lv_m], [method], args.seeds, f"{method}={episodes[method]}",
                                   folder, jobs=args.jobs, config=cfg, progress=True)
            print(f"sweep {method}: {counts[method]}", flush=True)
        if (folder / "runs").is_dir():
            runs += [r for r in load_runs(folder) if r["scenario_arg"] in level_of]
    summary = summarise(runs, level_of)

    diagnostics = {}
    if args.diagnose_seeds > 0:
        for lv in levels:
            diagnostics[lv] = diagnose(paths[lv], args.diagnose_seeds)
            d = diagnostics[lv]
            print(f"diagnostics {lv}: RMSE LoS {d['rmse_los_median_db']:.2f} dB, NLoS {d['rmse_nlos_median_db']:.2f} dB, "
                  f"loc. error median {d['loc_error_median_m']:.2f} m", flush=True)
    figure = radio_map_figure(args.figure_node, args.figure or args.out / "radio_map.png")

    md = markdown(summary, diagnostics, optimum)
    print(md)
    harness.write_text(args.out / "study.md", md, overwrite=True)
    study = {
        **harness.header("raytraced_study", argv, machine_extra={
            "python": sys.version.split()[0], "skyharvest": skyharvest.__version__,
            "load_average": os.getloadavg()[0]}),
        "settings": {"seeds": args.seeds, "methods": methods, "real_episodes": args.real_episodes, "levels": levels,
                     "map_errors": {lv: LEVELS[lv] for lv in levels}, "jobs": args.jobs},
        "truth": {"optimum": optimum, "build_seconds": build_s, "served": truth.channel.last_build},
        "sweep": counts, "summary": summary, "diagnostics": diagnostics, "figure": figure, "markdown": md,
        "total_seconds": time.perf_counter() - t0}
    harness.write_json(args.out / "study.json", study, overwrite=True)
    if args.results is not None:
        harness.write_json(args.results, study, overwrite=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
