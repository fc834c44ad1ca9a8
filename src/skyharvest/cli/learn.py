"""``skyharvest localize``: fly random safe flights (or read a campaign), learn the channel, locate the nodes."""

from __future__ import annotations

from pathlib import Path

from ..errors import SkyharvestError
from .common import _add_no_cache, _check_png, _print_json, _whole_number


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




def _run_localize(args) -> int:
    from ..learn.campaign import check_output, read_campaign, write_campaign
    from ..learn.pipeline import run_pipeline
    from ..learn.log import MeasurementLog, scenario_fingerprint
    from ..scenario import load_scenario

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
        earlier.check_fits(scenario, f"--log {args.log}")
    if given:
        earlier = read_campaign(args.measurements, scenario, option="--measurements")
    result = run_pipeline(scenario, flights, seed, log=earlier)
    report = result.report
    if args.save_log is not None:
        result.log.save(args.save_log, overwrite=args.force)
    if args.export_measurements is not None:
        write_campaign(result.log, args.export_measurements, scenario.uav.altitude, overwrite=args.force)
    if args.plot:
        from ..learn.plots import localization_figure
        from ..plotting import save_figure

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
