"""On-disk cache of ray-traced radio maps, so a ray-traced world is traced once and then read back.

An entry is one node's radio map (a float64 array) stored as ``<sha256>.npz`` under
``cache_dir()/raytraced/``, where the hash is that of the entry's *key*: a JSON object holding everything
the map depends on (city boxes and size, node position, radio-map grid, ray-tracing settings, the
versions of sionna-rt, mitsuba, drjit and of skyharvest's solver code). Any change of an input gives
another hash, so a stale entry is never read.

Entries are written atomically (``_io.atomic_write``: a whole file or none) and are data only: an
``.npz`` of the key, the map and the SHA-256 of the map's bytes, read back by ``npz_archive.read_npz``
(headers checked before anything is allocated, nothing unpickled). On reading, the stored key must equal
the expected key exactly, the checksum must match the data, and the array must have the expected shape,
be finite and >= 0. Anything else (a torn or damaged file, a FIFO or directory at the path, tampered
values, an entry of an older version without a checksum) is a cache miss: a ``CacheWarning`` is issued,
the map is traced again and the file replaced. A cache that cannot be written is only a warning too.

Folder: ``$SKYHARVEST_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/skyharvest``, else
``~/.cache/skyharvest``. ``SKYHARVEST_NO_CACHE=1`` (or the CLI's ``--no-cache``, or ``cache=False`` in
the API) neither reads nor writes it. Deleting the folder is always safe.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ._io import atomic_write
from .errors import SkyharvestError
from .npz_archive import read_npz

ENV_DIR = "SKYHARVEST_CACHE_DIR"
ENV_DISABLE = "SKYHARVEST_NO_CACHE"
FORMAT = 1
_MEMO_BYTES = 256 * 2**20
_memo: OrderedDict[str, np.ndarray] = OrderedDict()  # digest -> map, for repeated builds in one process


class CacheWarning(UserWarning):
    """A cache entry was unreadable or did not match its key; it is rebuilt."""


def cache_dir() -> Path:
    if os.environ.get(ENV_DIR):
        return Path(os.environ[ENV_DIR]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "skyharvest"


def enabled(flag: bool | None = None) -> bool:
    """``flag`` if given, else on unless SKYHARVEST_NO_CACHE is set to something other than '' or '0'."""
    if flag is not None:
        return bool(flag)
    return os.environ.get(ENV_DISABLE, "") in ("", "0")


def canonical(key: dict) -> str:
    return json.dumps(key, sort_keys=True, separators=(",", ":"), allow_nan=False)


def digest(key: dict) -> str:
    return hashlib.sha256(canonical(key).encode()).hexdigest()


def entry_path(key: dict, kind: str = "raytraced") -> Path:
    return cache_dir() / kind / f"{digest(key)}.npz"


def load(key: dict, shape: tuple[int, ...], kind: str = "raytraced") -> np.ndarray | None:
    """The stored array for ``key``, or None if absent or not trustworthy (then a CacheWarning)."""
    h = digest(key)
    if h in _memo:
        _memo.move_to_end(h)
        return _memo[h].copy()
    path = cache_dir() / kind / f"{h}.npz"
    if not path.exists() and not path.is_symlink():
        return None
    members = {"key": ("U", ()), "data": ("f", tuple(int(n) for n in shape)), "sha256": ("U", ())}
    try:
        entry = read_npz(path, "ray-tracing cache", members)
    except SkyharvestError as exc:
        if "missing 'sha256'" in str(exc):
            exc = f"ray-tracing cache {path}: an entry of an older version, without a checksum"
        warnings.warn(f"{exc}; tracing again", CacheWarning, stacklevel=2)
        return None
    stored_key, data, stored_sum = str(entry["key"]), entry["data"], str(entry["sha256"])
    problem = None
    if stored_key != canonical(key):
        problem = "its key differs from the expected one"
    elif data.dtype != np.float64:
        problem = f"holds a {data.dtype} array, expected float64"
    elif stored_sum != checksum(data):
        problem = "its data do not match their checksum"
    elif not (np.isfinite(data).all() and (data >= 0).all()):
        problem = "holds negative or non-finite gains"
    if problem:
        warnings.warn(f"ray-tracing cache {path}: {problem}; tracing again", CacheWarning, stacklevel=2)
        return None
    _remember(h, data)
    return data.copy()


def checksum(data: np.ndarray) -> str:
    """SHA-256 (hex) of a map's float64 bytes in C order: a changed value changes it."""
    return hashlib.sha256(np.ascontiguousarray(data, dtype="<f8").tobytes()).hexdigest()


def store(key: dict, data: np.ndarray, kind: str = "raytraced") -> Path | None:
    """Write (or replace) the entry for ``key`` atomically; None (and a CacheWarning) if it cannot be written."""
    data = np.ascontiguousarray(data, dtype=np.float64)
    path = entry_path(key, kind)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, key=np.array(canonical(key)), data=data, sha256=np.array(checksum(data)))

    _remember(digest(key), data)
    try:
        atomic_write(path, write, overwrite=True)
    except (OSError, SkyharvestError) as exc:  # a read-only cache, a directory at the path: used, not kept
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc).rsplit(" (", 1)[-1].rstrip(")")
        warnings.warn(f"ray-tracing cache {path}: cannot write ({reason}); not cached", CacheWarning, stacklevel=2)
        return None
    return path


def forget_memory() -> None:
    """Drop the in-process copies (the next load reads the disk again)."""
    _memo.clear()


def _remember(h: str, data: np.ndarray) -> None:
    _memo[h] = data.copy()
    _memo.move_to_end(h)
    while len(_memo) > 1 and sum(a.nbytes for a in _memo.values()) > _MEMO_BYTES:
        _memo.popitem(last=False)
