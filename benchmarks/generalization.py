"""Generalization (issue 8): the model-aided methods on a suite of random scenarios unlike the paper's.

    .venv/bin/python benchmarks/generalization.py [--n 30] [--suite-seed 0] [--seeds 3] [--jobs 2]
        [--out results/generalize] [--backend local|ray] [--ray-address ADDR] [--raytraced K [--rt-samples N]]

1. Writes a suite of ``--n`` scenarios (``skyharvest scenarios``' writer) into OUT/suite.
2. Runs model-aided planning (``model-aided-dp``, ``--dp-episodes`` real episodes, default 5) and model-aided
   DQN (``model-aided``, ``--ma-episodes``, default 10) on every scenario for seeds 0..S-1 with the
   default settings, through ``skyharvest.experiments.sweep`` (resumable: rerunning skips finished runs;
   ``--backend ray`` for a cluster), and standard DQN on the first ``--dqn-scenarios`` scenarios (seed 0,
   ``--dqn-episodes``, default 300) for context.
3. In one pool with the DQN runs (they go first): localization after 5 random safe flights
   (``run_pipeline``) on every scenario and seed (cached per run in OUT/localization/).
4. With ``--raytraced K``: ray-traced variants of the first K suite scenarios (OUT/suite-raytraced/
   ``s{S}_{i}-rt.toml``: the same city, UAV and nodes, ``[channel] model = "raytraced"`` with the shadowing
   spreads of the segmented channel and the ``[channel.raytracing]`` settings of the builtin
   ``paper-raytraced`` except ``cell_size``, which defaults to the scenario's sample spacing; a node height
   of 0 is raised to 0.1 m, as a ground plane needs). Each world is traced once here (timed; the gain cache
   then serves the workers), then both model-aided methods run on them, same seeds and episodes, in their own
   sweep OUT/sweep-raytraced, summarised in their own block (``raytraced`` in the JSON).
5. Summarises against the targets: planning reaches 95 % of the optimum within 3 real episodes in >= 95 %
   of runs, model-aided DQN within 10 in >= 90 %; localization median <= 3 m and 90th percentile
   <= 15 m; per-tag rates; worst final scores; wall time (target: the whole benchmark <= 45 min here).
   And (``benchmarks/bench_summary.py``, pure functions over the run dicts, tests/test_bench_summary.py):
   at 0.95 *for good* within 3 (both methods; targets 97 % planning, 90 % DQN) and within 10 (DQN, 97 %);
   the deepest relapse after first reaching 0.95 (target: none below 0.90), runs relapsing below 0.95 /
   0.90 and the worst run; for model-aided DQN the fraction of simulated trainings (one per real flight)
   after which the greedy flight in the learned world was within tolerance of that world's optimum (episode
   keys ``sim_converged`` / ``sim_gap`` of the run results, else of work/<id>/events.jsonl; null when the
   runs have none; target >= 99 %); and the calibration of the localization's 90 % radius (``radius90_m``
   of each estimate): coverage (error <= radius90, target 85-95 %), estimates with error > 3 radius90 + 5 m
   (target 0), median radius90 (target <= 10 m), over the localization study and over the runs' final
   estimates when the run results hold radii. A markdown table, target beside measured value, is printed
   last and stored in the JSON (``targets_markdown``) with the suite seed it comes from (``suite_seed``).

Scores are docs/model.md section 8 evaluations (the method's greedy flight in the true world over the DP
optimum). "Real episodes to 95 %" is the smallest e with the score >= 0.95 at e and at every later
evaluation of the run (so a run of E episodes can only show e <= E). Writes
``benchmarks/results/generalization.json`` and ``docs/figures/generalization.png`` atomically, prints
markdown tables; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import bench_summary  # noqa: E402 (the pure summaries, beside this file)
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

RESULTS = harness.RESULTS

TARGETS = {"dp_within": 3, "dp_rate": 0.95, "ma_within": 10, "ma_rate": 0.90, "loc_median_m": 3.0, "loc_p90_m": 15.0,
           "wall_minutes": 45.0, **bench_summary.TARGETS}
RT_SUFFIX = "-rt"
SIM_KEYS = ("sim_gap", "sim_converged")


def _has_radius90() -> bool:
    """Whether this skyharvest's node estimates carry ``radius90_m`` yet."""
    import dataclasses

    from skyharvest.learn.localize import NodeEstimate

    return "radius90_m" in {f.name for f in dataclasses.fields(NodeEstimate)} or hasattr(NodeEstimate, "radius90_m")


