"""Atomic writes: a result either appears whole or not at all, and never silently replaces another."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

from .errors import SkyharvestError


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None], *, overwrite: bool = False) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise SkyharvestError(f"{path}: already exists (refusing to overwrite; remove it or pass `overwrite=True`)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()
    return path


def atomic_write_text(path: str | os.PathLike, text: str, *, overwrite: bool = False) -> Path:
    return atomic_write(path, lambda p: p.write_text(text), overwrite=overwrite)


def atomic_write_json(path: str | os.PathLike, obj: Any, *, overwrite: bool = False) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=1) + "\n", overwrite=overwrite)


def read_json_object(path: Path, what: str) -> dict:
    """A JSON object the tool wrote (manifest, run summary, error record); one error line for anything else."""
    try:
        data = json.loads(Path(path).read_bytes())
    except OSError as exc:
        raise SkyharvestError(f"{path}: unreadable {what} ({exc.strerror or type(exc).__name__})") from None
    except (ValueError, RecursionError) as exc:  # bad UTF-8, bad JSON, absurd nesting or numbers
        raise SkyharvestError(f"{path}: unreadable {what} ({' '.join(str(exc).split())[:120]})") from None
    if not isinstance(data, dict):
        raise SkyharvestError(f"{path}: unreadable {what} (not a JSON object)")
    return data


def toml_value(v) -> str:
    """A TOML literal for a setting or scenario value (bool, int, float, str, list/tuple, inline table):
    the one TOML writer of the package (``tomllib`` reads, the standard library has no writer)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string is a JSON string for these plain names
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # shortest round-trip form, always with a '.' or an exponent (or inf/nan): a TOML float
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML form for {v!r}")
