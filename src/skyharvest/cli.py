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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="skyharvest",
        description="Model-aided deep RL for sample-efficient UAV data-harvesting trajectories.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_oracle(sub)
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