def _worker_harness():
    """The harness in a pool worker (which may start without this folder on sys.path)."""
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    import harness as h

    return h


def _localize_one(scenario_path: str, seed: int, out: str) -> dict:
    """5 random flights, learning and localization of one (scenario, seed); cached as a JSON file."""
    import numba
    import torch

    from skyharvest.learn.pipeline import run_pipeline
    from skyharvest.scenario import load_scenario

    path = Path(out) / f"{Path(scenario_path).stem}__seed{seed}.json"
    if path.exists():
        row = json.loads(path.read_text())
        # A row cached before the estimates had radius90_m is redone once they have it.
        radii = row.get("radius90_m")
        if radii is not None and (not any(v is None for v in radii) or not _has_radius90()):
            return row
    torch.set_num_threads(1)
    numba.set_num_threads(1)
    t = time.process_time()
    r = run_pipeline(load_scenario(scenario_path), 5, seed)
    radius = [getattr(e, "radius90_m", None) for e in r.estimates]
    row = {"scenario": Path(scenario_path).stem, "seed": seed, "errors_m": [e.error_m for e in r.estimates],
           "uncertainty_m": [e.uncertainty_m for e in r.estimates], "channel_rmse_db": r.report.channel_rmse_db,
           "cpu_seconds": time.process_time() - t, "nodes": [int(e.node) for e in r.estimates],
           "radius90_m": [None if v is None else float(v) for v in radius]}
    _worker_harness().write_json(path, row, overwrite=True)
    return row


def _quantiles(values) -> dict:
    return harness.quantiles(values, ("median", "p90", "max", "n"))


def _method_summary(runs: list[dict], within: int, tags: dict) -> dict:
    to95 = [r["real_episodes_to_95"] for r in runs]
    reached = [t for t in to95 if t is not None]
    ok = [t is not None and t <= within for t in to95]
    finite = np.array([np.inf if t is None else t for t in to95], dtype=float)
    per_tag = {}
    for tag in sorted({t for ts in tags.values() for t in ts}):
        sel = [o for r, o in zip(runs, ok) if tag in tags[r["scenario_stem"]]]
        if sel:
            per_tag[tag] = {"runs": len(sel), "success_rate": float(np.mean(sel))}
    worst = min(runs, key=lambda r: r["curve"][-1]["score"])
    return {
        "runs": len(runs), "within": within, "success_rate": float(np.mean(ok)), "reached_95": len(reached),
        "to95_median": float(np.median(finite)), "to95_p90": float(np.quantile(finite, 0.9)),
        "final_score_min": float(worst["curve"][-1]["score"]), "final_score_worst_run": worst["run"],
        "final_score_median": float(np.median([r["curve"][-1]["score"] for r in runs])),
        "seconds_median": float(np.median([r["seconds"] for r in runs])),
        "failures": sorted(r["run"] for r, o in zip(runs, ok) if not o), "per_tag": per_tag,
        "to95": {r["run"]: r["real_episodes_to_95"] for r in runs},
    }


def attach_events(runs: list[dict], sweep_dir: Path) -> None:
    """Copy the per-episode ``sim_gap`` / ``sim_converged`` of work/<id>/events.jsonl into the run's curve
    entries that lack them (the run result's curve carries the method's episode info already)."""
    for r in runs:
        curve = r.get("curve") or []
        if all(all(k in c for k in SIM_KEYS) for c in curve):
            continue
        path = Path(sweep_dir) / "work" / r.get("run_id", "") / "events.jsonl"
        if not r.get("run_id") or not path.is_file():
            continue
        by_episode = {}
        for line in path.read_text(errors="replace").splitlines():
            try:
                row = json.loads(line)
                by_episode[int(row["real_episodes"])] = row
            except (ValueError, KeyError, TypeError):
                continue
        for c in curve:
            row = by_episode.get(int(c.get("real_episodes", -1)), {})
            for k in SIM_KEYS:
                if k not in c and k in row:
                    c[k] = row[k]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML form for {v!r}")


