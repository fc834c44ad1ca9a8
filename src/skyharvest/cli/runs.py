"""Commands that train and compare agents: train, config, sweep, report, reproduce."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import SkyharvestError
from .common import _add_no_cache, _check_png, _print_json


# ---- train ----------------------------------------------------------------------------------------
def _add_train(sub) -> None:
    from ..agents import registry

    p = sub.add_parser(
        "train",
        help="train one method for E real episodes, scored after each against the exact optimum (a fleet: the "
        "best-known joint plan)",
        description="Train one method on a scenario. After every real episode the greedy policy's flight is "
        "scored by its expected data in the true world over the DP optimum (docs/model.md section 8; for a fleet, "
        "[[uavs]], over the best-known joint plan, section 15, with a fleet-* method), and so is "
        "the flight the episode flew (each curve point's flown_score and flown_actions). With --out, "
        "the run is checkpointed atomically after each real episode and --resume continues it.",
    )
    p.add_argument("scenario", help="scenario TOML file, or a builtin scenario name (paper)")
    p.add_argument("--method", required=True, choices=registry.names(), help=registry.help_text())
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same result)")
    p.add_argument("--real-episodes", type=int, required=True, metavar="E", help="real-world episodes to fly")
    p.add_argument("--out", metavar="DIR", help="run directory: checkpoint.pt, result.json, final.png")
    p.add_argument("--resume", action="store_true", help="continue the checkpointed run in --out")
    p.add_argument("--config", metavar="FILE.toml", help="training settings (see `skyharvest config`)")
    p.add_argument("--measurements", metavar="FILE", help="model-aided methods: start the measurement log from "
                   "this campaign (.csv or .parquet, docs/model.md section 11) and learn the world from it "
                   "before the first real flight; its flights are not counted as real episodes")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    p.add_argument("--plot", metavar="FILE.png", help="final trajectory with estimated vs true nodes (Fig. 2)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    p.add_argument("--tensorboard", action="store_true", help="also write TensorBoard scalars to OUT/tb "
                   "(needs the tensorboard extra); OUT/events.jsonl is always written")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_no_cache(p)
    p.set_defaults(run=_run_train)


def _run_train(args) -> int:
    from ..agents.train import train
    from ..scenario import load_scenario
    from ..settings import load_settings

    _check_png(args.plot, args.force)
    if args.resume and not args.out:
        raise SkyharvestError("--resume needs --out DIR (the run to continue)")
    cfg = load_settings(args.config)
    scenario = load_scenario(args.scenario)
    result = train(scenario, args.method, args.seed, args.real_episodes, cfg, out=args.out, resume=args.resume,
                   progress=not args.quiet, tensorboard=args.tensorboard, measurements=args.measurements)
    if args.plot or args.out:
        from ..experiments.records import figure_inputs
        from ..experiments.report import figure_trajectory
        from ..plotting import save_figure

        run = {**result.to_json(), "scenario_arg": args.scenario,
               "figure": figure_inputs(scenario, result.curve[-1]["actions"])}
        if args.out:
            save_figure(figure_trajectory(run), Path(args.out) / "final.png", overwrite=True)
        if args.plot:
            save_figure(figure_trajectory(run), args.plot, overwrite=args.force)
    if args.json:
        _print_json(result.to_json())
    else:
        last = result.curve[-1]
        print(f"{args.method}, seed {args.seed}: score {last['score']:.4f} after {last['real_episodes']} real "
              f"episodes ({last['expected_data']:.3f} of {result.optimum:.3f} bits/s/Hz); "
              f"real episodes to 95 %: {result.real_episodes_to_95}; {result.seconds:.1f} s")
        flown = [c["flown_expected_data"] for c in result.curve]
        print(f"flown: first flight {result.curve[0]['flown_score']:.4f} of the optimum; all {len(flown)} flights "
              f"{sum(flown):.3f} bits/s/Hz, {sum(flown) / (len(flown) * result.optimum):.4f} of "
              f"{len(flown)} x the optimum")
        if result.localization_error_m:
            errs = ", ".join(f"{e:.2f}" for e in result.localization_error_m)
            print(f"localization error of unknown nodes [m]: {errs}")
    return 0


# ---- config ---------------------------------------------------------------------------------------
def _add_config(sub) -> None:
    p = sub.add_parser("config", help="print the default training settings as TOML (edit, pass to --config)",
                       description="Print every training hyperparameter with its default, as a TOML file "
                       "that `train --config`, `sweep --config` accept.")
    p.set_defaults(run=_run_config)


def _run_config(args) -> int:
    from ..settings import TrainConfig, settings_to_toml

    sys.stdout.write(settings_to_toml(TrainConfig()))
    return 0


# ---- sweep ----------------------------------------------------------------------------------------
def _add_sweep(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="many runs (scenarios x methods x seeds), resumable, locally or on Ray",
        description="Run every (scenario, method, seed); each finished run is written to DIR/runs/ "
        "atomically. Re-running the same command skips finished runs and redoes missing or failed ones.",
    )
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="scenario files or builtin names")
    p.add_argument("--methods", required=True, help="comma-separated methods, e.g. model-aided,dqn")
    p.add_argument("--seeds", type=int, required=True, metavar="N", help="seeds 0..N-1")
    p.add_argument("--real-episodes", required=True, metavar="E",
                   help="real episodes per run: a number, or per method (model-aided=20,dqn=300)")
    p.add_argument("--out", required=True, metavar="DIR", help="sweep directory")
    p.add_argument("--backend", choices=["local", "ray"], default="local", help="process pool, or Ray tasks")
    p.add_argument("--jobs", type=int, default=1, metavar="J", help="parallel runs (local workers / Ray CPUs)")
    p.add_argument("--ray-address", metavar="ADDR", help="existing Ray cluster (default: start a local one)")
    p.add_argument("--config", metavar="FILE.toml", help="training settings (see `skyharvest config`)")
    p.add_argument("--tensorboard", action="store_true", help="TensorBoard scalars per run in DIR/work/RUN/tb")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_no_cache(p)
    p.set_defaults(run=_run_sweep)


def _run_sweep(args) -> int:
    from ..experiments.sweep import sweep
    from ..settings import load_settings

    cfg = load_settings(args.config).to_dict()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    counts = sweep(args.scenarios, methods, args.seeds, args.real_episodes, args.out, backend=args.backend,
                   jobs=args.jobs, ray_address=args.ray_address, config=cfg, progress=not args.quiet,
                   tensorboard=args.tensorboard)
    print(f"sweep {args.out}: {counts['total']} runs, {counts['skipped']} already finished, "
          f"{counts['ok']} ran, {counts['error']} failed")
    return 1 if counts["error"] else 0


# ---- report ---------------------------------------------------------------------------------------
def _add_report(sub) -> None:
    p = sub.add_parser("report", help="figures and tables from a sweep directory",
                       description="Fig. 1 (collected data vs real episodes), Fig. 2 (final trajectory and "
                       "estimated nodes), localization error vs real episodes, and a markdown + CSV table of "
                       "real episodes to 95 % and final scores per method; then what the real flights "
                       "collected: first-flight flown score, cumulative data over the first N flights over N x "
                       "the optimum and its regret (table, flown.csv, cumulative_data.png).")
    p.add_argument("dir", metavar="DIR", help="sweep directory")
    p.add_argument("--report-dir", metavar="OUT", help="where to write (default DIR/report)")
    p.add_argument("--rebuild-figures", action="store_true", help="draw Fig. 2 of runs summarised by an older "
                   "version by loading the scenario file they name (only for a sweep folder you trust)")
    _add_no_cache(p)
    p.set_defaults(run=_run_report)


def _run_report(args) -> int:
    from ..experiments.report import make_report

    notes: list[str] = []
    written = make_report(args.dir, args.report_dir, notes=notes, rebuild_figures=args.rebuild_figures)
    for name, path in written.items():
        print(f"{name}: {path}")
    for note in notes:
        print(f"note: {note.replace('(rebuild_figures ', '(--rebuild-figures ')}")
    return 0


# ---- reproduce ------------------------------------------------------------------------------------
def _add_reproduce(sub) -> None:
    p = sub.add_parser("reproduce", help="the paper's comparison in one command, then the report",
                       description="Model-aided DQN, model-aided planning, map-based DQN and standard DQN on "
                       "the paper scenario, 10 seeds (--quick: 3 seeds, fewer episodes), then `report`.")
    p.add_argument("--quick", action="store_true", help="a few minutes instead of half an hour")
    p.add_argument("--out", metavar="DIR", default=None, help="sweep directory (default runs/reproduce[-quick])")
    p.add_argument("--jobs", type=int, default=2, metavar="J", help="parallel runs")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--ray-address", metavar="ADDR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_reproduce)


def _run_reproduce(args) -> int:
    from ..experiments.reproduce import reproduce

    out = args.out or ("runs/reproduce-quick" if args.quick else "runs/reproduce")
    res = reproduce(out, quick=args.quick, jobs=args.jobs, backend=args.backend, ray_address=args.ray_address,
                    progress=not args.quiet)
    c = res["counts"]
    print(f"reproduce {out}: {c['total']} runs ({c['skipped']} already finished, {c['ok']} ran, "
          f"{c['error']} failed)")
    print((Path(out) / "report" / "summary.md").read_text(), end="")
    for name, path in res["report"].items():
        print(f"{name}: {path}")
    return 1 if c["error"] else 0
