"""Command line: ``skyharvest COMMAND ...``. Bad input gives one error line and exit code 2."""

from __future__ import annotations

import argparse
import json
import sys

from .errors import SkyharvestError

EXIT_USAGE = 2


def _print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")


def _check_png(path: str | None, force: bool) -> None:
    """Refuse before any work is done, so a bad path never costs a run."""
    if path is None:
        return
    from pathlib import Path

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="skyharvest",
        description="Model-aided deep RL for sample-efficient UAV data-harvesting trajectories.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_oracle(sub)
    _add_city(sub)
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
