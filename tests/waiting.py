"""Wait for an event a run writes (a file, a number of log rows), not for a fixed time."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest


def rows(path: Path) -> int:
    """Whole JSON rows in an ``events.jsonl`` (0 while it does not exist)."""
    try:
        lines = Path(path).read_text(errors="replace").splitlines()
    except FileNotFoundError:
        return 0
    n = 0
    for line in lines:
        try:
            json.loads(line)
            n += 1
        except ValueError:
            pass
    return n


def wait_for(condition, proc, what: str, timeout: float = 900.0) -> None:
    """Poll ``condition()`` until it holds; fail at once if ``proc`` exits first (the event cannot come)."""
    deadline = time.monotonic() + timeout  # only a guard against a hung run; the event normally comes in seconds
    while not condition():
        if proc.poll() is not None:
            pytest.fail(f"the process ended (exit {proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no {what} after {timeout:.0f} s")
        time.sleep(0.01)
