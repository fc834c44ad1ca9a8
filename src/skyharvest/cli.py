"""Command line: ``skyharvest COMMAND ...``. Bad input gives one error line and exit code 2."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .errors import SkyharvestError

EXIT_USAGE = 2


def _print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")


def _add_no_cache(p) -> None:
    p.add_argument("--no-cache", action="store_true", help="trace ray-traced worlds again: neither read nor "
                   "write the ray-tracing cache (also: SKYHARVEST_NO_CACHE=1)")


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
        description="Compute the exact optimal trajectory (maximum expected collected data, docs/model.md section 8) "
        "of a scenario in its true world by dynamic programming over (lattice position, battery).",
    )
    p.add_argument("scenario", help="scenario TOML file, or a builtin scenario name (paper)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object {optimal_expected_data, actions, trajectory} on stdout")
    p.add_argument("--plot", metavar="FILE.png", help="draw the city, nodes and optimal trajectory (Fig. 2 style)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    _add_no_cache(p)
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
        help="learn the channel from the anchors and localize the unknown nodes, from random safe flights "
        "or from a measurement campaign",
        description="Fly N real episodes in the true world with a seeded uniformly random safe policy (or read "
        "a measurement campaign with --measurements), log every measurement, learn the channel network from "
        "the anchors' measurements (classified by the 3D map) and localize every unknown node by map-aware "
        "PSO (paper section IV-A). Reports each node's estimate and its error against the scenario's node "
        "position, and the channel RMSE for LoS and NLoS (docs/model.md section 8).",
    )
    p.add_argument("scenario", help="scenario TOML file, or a builtin scenario name (paper)")
    p.add_argument("--flights", default=None, metavar="N", help="real episodes to fly (default 5; with "
                   "--measurements default 0: learn from the campaign alone)")
    p.add_argument("--measurements", metavar="FILE", help="measurement campaign (.csv or .parquet, columns "
                   "flight,x,y,node,gain_db and optional z; docs/model.md section 11) to learn from")
    p.add_argument("--export-measurements", metavar="FILE", help="write every measurement used (the flown "
                   "flights, and the --measurements / --log ones) as a campaign file (.csv or .parquet)")
    p.add_argument("--seed", default="0", metavar="S", help="random seed (>= 0; same seed, same result)")
    p.add_argument("--json", action="store_true", help="print one JSON object {estimates, channel_rmse_db, "
                   "measurements, seconds, ...} on stdout")
    p.add_argument("--plot", metavar="FILE.png", help="learned vs true channel, and the map with true and "
                   "estimated nodes")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot, --save-log or "
                   "--export-measurements file")
    p.add_argument("--save-log", metavar="FILE.npz", help="write every measurement (earlier --log ones included)")
    p.add_argument("--log", metavar="FILE.npz", help="add the measurements of an earlier --save-log of this scenario")
    _add_no_cache(p)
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
    from .learn.campaign import check_output, read_campaign, write_campaign
    from .learn.learned_world import run_pipeline
    from .learn.log import MeasurementLog, scenario_fingerprint
    from .scenario import load_scenario

    if args.measurements is not None and args.log is not None:
        raise SkyharvestError("--measurements and --log: pass one source of earlier measurements, not both")
    given = args.measurements is not None
    flights = _whole_number("--flights", args.flights or ("0" if given else "5"), 0 if given else 1)
    seed = _whole_number("--seed", args.seed, 0)
    _check_png(args.plot, args.force)
    check_output(args.export_measurements, args.force)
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
    if given:
        earlier = read_campaign(args.measurements, scenario, option="--measurements")
    result = run_pipeline(scenario, flights, seed, log=earlier)
    report = result.report
    if args.save_log is not None:
        result.log.save(args.save_log, overwrite=args.force)
    if args.export_measurements is not None:
        write_campaign(result.log, args.export_measurements, scenario.uav.altitude, overwrite=args.force)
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
        if given:
            print(f"campaign: {args.measurements}")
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
        if args.export_measurements:
            print(f"measurements: {args.export_measurements}")
        if args.plot:
            print(f"figure: {args.plot}")
    return 0


# ---- city -----------------------------------------------------------------------------------------
_GENERATOR_OPTIONS = ("seed", "block", "street", "lots", "height_scale", "height_range", "fill")
_GEOJSON_OPTIONS = ("crs", "height_key", "levels_key", "resolution", "default_height")


def _add_city(sub) -> None:
    p = sub.add_parser(
        "city",
        help="write a city file: a generated Manhattan grid, or real building footprints from GeoJSON",
        description="Generate a procedural city (docs/model.md section 3: blocks separated by streets, split "
        "into lots, Rayleigh heights truncated to a range), or with --from-geojson convert building footprints "
        "(Polygon / MultiPolygon features, e.g. an OpenStreetMap export) into boxes (docs/model.md section 12), "
        "and write it as a JSON city file usable in a scenario.",
    )
    p.add_argument("out", metavar="OUT.json", help="city file to write (refused if it exists, unless --force)")
    p.add_argument("--size", type=float, nargs=2, default=None, metavar=("LX", "LY"), help="map size [m] "
                   "(generator default 600 800; GeoJSON default: the footprints' bounding box from the origin)")
    g = p.add_argument_group("generated city")
    g.add_argument("--seed", type=int, help="random seed of the lots and heights (default 0)")
    g.add_argument("--block", type=float, nargs=2, metavar=("BX", "BY"), help="block size [m] (default 80 100)")
    g.add_argument("--street", type=float, help="street width [m] (default 20)")
    g.add_argument("--lots", type=int, nargs=2, metavar=("NX", "NY"), help="lots per block (default 2 2)")
    g.add_argument("--height-scale", type=float, help="Rayleigh scale of building heights [m] (default 15)")
    g.add_argument("--height-range", type=float, nargs=2, metavar=("LO", "HI"),
                   help="heights are truncated to this range [m] (default 5 40)")
    g.add_argument("--fill", type=float, help="probability that a lot holds a building (default 1)")
    j = p.add_argument_group("real city from GeoJSON")
    j.add_argument("--from-geojson", metavar="FILE.geojson", help="building footprints to convert")
    j.add_argument("--crs", choices=["lonlat", "metric"], help="coordinates: lonlat (GeoJSON's default; "
                   "projected to a local transverse Mercator, origin at the footprints' south-west corner) or "
                   "metric (metres, taken as they are)")
    j.add_argument("--height-key", metavar="KEY", help="property holding the height, e.g. 12 or \"12 m\" "
                   "(default height)")
    j.add_argument("--levels-key", metavar="KEY", help="property holding the number of levels, used x 3 m when "
                   "there is no height (default building:levels)")
    j.add_argument("--default-height", type=float, metavar="H", help="height [m] of footprints with neither "
                   "(default: such a footprint is refused)")
    j.add_argument("--resolution", type=float, metavar="R", help="widest slab [m] when a non-rectangular "
                   "footprint is cut into boxes (default 1)")
    p.add_argument("--name", help="city name (default: derived from size and seed, or the GeoJSON file name)")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(run=_run_city)


def _run_city(args) -> int:
    from .city import save_city

    out = Path(args.out)
    if out.exists() and not args.force:  # before any work
        raise SkyharvestError(f"{out}: already exists (refusing to overwrite; remove it or pass --force)")
    if args.from_geojson is not None:
        given = [o for o in _GENERATOR_OPTIONS if getattr(args, o) is not None]
        if given:
            raise SkyharvestError(f"--{given[0].replace('_', '-')}: a generator option; it has no meaning "
                                  "with --from-geojson")
        from .city_geojson import city_from_geojson

        kw = {k: getattr(args, k) for k in _GEOJSON_OPTIONS if getattr(args, k) is not None}
        city, rep = city_from_geojson(args.from_geojson, size=args.size, name=args.name, **kw)
        save_city(city, out, overwrite=args.force)
        worst = "" if rep.worst is None or rep.approximated == 0 else (
            f", worst {100 * rep.worst[1]:.2f} % ({rep.worst[0]})")
        print(f"wrote {args.out}: {len(city.boxes)} boxes from {rep.features} footprints ({rep.exact} exact "
              f"rectangles, {rep.approximated} approximated), {city.size[0]:g} x {city.size[1]:g} m, heights "
              f"{city.boxes[:, 4].min():.1f}-{city.max_height:.1f} m")
        print(f"area error: {rep.area_error:.2f} m^2 of {rep.footprint_area:.2f} m^2 "
              f"({100 * rep.relative_area_error:.3f} %){worst}")
        h = rep.heights
        print(f"heights from {h['height']} height, {h['levels']} levels, {h['default']} default; "
              f"{rep.clipped} footprints clipped to the map, {rep.dropped} dropped")
        if rep.projection:
            lon, lat = rep.origin_lonlat
            print(f"frame: {rep.projection}, origin (south-west corner) at lon {lon:.7f}, lat {lat:.7f}")
        return 0
    given = [o for o in _GEOJSON_OPTIONS if getattr(args, o) is not None]
    if given:
        raise SkyharvestError(f"--{given[0].replace('_', '-')}: needs --from-geojson")
    return _run_city_generator(args, save_city)


def _run_city_generator(args, save_city) -> int:
    from pydantic import ValidationError

    from .city import generate_city
    from .errors import ScenarioError
    from .scenario import GeneratorSpec, _first_error

    given = {k: getattr(args, k) for k in _GENERATOR_OPTIONS if getattr(args, k) is not None}
    if args.size is not None:
        given["size"] = args.size
    try:
        g = GeneratorSpec(**given)  # its defaults are the generator's defaults
    except ValidationError as exc:
        raise ScenarioError(f"city: --{_first_error(exc).replace('_', '-')}") from None
    city = generate_city(size=tuple(g.size), seed=g.seed, block=tuple(g.block), street=g.street,
                         lots=tuple(g.lots), height_scale=g.height_scale, height_range=tuple(g.height_range),
                         fill=g.fill, name=args.name)
    save_city(city, args.out, overwrite=args.force)
    print(f"wrote {args.out}: {len(city.boxes)} buildings, {city.size[0]:g} x {city.size[1]:g} m, "
          f"heights {city.boxes[:, 4].min():.1f}-{city.max_height:.1f} m")
    return 0


# ---- scenarios ------------------------------------------------------------------------------------
def _add_scenarios(sub) -> None:
    p = sub.add_parser(
        "scenarios",
        help="write a suite of N random, valid, diverse scenarios (for generalization benchmarks)",
        description="Draw N random scenarios (generated Manhattan cities and the EURECOM city, 3-12 nodes with "
        "1-3 anchors, some beside tall buildings, round trips, channel parameters across published urban "
        "ranges; the distribution is in docs/suite.md) and write DIR/sS_000.toml, DIR/sS_000.city.json, ... and "
        "DIR/suite.json (files, drawn parameters, tags). Same seed, byte-identical files; scenario i does "
        "not depend on N. Existing files are never overwritten without --force.",
    )
    p.add_argument("--n", default="30", metavar="N", help="number of scenarios (>= 1, default 30)")
    p.add_argument("--seed", default="0", metavar="S", help="random seed (>= 0, default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory to write the suite into")
    p.add_argument("--force", action="store_true", help="overwrite the suite's files if they exist")
    p.set_defaults(run=_run_scenarios)


def _run_scenarios(args) -> int:
    from collections import Counter

    from .experiments.suite import MANIFEST, write_suite

    n = _whole_number("--n", args.n, 1)
    seed = _whole_number("--seed", args.seed, 0)
    suite = write_suite(args.out, n, seed, force=args.force)
    tags = Counter(t for s in suite for t in s.tags)
    sizes = [s.params["lattice_positions"] for s in suite]
    print(f"wrote {n} scenarios to {args.out} (manifest {Path(args.out) / MANIFEST}); lattice "
          f"{min(sizes)}-{max(sizes)} positions; tags: {', '.join(f'{t} {c}' for t, c in sorted(tags.items()))}")
    return 0


# ---- train ----------------------------------------------------------------------------------------
def _add_train(sub) -> None:
    from .agents.train import METHODS

    p = sub.add_parser(
        "train",
        help="train one method for E real episodes, scored after each against the exact optimum",
        description="Train one method on a scenario. After every real episode the greedy policy's flight is "
        "scored by its expected data in the true world over the DP optimum (docs/model.md section 8). With --out, "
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
    from .agents.config import load_train_config
    from .agents.train import train
    from .scenario import load_scenario

    _check_png(args.plot, args.force)
    if args.resume and not args.out:
        raise SkyharvestError("--resume needs --out DIR (the run to continue)")
    cfg = load_train_config(args.config)
    scenario = load_scenario(args.scenario)
    result = train(scenario, args.method, args.seed, args.real_episodes, cfg, out=args.out, resume=args.resume,
                   progress=not args.quiet, tensorboard=args.tensorboard, measurements=args.measurements)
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
    _add_no_cache(p)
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
    _add_no_cache(p)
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
    _add_scenarios(sub)
    _add_train(sub)
    _add_sweep(sub)
    _add_report(sub)
    _add_reproduce(sub)
    _add_config(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "no_cache", False):
        from .gain_cache import ENV_DISABLE

        os.environ[ENV_DISABLE] = "1"  # inherited by local sweep workers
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
