"""Commands on worlds and their inputs: the DP oracle, cities, scenario suites."""

from __future__ import annotations

from pathlib import Path

from ..errors import SkyharvestError
from .common import _add_no_cache, _check_png, _print_json, _whole_number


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
                   help="print one JSON object {optimal_expected_data, actions, trajectory} on stdout; for a fleet "
                   "{best_expected_data, upper_bound, exact, actions (one list per UAV), trajectories}")
    p.add_argument("--plot", metavar="FILE.png", help="draw the city, nodes and optimal trajectory (Fig. 2 style)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    _add_no_cache(p)
    p.set_defaults(run=_run_oracle)


def _run_oracle(args) -> int:
    from ..planner import optimal_plan
    from ..scenario import load_scenario
    from ..world import ACTION_NAMES

    _check_png(args.plot, args.force)
    scenario = load_scenario(args.scenario)
    if scenario.is_fleet:
        return _run_fleet_oracle(args, scenario)
    world = scenario.world()
    plan = optimal_plan(world)
    if args.plot:
        from ..plotting import save_figure, world_figure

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


def _run_fleet_oracle(args, scenario) -> int:
    from ..fleet import Fleet
    from ..fleet_planner import best_plan
    from ..world import ACTION_NAMES

    fleet = Fleet.from_scenario(scenario)
    plan = best_plan(fleet)
    kind = "exact optimum" if plan.exact else "best joint plan known"
    if args.plot:
        from ..plotting import fleet_figure, save_figure

        title = f"{scenario.source}: {kind} {plan.best_expected_data:.4f} bits/s/Hz"
        save_figure(fleet_figure(fleet, plan.trajectories, title=title), args.plot, overwrite=args.force)
    if args.json:
        _print_json(plan.to_json())
    else:
        print(f"scenario: {scenario.source} ({fleet.n} UAVs)")
        print(f"{kind}: {plan.best_expected_data:.6f} bits/s/Hz; upper bound {plan.upper_bound:.6f} "
              f"(gap {100 * (1 - plan.best_expected_data / plan.upper_bound):.2f} %)")
        for u, acts in enumerate(plan.actions):
            print(f"uav {u} ({len(acts)} steps): {' '.join(ACTION_NAMES[a] for a in acts)}")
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
    from ..city import save_city

    out = Path(args.out)
    if out.exists() and not args.force:  # before any work
        raise SkyharvestError(f"{out}: already exists (refusing to overwrite; remove it or pass --force)")
    if args.from_geojson is not None:
        given = [o for o in _GENERATOR_OPTIONS if getattr(args, o) is not None]
        if given:
            raise SkyharvestError(f"--{given[0].replace('_', '-')}: a generator option; it has no meaning "
                                  "with --from-geojson")
        from ..city_geojson import city_from_geojson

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
        if rep.source_crs:
            print(f"input crs: {rep.source_crs} (the file's crs member), transformed to lon/lat first")
        if rep.repaired:
            print(f"repaired {rep.repaired} footprints with invalid rings (first {rep.repair_note[0]}: "
                  f"{rep.repair_note[1]})")
        return 0
    given = [o for o in _GEOJSON_OPTIONS if getattr(args, o) is not None]
    if given:
        raise SkyharvestError(f"--{given[0].replace('_', '-')}: needs --from-geojson")
    return _run_city_generator(args, save_city)


def _run_city_generator(args, save_city) -> int:
    from pydantic import ValidationError

    from ..city import generate_city
    from ..errors import ScenarioError
    from ..scenario import GeneratorSpec, _first_error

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
    p.add_argument("--uavs", default="1", metavar="U", help="UAVs per scenario (default 1; >= 2: a fleet suite, "
                   "files sSuU_000.toml, docs/model.md section 15)")
    p.add_argument("--force", action="store_true", help="overwrite the suite's files if they exist")
    p.set_defaults(run=_run_scenarios)


def _run_scenarios(args) -> int:
    from collections import Counter

    from ..experiments.suite import MANIFEST, write_suite

    n = _whole_number("--n", args.n, 1)
    seed = _whole_number("--seed", args.seed, 0)
    uavs = _whole_number("--uavs", args.uavs, 1)
    suite = write_suite(args.out, n, seed, force=args.force, uavs=uavs)
    tags = Counter(t for s in suite for t in s.tags)
    sizes = [s.params["lattice_positions"] for s in suite]
    print(f"wrote {n} scenarios to {args.out} (manifest {Path(args.out) / MANIFEST}); lattice "
          f"{min(sizes)}-{max(sizes)} positions; tags: {', '.join(f'{t} {c}' for t, c in sorted(tags.items()))}")
    return 0
