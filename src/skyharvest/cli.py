"""Command line: ``skyharvest COMMAND ...``. Bad input gives one error line and exit code 2."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import SkyharvestError

EXIT_USAGE = 2


def _print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")


def _check_png(path: str | None, force: bool) -> None:
    """Refuse before any work is done, so a bad path never costs a run."""
    if path is None:
        return
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise SkyharvestError(f"--plot {path}: the figure must be a .png file")
    if p.exists() and not force:
        raise SkyharvestError(f"--plot {path}: already exists (refusing to overwrite; pass --force)")


# ---- oracle ----------------------------------------------------------------------------------------
def _add_oracle(sub) -> None:
    p = sub.add_parser(
        "oracle",
        help="exact optimum of a scenario by dynamic programming",
        description="Compute the exact optimal trajectory (maximum expected collected data, SPEC section 8) "
        "of a scenario in its true world by dynamic programming over (lattice position, battery).",
    )
    p.add_argument("scenario", help="scenario TOML file, or a builtin scenario name (paper)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object {optimal_expected_data, actions, trajectory} on stdout")
    p.add_argument("--plot", metavar="FILE.png", help="draw the city, nodes and optimal trajectory (Fig. 2 style)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    p.set_defaults(run=_run_oracle)


def _run_oracle(args) -> int:
    from .planner import optimal_plan
    from .scenario import load_scenario
    from .world import ACTION_NAMES

    _check_png(args.plot, args.force)
    scenario = load_scenario(args.scenario)
    world = scenario.world()
    plan = optimal_plan(world)
    if args.plot:
        from .plotting import save_figure, world_figure

        title = f"{scenario.source}: optimum {plan.expected_data:.4f} bits/s/Hz"
        save_figure(world_figure(world, plan.trajectory, title=title), args.plot, overwrite=args.force)
    if args.json:
        _print_json(plan.to_json())
    else:
        names = " ".join(ACTION_NAMES[a] for a in plan.actions)
        print(f"scenario: {scenario.source}")
        print(f"optimal expected data: {plan.expected_data:.6f} bits/s/Hz over {len(plan.actions)} steps")
        print(f"actions: {names}")
        if args.plot:
            print(f"figure: {args.plot}")
    return 0


# ---- localize -------------------------------------------------------------------------------------
def _add_localize(sub) -> None:
    p = sub.add_parser(
        "localize",
        help="fly random safe episodes, learn the channel from the anchors and localize the unknown nodes",
        description="Fly N real episodes in the true world with a seeded uniformly random safe policy, log "
        "every measurement, learn the channel network from the anchors' measurements (classified by the 3D "
        "map) and localize every unknown node by map-aware PSO (paper section IV-A). Reports each node's "
        "estimate and error and the channel RMSE for LoS and NLoS (SPEC section 8).",
    )
    p.add_argument("scenario", help="scenario TOML file, or a builtin scenario name (paper)")
    p.add_argument("--flights", default="5", metavar="N", help="real episodes to fly (>= 1, default 5)")
    p.add_argument("--seed", default="0", metavar="S", help="random seed (>= 0; same seed, same result)")
    p.add_argument("--json", action="store_true", help="print one JSON object {estimates, channel_rmse_db, "
                   "measurements, seconds, ...} on stdout")
    p.add_argument("--plot", metavar="FILE.png", help="learned vs true channel, and the map with true and "
                   "estimated nodes")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot or --save-log file")
    p.add_argument("--save-log", metavar="FILE.npz", help="write every measurement (earlier --log ones included)")
    p.add_argument("--log", metavar="FILE.npz", help="add the measurements of an earlier --save-log of this scenario")
    p.set_defaults(run=_run_localize)


def _whole_number(option: str, text: str, low: int) -> int:
    try:
        value = int(text, 10)
    except (TypeError, ValueError):
        raise SkyharvestError(f"{option}: must be a whole number >= {low} (got {text!r})") from None
    if value < low:
        raise SkyharvestError(f"{option}: must be a whole number >= {low} (got {value})")
    return value


def _run_localize(args) -> int:
    from .learn.learned_world import run_pipeline
    from .learn.log import MeasurementLog, scenario_fingerprint
    from .scenario import load_scenario

    flights = _whole_number("--flights", args.flights, 1)
    seed = _whole_number("--seed", args.seed, 0)
    _check_png(args.plot, args.force)
    if args.save_log is not None:
        out = Path(args.save_log)
        if out.suffix.lower() != ".npz":
            raise SkyharvestError(f"--save-log {args.save_log}: the log must be a .npz file")
        if out.exists() and not args.force:
            raise SkyharvestError(f"--save-log {args.save_log}: already exists (refusing to overwrite; pass --force)")
    scenario = load_scenario(args.scenario)
    earlier = None
    if args.log is not None:
        earlier = MeasurementLog.load(args.log, n_nodes=len(scenario.nodes_xy), fingerprint=scenario_fingerprint(scenario))
    result = run_pipeline(scenario, flights, seed, log=earlier)
    report = result.report
    if args.save_log is not None:
        result.log.save(args.save_log, overwrite=args.force)
    if args.plot:
        from .learn.plots import localization_figure
        from .plotting import save_figure

        fig = localization_figure(scenario, result.log, result.channel, result.estimates, report)
        save_figure(fig, args.plot, overwrite=args.force)
    if args.json:
        _print_json(report.to_json())
    else:
        r = report.channel_rmse_db
        fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
        print(f"scenario: {scenario.source}")
        print(f"flights: {report.flights} ({report.new_flights} new), measurements: {report.measurements}")
        for e in report.estimates:
            x, y = e.position
            print(f"node {e.node}: estimate ({x:.2f}, {y:.2f}), error {e.error_m:.2f} m")
        print(f"channel RMSE: LoS {fmt(r['los'])} dB, NLoS {fmt(r['nlos'])} dB")
        print(f"learning + localization: {report.seconds:.2f} s")
        for note in report.notes:
            print(f"note: {note}")
        if args.save_log:
            print(f"log: {args.save_log}")
        if args.plot:
            print(f"figure: {args.plot}")
    return 0


# ---- city -----------------------------------------------------------------------------------------
def _add_city(sub) -> None:
    p = sub.add_parser(
        "city",
        help="generate a Manhattan-grid city and save it as a city file",
        description="Generate a procedural city (SPEC section 3: blocks separated by streets, split into lots, "
        "Rayleigh heights truncated to a range) and write it as a JSON city file usable in a scenario.",
    )
    p.add_argument("out", metavar="FILE.json", help="city file to write (refused if it exists, unless --force)")
    p.add_argument("--size", type=float, nargs=2, default=[600.0, 800.0], metavar=("LX", "LY"), help="map size [m]")
    p.add_argument("--seed", type=int, default=0, help="random seed of the lots and heights")
    p.add_argument("--block", type=float, nargs=2, default=[80.0, 100.0], metavar=("BX", "BY"),
                   help="block size [m]")
    p.add_argument("--street", type=float, default=20.0, help="street width [m]")
    p.add_argument("--lots", type=int, nargs=2, default=[2, 2], metavar=("NX", "NY"), help="lots per block")
    p.add_argument("--height-scale", type=float, default=15.0, help="Rayleigh scale of building heights [m]")
    p.add_argument("--height-range", type=float, nargs=2, default=[5.0, 40.0], metavar=("LO", "HI"),
                   help="heights are truncated to this range [m]")
    p.add_argument("--fill", type=float, default=1.0, help="probability that a lot holds a building")
    p.add_argument("--name", help="city name (default: derived from size and seed)")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(run=_run_city)


def _run_city(args) -> int:
    from pydantic import ValidationError

    from .city import generate_city, save_city
    from .errors import ScenarioError
    from .scenario import GeneratorSpec, _first_error

    try:
        g = GeneratorSpec(size=args.size, seed=args.seed, block=args.block, street=args.street, lots=args.lots,
                          height_scale=args.height_scale, height_range=args.height_range, fill=args.fill)
    except ValidationError as exc:
        raise ScenarioError(f"city: --{_first_error(exc).replace('_', '-')}") from None
    city = generate_city(size=tuple(g.size), seed=g.seed, block=tuple(g.block), street=g.street,
                         lots=tuple(g.lots), height_scale=g.height_scale, height_range=tuple(g.height_range),
                         fill=g.fill, name=args.name)
    save_city(city, args.out, overwrite=args.force)
    print(f"wrote {args.out}: {len(city.boxes)} buildings, {city.size[0]:g} x {city.size[1]:g} m, "
          f"heights {city.boxes[:, 4].min():.1f}-{city.max_height:.1f} m")
    return 0


# ---- train ----------------------------------------------------------------------------------------
def _add_train(sub) -> None:
    from .agents.train import METHODS

    p = sub.add_parser(
        "train",
        help="train one method for E real episodes, scored after each against the exact optimum",
        description="Train one method on a scenario. After every real episode the greedy policy's flight is "
        "scored by its expected data in the true world over the DP optimum (SPEC section 8). With --out, "
        "the run is checkpointed atomically after each real episode and --resume continues it.",
    )
    p.add_argument("scenario", help="scenario TOML file, or a builtin scenario name (paper)")
    p.add_argument("--method", required=True, choices=METHODS, help="model-aided: Algorithm 1; dqn: standard "
                   "DQN (one-hot state); dqn-raw: standard DQN (raw state, the paper's); map-dqn: map-based DDQN "
                   "with the true radio map (Bayerlein et al. 2020); map-dqn-mlp: radio-map crops + MLP; "
                   "model-aided-dp: DP on the learned world")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same result)")
    p.add_argument("--real-episodes", type=int, required=True, metavar="E", help="real-world episodes to fly")
    p.add_argument("--out", metavar="DIR", help="run directory: checkpoint.pt, result.json, final.png")
    p.add_argument("--resume", action="store_true", help="continue the checkpointed run in --out")
    p.add_argument("--config", metavar="FILE.toml", help="training settings (see `skyharvest config`)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    p.add_argument("--plot", metavar="FILE.png", help="final trajectory with estimated vs true nodes (Fig. 2)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    p.add_argument("--tensorboard", action="store_true", help="also write TensorBoard scalars to OUT/tb "
                   "(needs the tensorboard extra); OUT/events.jsonl is always written")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_run_train)


def _run_train(args) -> int:
    from .agents.config import load_train_config
    from .agents.train import train
    from .scenario import load_scenario

    _check_png(args.plot, args.force)
    if args.resume and not args.out:
        raise SkyharvestError("--resume needs --out DIR (the run to continue)")
    cfg = load_train_config(args.config)
    scenario = load_scenario(args.scenario)
    result = train(scenario, args.method, args.seed, args.real_episodes, cfg, out=args.out, resume=args.resume,
                   progress=not args.quiet, tensorboard=args.tensorboard)
    if args.plot or args.out:
        from .experiments.report import figure_trajectory
        from .plotting import save_figure

        run = {**result.to_json(), "scenario_arg": args.scenario}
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
    from .agents.config import TrainConfig, config_to_toml

    sys.stdout.write(config_to_toml(TrainConfig()))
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
    p.set_defaults(run=_run_sweep)


def _run_sweep(args) -> int:
    from .agents.config import load_train_config
    from .experiments.sweep import sweep

    cfg = load_train_config(args.config).to_dict()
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
                       "real episodes to 95 % and final scores per method.")
    p.add_argument("dir", metavar="DIR", help="sweep directory")
    p.add_argument("--report-dir", metavar="OUT", help="where to write (default DIR/report)")
    p.set_defaults(run=_run_report)


def _run_report(args) -> int:
    from .experiments.report import make_report

    written = make_report(args.dir, args.report_dir)
    for name, path in written.items():
        print(f"{name}: {path}")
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
    from .experiments.reproduce import reproduce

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="skyharvest",
        description="Model-aided deep RL for sample-efficient UAV data-harvesting trajectories.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_oracle(sub)
    _add_localize(sub)
    _add_city(sub)
    _add_train(sub)
    _add_sweep(sub)
    _add_report(sub)
    _add_reproduce(sub)
    _add_config(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except SkyharvestError as exc:
        print(f"skyharvest: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"skyharvest: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("skyharvest: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
