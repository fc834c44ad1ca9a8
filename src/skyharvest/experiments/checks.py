"""Field checks of untrusted JSON records (``records``): each failure is one line naming the file and field."""

from __future__ import annotations

import math
import re

from .. import limits
from ..errors import SkyharvestError

MAX_NAME = 160  # characters of a safe name (run ids are file names: well under the 255 bytes of a name)
MAX_TEXT = 4096  # characters of a scenario argument or another free-text field shown in a table
MAX_DISTANCE_M = 3 * limits.MAX_COORDINATE_M  # a localization error

_SAFE = re.compile(r"[\w][\w .+,=@-]*")  # a letter or digit first (no hidden file), Unicode letters allowed
_UNSAFE_CHAR = re.compile(r"[^\w .+,=@-]")


def is_safe_name(name) -> bool:
    return (isinstance(name, str) and 0 < len(name) <= MAX_NAME and _SAFE.fullmatch(name) is not None
            and ".." not in name and not name.endswith((" ", ".")))


def _show(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


class _Check:
    """Raises one line ``{path}: not a valid {what}: {field}: {problem} (got {value})``."""

    def __init__(self, where, what: str):
        self.where, self.what = str(where), what

    def fail(self, field: str, problem: str, value=None, show: bool = True):
        got = f" (got {_show(value)})" if show else ""
        raise SkyharvestError(f"{self.where}: not a valid {self.what}: {field}: {problem}{got}")

    def obj(self, d, field: str, required: tuple = (), optional: tuple | None = None) -> dict:
        if not isinstance(d, dict):
            self.fail(field, "must be a JSON object", d)
        for k in required:
            if k not in d:
                self.fail(f"{field}.{k}" if field else k, "missing", show=False)
        if optional is not None:
            extra = sorted(set(d) - set(required) - set(optional))
            if extra:
                self.fail(f"{field}.{extra[0]}" if field else extra[0], "unknown key", show=False)
        return d

    def integer(self, v, field: str, lo: int, hi: int) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(field, "must be a whole number", v)
        if not lo <= v <= hi:
            self.fail(field, f"must be in [{lo}, {hi}]", v)
        return v

    def number(self, v, field: str, lo: float, hi: float) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(field, "must be a number", v)
        try:
            v = float(v)
        except OverflowError:  # an integer beyond any float
            self.fail(field, f"must be a finite number in [{lo:g}, {hi:g}]", v)
        if not math.isfinite(v) or not lo <= v <= hi:
            self.fail(field, f"must be a finite number in [{lo:g}, {hi:g}]", v)
        return v

    def text(self, v, field: str, max_len: int = MAX_TEXT) -> str:
        if not isinstance(v, str):
            self.fail(field, "must be a string", v)
        if not v or len(v) > max_len or any(ord(c) < 32 or ord(c) == 127 for c in v):
            self.fail(field, f"must be one line of 1 to {max_len} characters", v)
        return v

    def name(self, v, field: str) -> str:
        if not is_safe_name(v):
            self.fail(field, "must be a safe name (letters, digits, ' ._+,=@-'; no path, no '..')", v)
        return v

    def array(self, v, field: str, max_len: int, min_len: int = 0) -> list:
        if not isinstance(v, list):
            self.fail(field, "must be a list", v)
        if not min_len <= len(v) <= max_len:
            self.fail(field, f"must hold {min_len} to {max_len} entries", len(v))
        return v

    def points(self, v, field: str, max_len: int, min_len: int = 0, lo=None, hi=None) -> list:
        """A list of [x, y] within [lo, hi] (default: the coordinate limit)."""
        lo = (-limits.MAX_COORDINATE_M,) * 2 if lo is None else lo
        hi = (limits.MAX_COORDINATE_M,) * 2 if hi is None else hi
        for i, p in enumerate(self.array(v, field, max_len, min_len)):
            self.array(p, f"{field}[{i}]", 2, 2)
            for k in range(2):
                self.number(p[k], f"{field}[{i}][{k}]", lo[k], hi[k])
        return v

    def distances(self, v, field: str) -> list | None:
        if v is None:
            return None
        for i, x in enumerate(self.array(v, field, limits.MAX_NODES)):
            self.number(x, f"{field}[{i}]", 0.0, MAX_DISTANCE_M)
        return v