def _toml(raw: dict) -> str:
    lines = []
    for section, body in raw.items():
        if section == "nodes":
            continue
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in body.items()]
        lines.append("")
    for node in raw.get("nodes", []):
        lines.append("[[nodes]]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in node.items()]
    return "\n".join(lines) + "\n"


def raytraced_variant(scenario_toml: str, samples: int | None = None) -> tuple[dict, dict]:
    """A suite scenario's TOML as a ray-traced scenario dict (docs/raytracing.md, builtin paper-raytraced),
    and what changed besides the channel model."""
    import tomllib
    from importlib import resources

    raw = tomllib.loads(scenario_toml)
    base = tomllib.loads((resources.files("skyharvest") / "data" / "scenarios" / "paper-raytraced.toml").read_text())
    rt = {k: v for k, v in base["channel"]["raytracing"].items() if k != "cell_size"}  # default: sample spacing
    if samples is not None:
        rt["samples"] = int(samples)
    ch = raw["channel"]
    height = float(ch.get("node_height", 0.0))
    raised = rt.get("ground", True) and not height > 0
    raw["channel"] = {"model": "raytraced", "tx_power_dbm": ch["tx_power_dbm"], "noise_dbm": ch["noise_dbm"],
                      "node_height": 0.1 if raised else height, "los": {"sigma_db": ch["los"]["sigma_db"]},
                      "nlos": {"sigma_db": ch["nlos"]["sigma_db"]}, "raytracing": rt}
    return raw, {"node_height_raised_from_0": bool(raised), "samples": rt["samples"]}


def write_raytraced_variants(files: list[str], folder: Path, samples: int | None = None) -> list[dict]:
    """OUT/suite-raytraced/<stem>-rt.toml (and a copy of its city file) for each file; rewritten only if changed."""
    from skyharvest.scenario import load_scenario

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for f in files:
        src = Path(f)
        raw, meta = raytraced_variant(src.read_text(), samples)
        city_file = raw["city"].get("file")
        if city_file:
            text = (src.parent / city_file).read_text()
            dst = folder / city_file
            if not dst.exists() or dst.read_text() != text:
                harness.write_text(dst, text, overwrite=True)
        header = f"# ray-traced variant of {src.name} (benchmarks/generalization.py --raytraced)\n"
        text = header + _toml(raw)
        path = folder / f"{src.stem}{RT_SUFFIX}.toml"
        if not path.exists() or path.read_text() != text:
            harness.write_text(path, text, overwrite=True)
        load_scenario(str(path))  # refuse a bad variant before anything runs
        out.append({"stem": path.stem, "file": str(path), "base": src.stem, **meta})
    return out


def _figure(summary: dict, loc_errors: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from skyharvest.plotting import save_figure

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for m, label, color in (("model-aided-dp", "model-aided planning", "tab:purple"),
                            ("model-aided", "model-aided DQN", "tab:red")):
        s = summary["methods"].get(m)
        if not s:
            continue
        to95 = np.array([np.inf if v is None else v for v in s["to95"].values()], dtype=float)
        xs = np.arange(0, int(np.nanmax(np.where(np.isfinite(to95), to95, 0))) + 2)
        a.step(xs, [(to95 <= x).mean() for x in xs], where="post", color=color, lw=2,
               label=f"{label} ({s['runs']} runs)")
        a.axvline(s["within"], color=color, ls=":", lw=1)
    a.axhline(0.95, color="0.5", lw=0.8, ls="--")
    a.set_xlabel("real episodes")
    a.set_ylabel("fraction of runs at >= 95 % of the optimum for good")
    a.set_ylim(0, 1.02)
    a.legend(loc="lower right", fontsize=8)
    a.set_title(f"{summary['suite']['n']} random scenarios x {summary['seeds']} seeds")
    e = np.sort(np.asarray(loc_errors, dtype=float))
    b.step(np.maximum(e, 1e-2), np.arange(1, len(e) + 1) / len(e), where="post", color="tab:blue", lw=2)
    for q, ls in ((0.5, "--"), (0.9, ":")):
        b.axvline(np.quantile(e, q), color="0.4", ls=ls, lw=1, label=f"{int(q * 100)}th pct {np.quantile(e, q):.1f} m")
    b.set_xscale("log")
    b.set_xlabel("localization error after 5 random flights [m]")
    b.set_ylabel("fraction of unknown nodes")
    b.legend(fontsize=8)
    b.set_title(f"{len(e)} node estimates")
    fig.tight_layout()
    save_figure(fig, path, overwrite=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--suite-seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "generalize")
    ap.add_argument("--backend", choices=["local", "ray"], default="local")
    ap.add_argument("--ray-address")
    ap.add_argument("--dp-episodes", type=int, default=5)
    ap.add_argument("--ma-episodes", type=int, default=10)
    ap.add_argument("--dqn-scenarios", type=int, default=3)
    ap.add_argument("--dqn-episodes", type=int, default=300)
    ap.add_argument("--results", type=Path, default=RESULTS / "generalization.json")
    ap.add_argument("--figure", type=Path, default=ROOT / "docs" / "figures" / "generalization.png")
    ap.add_argument("--raytraced", type=int, default=0, metavar="K",
                    help="also run both methods on ray-traced variants of the first K suite scenarios")
    ap.add_argument("--rt-samples", type=int, default=None, metavar="N",
                    help="rays per node of the ray-traced variants (default: paper-raytraced's, 4e6)")
    args = ap.parse_args(argv)
    if args.raytraced < 0:
        ap.error(f"--raytraced: must be >= 0 (got {args.raytraced})")

    from joblib import Parallel, delayed

    from skyharvest.experiments.report import load_runs
    from skyharvest.experiments.suite import write_suite
    from skyharvest.experiments.sweep import prepare_sweep, run_one, sweep

    t0 = time.perf_counter()
    suite_dir = args.out / "suite"
    if not (suite_dir / "suite.json").exists():
        write_suite(suite_dir, args.n, args.suite_seed)
    manifest = json.loads((suite_dir / "suite.json").read_text())
    if manifest.get("seed") != args.suite_seed or manifest.get("n", 0) < args.n:
        raise SystemExit(f"{suite_dir} holds suite seed {manifest.get('seed')} with {manifest.get('n')} scenarios, "
                         f"not --suite-seed {args.suite_seed} with >= {args.n}: use another --out")
    files = [str(suite_dir / s["file"]) for s in manifest["scenarios"]][: args.n]
    tags = {Path(s["file"]).stem: s["tags"] for s in manifest["scenarios"]}
    run_tags = {**tags, **{k + RT_SUFFIX: v + ["raytraced"] for k, v in tags.items()}}
    timings = {}
    t = time.perf_counter()
    sweep(files, ["model-aided-dp", "model-aided"], args.seeds,
          f"model-aided-dp={args.dp_episodes},model-aided={args.ma_episodes}", args.out / "sweep",
          backend=args.backend, jobs=args.jobs, ray_address=args.ray_address, progress=True)
    timings["model_aided_sweep_s"] = time.perf_counter() - t
    # The DQN context runs and the localization study share one pool, the long DQN runs first: three of them
    # alone on two workers would leave one idle for a whole run, and the short localization tasks fill in.
    loc_dir = args.out / "localization"
    loc_dir.mkdir(parents=True, exist_ok=True)
    dqn_out = args.out / "sweep-dqn"
    t = time.perf_counter()
    dqn_todo, dqn_cfg = [], None
    if args.dqn_scenarios > 0:
        if args.backend == "ray":
            sweep(files[: args.dqn_scenarios], ["dqn"], 1, str(args.dqn_episodes), dqn_out, backend="ray",
                  jobs=args.jobs, ray_address=args.ray_address, progress=False)
        else:
            dqn_todo, dqn_cfg, _ = prepare_sweep(files[: args.dqn_scenarios], ["dqn"], 1, str(args.dqn_episodes),
                                                 dqn_out)
    tasks = [delayed(run_one)(r, str(dqn_out), dqn_cfg) for r in dqn_todo]
    tasks += [delayed(_localize_one)(f, s, str(loc_dir)) for f in files for s in range(args.seeds)]
    loc = Parallel(n_jobs=args.jobs, backend="loky")(tasks)[len(dqn_todo):]
    timings["dqn_and_localization_s"] = time.perf_counter() - t
    variants = []
    if args.raytraced > 0:
        from skyharvest.scenario import load_scenario

        variants = write_raytraced_variants(files[: args.raytraced], args.out / "suite-raytraced", args.rt_samples)
        t = time.perf_counter()
        for v in variants:  # trace each world once here; the gain cache then serves every worker
            tb = time.perf_counter()
            world = load_scenario(v["file"]).world()
            v["build_s"] = time.perf_counter() - tb
            v["served"] = dict(getattr(world.channel, "last_build", {}) or {})
            print(f"ray-traced {v['stem']}: world {v['build_s']:.1f} s ({v['served']})", flush=True)
        timings["raytraced_build_s"] = time.perf_counter() - t
        t = time.perf_counter()
        sweep([v["file"] for v in variants], ["model-aided-dp", "model-aided"], args.seeds,
              f"model-aided-dp={args.dp_episodes},model-aided={args.ma_episodes}", args.out / "sweep-raytraced",
              backend=args.backend, jobs=args.jobs, ray_address=args.ray_address, progress=True)
        timings["raytraced_sweep_s"] = time.perf_counter() - t
    wall = time.perf_counter() - t0

    def _load(folder: Path) -> list[dict]:
        rs = load_runs(folder)
        attach_events(rs, folder)
        for r in rs:
            r["scenario_stem"] = Path(r["scenario_arg"]).stem
            r["run"] = f"{r['scenario_stem']}/seed{r['seed']}"
        return rs

    runs = _load(args.out / "sweep")
    summary = {
        **harness.header("generalization", argv, machine_extra={"python": sys.version.split()[0]}),
        "suite": {"n": args.n, "seed": args.suite_seed, "tags": {k: sum(k in v for v in tags.values())
                                                                for k in sorted({t for v in tags.values() for t in v})}},
        "suite_seed": int(manifest["seed"]), "suite_dir": str(suite_dir),
        "seeds": args.seeds, "targets": TARGETS, "timings_s": timings, "wall_minutes": wall / 60.0,
        "episodes": {"model-aided-dp": args.dp_episodes, "model-aided": args.ma_episodes},
        "methods": {},
    }

    def _methods(rs_all: list[dict]) -> dict:
        out = {}
        for m, within in (("model-aided-dp", TARGETS["dp_within"]), ("model-aided", TARGETS["ma_within"])):
            rs = [r for r in rs_all if r["method"] == m]
            if rs:
                out[m] = {**_method_summary(rs, within, run_tags), **bench_summary.method_extras(m, rs)}
        return out

    summary["methods"] = _methods(runs)
    dqn = load_runs(args.out / "sweep-dqn") if (args.out / "sweep-dqn" / "runs").is_dir() else []
    summary["dqn_context"] = [{"scenario": Path(r["scenario_arg"]).stem, "seed": r["seed"],
                               "real_episodes": len(r["curve"]), "real_episodes_to_95": r["real_episodes_to_95"],
                               "final_score": r["curve"][-1]["score"]} for r in dqn]
    errors = [e for row in loc for e in row["errors_m"]]
    rmse = {c: _quantiles([row["channel_rmse_db"][c] for row in loc]) for c in ("los", "nlos")}
    summary["localization"] = {"flights": 5, "errors_m": _quantiles(errors), "channel_rmse_db": rmse,
                               "cpu_seconds": _quantiles([row["cpu_seconds"] for row in loc]),
                               "beyond_15_m": int(np.sum(np.asarray(errors) > 15.0)), "estimates": len(errors)}
    ma_final = [r["localization_error_m"] for r in runs if r.get("localization_error_m")]
    summary["localization"]["final_in_runs_m"] = _quantiles([e for v in ma_final for e in v])
    summary["localization"]["calibration"] = bench_summary.calibration(loc)
    summary["localization"]["radius90_in_estimates"] = _has_radius90()
    summary["localization"]["radius90_in_run_results"] = any(
        row["radius90_m"] is not None for row in bench_summary.run_final_estimates(runs))
    rows = bench_summary.target_rows(summary["methods"], summary["localization"]["calibration"], TARGETS)
    L0 = summary["localization"]["errors_m"]
    if L0:
        rows += [(f"localization (5 random flights): median error <= {TARGETS['loc_median_m']:g} m",
                  f"{L0['median']:.2f} m", "yes" if L0["median"] <= TARGETS["loc_median_m"] else "**NO**"),
                 (f"localization (5 random flights): 90th percentile <= {TARGETS['loc_p90_m']:g} m",
                  f"{L0['p90']:.2f} m", "yes" if L0["p90"] <= TARGETS["loc_p90_m"] else "**NO**")]
    rows.append((f"whole benchmark wall time <= {TARGETS['wall_minutes']:g} min", f"{wall / 60:.1f} min",
                 "yes" if wall / 60 <= TARGETS["wall_minutes"] else "**NO**"))
    head = (f"Suite seed {summary['suite_seed']} ({len(files)} scenarios from {suite_dir}) x {args.seeds} seed(s); "
            f"planning {args.dp_episodes}, model-aided DQN {args.ma_episodes} real episodes per run"
            + ("" if args.ma_episodes >= 10 else f" (so DQN 'within 10' means for good by episode {args.ma_episodes})")
            + ".\n\n")
    md = head + bench_summary.markdown_table(rows)
    if not summary["localization"]["radius90_in_run_results"]:
        md += ("\nThe run results hold no radius90_m (runs/<id>.json: localization_error_m, estimated_positions, "
               "curve[].uncertainty_m), so the calibration over the runs' final estimates is not computed.\n")
    if variants:
        rt_runs = _load(args.out / "sweep-raytraced")
        rt_methods = _methods(rt_runs)
        summary["raytraced"] = {"k": args.raytraced, "sweep": str(args.out / "sweep-raytraced"),
                                "scenarios": variants, "methods": rt_methods,
                                "build_s": _quantiles([v["build_s"] for v in variants])}
        rt_rows = bench_summary.target_rows(rt_methods, None, TARGETS)
        builds = ", ".join(f"{v['stem']} {v['build_s']:.1f} s" for v in variants)
        md += (f"\nRay-traced variants of the first {len(variants)} scenario(s) of suite seed {summary['suite_seed']} "
               f"(world build, traced or from the cache: {builds}):\n\n" + bench_summary.markdown_table(rt_rows))
    summary["targets_markdown"] = md
    harness.write_json(args.results, summary, overwrite=True)
    _figure(summary, errors, args.figure)

    fmt = lambda v: "not reached" if v is None or not math.isfinite(v) else f"{v:g}"  # noqa: E731
    print("| method | runs | target | success | to 95 % median / p90 | worst final score | time/run (s) |")
    print("|---|---:|---|---:|---:|---:|---:|")
    for m, s in summary["methods"].items():
        rate = TARGETS["dp_rate"] if m == "model-aided-dp" else TARGETS["ma_rate"]
        print(f"| {m} | {s['runs']} | within {s['within']} in >= {rate:.0%} | {s['success_rate']:.1%} | "
              f"{fmt(s['to95_median'])} / {fmt(s['to95_p90'])} | {s['final_score_min']:.3f} | {s['seconds_median']:.1f} |")
    L = summary["localization"]["errors_m"]
    print(f"\nlocalization after 5 flights: median {L['median']:.2f} m (<= 3), p90 {L['p90']:.2f} m (<= 15), "
          f"max {L['max']:.1f} m over {L['n']} estimates")
    for d in summary["dqn_context"]:
        print(f"standard DQN {d['scenario']} seed {d['seed']}: to 95 % {fmt(d['real_episodes_to_95'])} "
              f"of {d['real_episodes']}, final {d['final_score']:.3f}")
    print(f"wall {wall / 60:.1f} min (<= 45); results {args.results}; figure {args.figure}")
    print("\n## Targets\n\n" + md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
