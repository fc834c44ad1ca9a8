"""The 3D city: a union of solid axis-aligned boxes on a rectangular map (docs/model.md section 3)."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from . import limits
from ._io import atomic_write_json, read_text
from .errors import ScenarioError, SkyharvestError

BUILTIN_CITIES = ("eurecom-urban-600x800",)

# Column order of City.boxes.
X_MIN, Y_MIN, X_MAX, Y_MAX, HEIGHT = range(5)


@dataclass(frozen=True, eq=False)
class City:
    """Buildings as an (n, 5) array of [x_min, y_min, x_max, y_max, height] on the map [0, Lx] x [0, Ly]."""

    name: str
    size: tuple[float, float]
    boxes: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        boxes = np.asarray(self.boxes, dtype=float).reshape(-1, 5)
        object.__setattr__(self, "boxes", boxes)
        boxes.setflags(write=False)

    @property
    def max_height(self) -> float:
        return float(self.boxes[:, HEIGHT].max()) if len(self.boxes) else 0.0

    def inside_building(self, xy: np.ndarray, z: float = 0.0) -> np.ndarray:
        """True where the point (x, y, z) lies in some building's interior footprint below its roof."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        b = self.boxes
        inside = (
            (xy[:, None, 0] > b[None, :, X_MIN])
            & (xy[:, None, 0] < b[None, :, X_MAX])
            & (xy[:, None, 1] > b[None, :, Y_MIN])
            & (xy[:, None, 1] < b[None, :, Y_MAX])
            & (z < b[None, :, HEIGHT])
        )
        return inside.any(axis=1)

    def inside_map(self, xy: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        lx, ly = self.size
        return (xy[:, 0] >= -tol) & (xy[:, 0] <= lx + tol) & (xy[:, 1] >= -tol) & (xy[:, 1] <= ly + tol)

    def to_dict(self) -> dict:
        keys = ("x_min", "y_min", "x_max", "y_max", "height")
        out = {"name": self.name, "size": [float(s) for s in self.size]}
        out.update({k: v for k, v in self.meta.items() if k not in ("name", "size", "buildings")})
        out["buildings"] = [dict(zip(keys, map(float, row))) for row in self.boxes]
        return out


def city_from_dict(data: object, origin: str = "city") -> City:
    """Validate the JSON city format; every problem is one ScenarioError line naming the key.

    Sizes and coordinates are bounded (``limits``) so that a city that validates can be gridded and meshed:
    a building must lie within the map widened by its own side on each side (nodes and the UAV are on the
    map, so a box farther out cannot block a link; it could only blow up the LoS grid)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{origin}: a city file must hold a JSON object")
    unknown = set(data) - {"name", "size", "buildings", "description", "source"}
    if unknown:
        raise ScenarioError(f"{origin}: unknown key {sorted(unknown)[0]!r}")
    for key in ("name", "size", "buildings"):
        if key not in data:
            raise ScenarioError(f"{origin}: missing key {key!r}")
    for key in ("name", "description", "source"):
        if key in data and not isinstance(data[key], str):
            raise ScenarioError(f"{origin}: {key}: must be a string")
    size = data["size"]
    lo_side, hi_side = limits.MIN_LENGTH_M, limits.MAX_CITY_EXTENT_M
    if not (isinstance(size, list) and len(size) == 2 and all(_is_number(s) and s > 0 for s in size)):
        raise ScenarioError(f"{origin}: size: must be [Lx, Ly] with two positive numbers (got {size!r:.60})")
    if not all(lo_side <= s <= hi_side for s in size):
        raise ScenarioError(f"{origin}: size: each side must be between {lo_side:g} and {hi_side:g} m "
                            f"(got [{size[0]:g}, {size[1]:g}])")
    if not isinstance(data["buildings"], list):
        raise ScenarioError(f"{origin}: buildings: must be a list")
    if len(data["buildings"]) > limits.MAX_BUILDINGS:
        raise ScenarioError(f"{origin}: buildings: {len(data['buildings'])} buildings, over the limit of "
                            f"{limits.MAX_BUILDINGS}")
    lx, ly = float(size[0]), float(size[1])
    span = {"x_min": lx, "x_max": lx, "y_min": ly, "y_max": ly}
    keys = ("x_min", "y_min", "x_max", "y_max", "height")
    rows = []
    for i, b in enumerate(data["buildings"]):
        where = f"{origin}: buildings[{i}]"
        if not isinstance(b, dict):
            raise ScenarioError(f"{where}: must be an object with the keys {', '.join(keys)}")
        for k in b:
            if k not in keys:
                raise ScenarioError(f"{where}: unknown key {k!r:.40}")
        for k in keys:
            if k not in b:
                raise ScenarioError(f"{where}: missing key {k!r}")
            if not _is_number(b[k]):
                raise ScenarioError(f"{where}.{k}: must be a finite number (got {b[k]!r:.40})")
            if abs(b[k]) > limits.MAX_COORDINATE_M:
                raise ScenarioError(f"{where}.{k}: {b[k]:g} m is beyond the coordinate limit of "
                                    f"{limits.MAX_COORDINATE_M:g} m")
        for k, side in span.items():
            if not -side <= b[k] <= 2 * side:
                axis = k[0]
                raise ScenarioError(f"{where}.{k}: {b[k]:g} m lies too far outside the map: a building must lie "
                                    f"within {axis} = {-side:g} .. {2 * side:g} m (the map widened by its side)")
        for lo, hi in (("x_min", "x_max"), ("y_min", "y_max")):
            if not b[hi] - b[lo] >= lo_side * (1 - 1e-9):  # 10.01 - 10.0 is 0.00999... in floats
                raise ScenarioError(f"{where}.{hi}: must exceed {lo} by at least {lo_side:g} m "
                                    f"(got {b[lo]:g} and {b[hi]:g})")
        if not lo_side <= b["height"] <= limits.MAX_BUILDING_HEIGHT_M:
            raise ScenarioError(f"{where}.height: must be between {lo_side:g} and {limits.MAX_BUILDING_HEIGHT_M:g} m "
                                f"(got {b['height']:g})")
        rows.append([float(b[k]) for k in keys])
    meta = {k: data[k] for k in ("description", "source") if k in data}
    return City(data["name"], (lx, ly), np.array(rows).reshape(-1, 5), meta)


def _is_number(v: object) -> bool:
    """A finite JSON number (not a bool); an integer too large for a float is not one."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def load_city(path: str | Path) -> City:
    """A JSON city file (docs/model.md section 3), validated; a bad file is one ScenarioError line.

    Read through ``_io.read_text``: a FIFO, device or oversized file is refused without blocking, and so is
    a file nested deeper than ``limits.MAX_NESTING`` (before the recursive JSON parser sees it)."""
    path = Path(path)
    if not os.path.lexists(path):
        raise ScenarioError(f"city file {path}: not found")
    try:
        text = read_text(path, "city file", nested=True)
    except SkyharvestError as exc:
        reason = str(exc).removeprefix(f"{path}: ")  # "unreadable city file (...)", "city file nested ..."
        for said, say in (("unreadable city file", "unreadable"), ("city file nested", "nested"), ("city file", "file")):
            reason = reason.replace(said, say, 1)
        raise ScenarioError(f"city file {path}: {reason}") from None
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:  # bad JSON, integers too long to parse
        raise ScenarioError(f"city file {path}: not readable JSON ({' '.join(str(exc).split())[:120]})") from None
    return city_from_dict(data, origin=f"city file {path}")


def builtin_city(name: str) -> City:
    """A city shipped inside the package, by name (``eurecom-urban-600x800``: the paper's city)."""
    if name not in BUILTIN_CITIES:
        raise ScenarioError(f"city.builtin: unknown city {name!r} (builtin: {', '.join(BUILTIN_CITIES)})")
    ref = resources.files("skyharvest") / "data" / "cities" / f"{name}.json"
    return city_from_dict(json.loads(ref.read_text()), origin=f"builtin city {name}")


def save_city(city: City, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a city file atomically; an existing file is kept unless ``overwrite``."""
    return atomic_write_json(path, city.to_dict(), overwrite=overwrite)


def generate_city(
    size: tuple[float, float] = (600.0, 800.0),
    seed: int = 0,
    block: tuple[float, float] = (80.0, 100.0),
    street: float = 20.0,
    lots: tuple[int, int] = (2, 2),
    height_scale: float = 15.0,
    height_range: tuple[float, float] = (5.0, 40.0),
    fill: float = 1.0,
    name: str | None = None,
) -> City:
    """Manhattan grid: blocks separated by streets, each split into lots, Rayleigh heights truncated to a range.

    The first street runs along x = 0 and y = 0 so nodes can stand on the map border. A block cut by the far
    edge to lots narrower than ``limits.MIN_LENGTH_M`` is left out (the city file would be refused).
    """
    _check_generator(size, seed, block, street, lots, height_scale, height_range, fill)
    rng = np.random.default_rng(seed)
    lx, ly = size
    lo, hi = height_range
    boxes = []
    y0 = street
    while y0 + 1e-9 < ly:
        y1 = min(y0 + block[1], ly)
        if (y1 - y0) / lots[1] < limits.MIN_LENGTH_M:
            break
        x0 = street
        while x0 + 1e-9 < lx:
            x1 = min(x0 + block[0], lx)
            if (x1 - x0) / lots[0] < limits.MIN_LENGTH_M:
                break
            xs = np.linspace(x0, x1, lots[0] + 1)
            ys = np.linspace(y0, y1, lots[1] + 1)
            for i in range(lots[0]):
                for j in range(lots[1]):
                    if rng.random() < fill:
                        boxes.append([xs[i], ys[j], xs[i + 1], ys[j + 1], 0.0])
            x0 = x1 + street
        y0 = y1 + street
    boxes = np.array(boxes, dtype=float).reshape(-1, 5)
    boxes[:, HEIGHT] = truncated_rayleigh(rng, height_scale, lo, hi, len(boxes))
    meta = {"description": f"generated Manhattan grid (seed {seed}, block {block}, street {street}, lots {lots})"}
    return City(name or f"generated-{int(lx)}x{int(ly)}-seed{seed}", (float(lx), float(ly)), boxes, meta)


def _check_generator(size, seed, block, street, lots, height_scale, height_range, fill) -> None:
    """Refuse, naming the parameter, arguments that would hang the grid loop or exhaust memory."""

    def fail(name: str, msg: str, got) -> None:
        raise ScenarioError(f"`{name}`: {msg} (got {got!r:.60})")

    def pair(v) -> bool:
        return isinstance(v, (tuple, list)) and len(v) == 2 and all(_is_number(x) for x in v)

    ext, short = limits.MAX_CITY_EXTENT_M, limits.MIN_LENGTH_M
    tall = limits.MAX_BUILDING_HEIGHT_M
    if not (pair(size) and all(short <= s <= ext for s in size)):
        fail("size", f"must be two sides between {short:g} and {ext:g} m", size)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        fail("seed", "must be a whole number >= 0", seed)
    if not (isinstance(lots, (tuple, list)) and len(lots) == 2
            and all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) and 1 <= n <= limits.MAX_BUILDINGS
                    for n in lots)):
        fail("lots", f"must be two whole numbers between 1 and {limits.MAX_BUILDINGS}", lots)
    if not (pair(block) and all(b / n >= short for b, n in zip(block, lots))):
        fail("block", f"must be two finite sides, each at least {short:g} m per lot", block)
    if not (_is_number(street) and 0 <= street <= ext):
        fail("street", f"must be between 0 and {ext:g} m", street)
    if not (_is_number(height_scale) and short <= height_scale <= tall):
        fail("height_scale", f"must be between {short:g} and {tall:g} m", height_scale)
    if not (pair(height_range) and short <= height_range[0] <= height_range[1] <= tall):
        fail("height_range", f"must be [low, high] with {short:g} <= low <= high <= {tall:g} m", height_range)
    if not (_is_number(fill) and 0 <= fill <= 1):
        fail("fill", "must be between 0 and 1", fill)
    n = generated_buildings_bound(size, block, street, lots)
    if n > limits.MAX_BUILDINGS:
        raise ScenarioError(f"`size`, `block`, `street` and `lots`: up to {n:,} lots, over the limit of "
                            f"{limits.MAX_BUILDINGS} buildings (got size {list(size)}, block {list(block)}, "
                            f"street {street:g}, lots {list(lots)})")


def generated_buildings_bound(size, block, street: float, lots) -> int:
    """An upper bound on the buildings ``generate_city`` makes: blocks per axis (a street, then block and
    street in turn; one more for the block cut at the far edge) times lots per block."""
    per_axis = [max(0, math.ceil((s - street) / (b + street))) + 1 for s, b in zip(size, block)]
    return per_axis[0] * per_axis[1] * lots[0] * lots[1]


def truncated_rayleigh(rng: np.random.Generator, scale: float, lo: float, hi: float, n: int) -> np.ndarray:
    """Inverse-CDF sampling of a Rayleigh(scale) law restricted to [lo, hi].

    Far in the tail (lo many scales out) the CDF rounds to 1 and every draw would come out as hi; there
    x^2 - lo^2 is drawn instead, as the exponential law of mean 2 scale^2 (the tail is memoryless) truncated
    at hi^2 - lo^2. The same n uniforms are drawn either way."""
    cdf = lambda x: 1.0 - np.exp(-(x**2) / (2 * scale**2))  # noqa: E731
    if hi > lo and np.exp(-(lo**2) / (2 * scale**2)) < 1e-12:
        v = rng.uniform(0.0, 1.0, size=n)
        span = -np.expm1(-(hi**2 - lo**2) / (2 * scale**2))
        return np.clip(np.sqrt(lo**2 - 2 * scale**2 * np.log1p(-v * span)), lo, hi)
    u = rng.uniform(cdf(lo), cdf(hi), size=n)
    return np.clip(np.sqrt(-2 * scale**2 * np.log1p(-u)), lo, hi)
