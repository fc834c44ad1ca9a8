"""Atomic writes: a result either appears whole or not at all, and never silently replaces another."""

from __future__ import annotations

import json
import os
import re
import stat
import tempfile
from pathlib import Path
from typing import Any, Callable

from .errors import SkyharvestError


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None], *, overwrite: bool = False) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise SkyharvestError(f"{path}: already exists (refusing to overwrite; remove it or pass `overwrite=True`)")
    tmp_path = None
    try:  # an OSError names the file the user asked for, never our temporary one
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        tmp_path = Path(tmp)
        write(tmp_path)
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    except OSError as exc:
        raise SkyharvestError(f"{path}: could not be written ({exc.strerror or type(exc).__name__})") from None
    finally:
        if tmp_path is not None and tmp_path.exists():
            tmp_path.unlink()
    return path


def atomic_write_text(path: str | os.PathLike, text: str, *, overwrite: bool = False) -> Path:
    return atomic_write(path, lambda p: p.write_text(text), overwrite=overwrite)


def atomic_write_json(path: str | os.PathLike, obj: Any, *, overwrite: bool = False) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=1) + "\n", overwrite=overwrite)


def _unreadable(path, what: str, exc: OSError) -> SkyharvestError:
    return SkyharvestError(f"{path}: unreadable {what} ({exc.strerror or type(exc).__name__})")


def _check_stat(st: os.stat_result, path, what: str, cap: int) -> None:
    """A regular file of at most ``cap`` bytes, or one error line."""
    if not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file (a FIFO, device or socket)"
        raise SkyharvestError(f"{path}: unreadable {what} ({kind})")
    if st.st_size > cap:
        raise SkyharvestError(f"{path}: {what} of {st.st_size} bytes is over the limit of {cap} bytes")


def read_regular_bytes(path: str | os.PathLike, what: str, *, max_bytes: int | None = None) -> bytes:
    """The bytes of a regular file, or one error line: a FIFO, device or directory is refused without
    blocking (it is opened non-blocking and checked before a byte is read), and so is a file over
    ``max_bytes`` (default ``limits.MAX_TEXT_FILE_BYTES``)."""
    from . import limits

    path = Path(path)
    cap = limits.MAX_TEXT_FILE_BYTES if max_bytes is None else max_bytes
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise _unreadable(path, what, exc) from None
    try:
        _check_stat(os.fstat(fd), path, what, cap)
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(cap + 1)
    except OSError as exc:
        raise _unreadable(path, what, exc) from None
    finally:
        os.close(fd)
    if len(data) > cap:  # it grew after the check
        raise SkyharvestError(f"{path}: {what} is over the limit of {cap} bytes")
    return data


def check_regular_file(path: str | os.PathLike, what: str, *, max_bytes: int | None = None) -> Path:
    """Refuse (one line) a path that is not a regular file within ``max_bytes``, for readers that open the
    file themselves (numpy, torch): a FIFO given as a file would block them for ever."""
    from . import limits

    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise _unreadable(path, what, exc) from None
    _check_stat(st, path, what, limits.MAX_BINARY_FILE_BYTES if max_bytes is None else max_bytes)
    return path


def read_text(path: str | os.PathLike, what: str, *, max_bytes: int | None = None, encoding: str = "utf-8",
              nested: bool = False) -> str:
    """A regular text file (see ``read_regular_bytes``) decoded as UTF-8, or one error line; ``nested``: a
    TOML or JSON text, refused when nested deeper than ``limits.MAX_NESTING`` (``check_nesting``)."""
    data = read_regular_bytes(path, what, max_bytes=max_bytes)
    try:
        text = data.decode(encoding)
    except UnicodeDecodeError as exc:
        raise SkyharvestError(f"{path}: unreadable {what} (not UTF-8 text: byte {exc.start})") from None
    if nested:
        check_nesting(text, path, what)
    return text


_STRINGS = re.compile(r'"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'')


def nesting_depth(text: str) -> int:
    """The deepest bracket nesting of a TOML or JSON text (brackets inside one-line strings are not
    counted; elsewhere a comment's brackets only over-estimate it). Checked before the recursive parsers
    see the text, vectorised so a large file costs milliseconds."""
    import numpy as np

    b = np.frombuffer(_STRINGS.sub("", text).encode("utf-8", "replace"), dtype=np.uint8)
    step = np.isin(b, (ord("["), ord("{"))).astype(np.int64) - np.isin(b, (ord("]"), ord("}")))
    return int(np.cumsum(step).max(initial=0))


def check_nesting(text: str, path, what: str) -> None:
    from . import limits

    if nesting_depth(text) > limits.MAX_NESTING:
        raise SkyharvestError(f"{path}: {what} nested deeper than {limits.MAX_NESTING} levels")


def read_json_object(path: Path, what: str) -> dict:
    """A JSON object the tool wrote (manifest, run summary, error record); one error line for anything else."""
    try:
        data = json.loads(read_text(path, what, nested=True))
    except (ValueError, RecursionError) as exc:  # bad JSON, absurd nesting or numbers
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
