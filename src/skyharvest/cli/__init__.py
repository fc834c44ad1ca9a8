"""Command line: ``skyharvest COMMAND ...``. Bad input gives one error line and exit code 2.

The library below names its parameters in its messages (```out```, ```force=True```); only here do they
become the flags a command-line user typed (``--out``, ``--force``): ``for_the_command_line``.
"""

from __future__ import annotations

import argparse
import os
import re
import sys

from ..errors import SkyharvestError
from .learn import _add_localize
from .runs import _add_config, _add_report, _add_reproduce, _add_sweep, _add_train
from .world import _add_city, _add_oracle, _add_scenarios

EXIT_USAGE = 2
ALIASES = {"overwrite": "force"}  # library parameters whose flag has another name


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


def flags_of(parser: argparse.ArgumentParser, command: str | None) -> dict[str, str]:
    """Parameter name -> flag (``real_episodes`` -> ``--real-episodes``) of one command's options."""
    sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    p = sub.choices.get(command) if sub is not None and command else None
    out = {}
    for a in (p._actions if p is not None else []):
        longs = [s for s in a.option_strings if s.startswith("--")]
        if longs:
            out[a.dest] = longs[0]
    return out


def for_the_command_line(message: str, flags: dict[str, str]) -> str:
    """A library message in the command line's words: ```name``` -> its flag, ```name=True``` -> the
    switch, ```name='v'``` -> ``--name v``; a leading bare parameter name too (``real_episodes: ...``)."""

    def flag(name: str) -> str | None:
        return flags.get(ALIASES.get(name, name)) or flags.get(name)

    def quoted(m: re.Match) -> str:
        name, value = m.group(1), m.group(2)
        f = flag(name)
        if f is None:
            return m.group(0).strip("`")
        if value is None or value == "True":
            return f
        return f"{f} {value.strip(chr(39) + chr(34))}"

    text = re.sub(r"`(\w+)(?:=([^`]*))?`", quoted, message)
    lead = re.match(r"(\w+)(?=[ :])", text)
    if lead and flag(lead.group(1)) is not None:
        text = flag(lead.group(1)) + text[lead.end():]
    return text


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "no_cache", False):
        from ..gain_cache import ENV_DISABLE

        os.environ[ENV_DISABLE] = "1"  # inherited by local sweep workers
    try:
        return args.run(args)
    except SkyharvestError as exc:
        text = for_the_command_line(str(exc), flags_of(parser, getattr(args, "command", None)))
        print(f"skyharvest: error: {text}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"skyharvest: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:  # a last resort: sizes a file can set are bounded (limits.py) before any allocation
        print("skyharvest: error: out of memory (an input larger than this machine can hold; see the limits "
              "in docs/model.md)", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("skyharvest: interrupted", file=sys.stderr)
        return 130
