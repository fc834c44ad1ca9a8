"""What every command shares: JSON output, the ray-tracing cache switch, checked figure paths and counts."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import SkyharvestError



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


def _whole_number(option: str, text: str, low: int) -> int:
    try:
        value = int(text, 10)
    except (TypeError, ValueError):
        raise SkyharvestError(f"{option}: must be a whole number >= {low} (got {text!r})") from None
    if value < low:
        raise SkyharvestError(f"{option}: must be a whole number >= {low} (got {value})")
    return value
