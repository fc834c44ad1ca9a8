"""The 3D city: a union of solid axis-aligned boxes on a rectangular map (docs/model.md section 3)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ._io import atomic_write_json
from .errors import ScenarioError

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
    """Validate the JSON city format; every problem is one ScenarioError line naming the key."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{origin}: a city file must hold a JSON object")
    unknown = set(data) - {"name", "size", "buildings", "description", "source"}
    if unknown:
        raise ScenarioError(f"{origin}: unknown key {sorted(unknown)[0]!r}")
    for key in ("name", "size", "buildings"):
        if key not in data:
            raise ScenarioError(f"{origin}: missing key {key!r}")
    if not isinstance(data["name"], str):
        raise ScenarioError(f"{origin}: name: must be a string")
    size = data["size"]
    if not (isinstance(size, list) and len(size) == 2 and all(_is_number(s) and s > 0 for s in size)):
        raise ScenarioError(f"{origin}: size: must be [Lx, Ly] with two positive numbers (got {size!r})")
    if not isinstance(data["buildings"], list):
        raise ScenarioError(f"{origin}: buildings: must be a list")
    keys = ("x_min", "y_min", "x_max", "y_max", "height")
    rows = []
    for i, b in enumerate(data["buildings"]):
        where = f"{origin}: buildings[{i}]"
        if not isinstance(b, dict):
            raise ScenarioError(f"{where}: must be an object with the keys {', '.join(keys)}")
        for k in b:
            if k not in keys:
                raise ScenarioError(f"{where}: unknown key {k!r}")
        for k in keys:
            if k not in b:
                raise ScenarioError(f"{where}: missing key {k!r}")
            if not _is_number(b[k]):
                raise ScenarioError(f"{where}.{k}: must be a finite number (got {b[k]!r:.40})")
        for lo, hi in (("x_min", "x_max"), ("y_min", "y_max")):
            if not b[lo] < b[hi]:
                raise ScenarioError(f"{where}.{hi}: must be greater than {lo} (got {b[lo]:g} and {b[hi]:g})")
        if not b["height"] > 0:
            raise ScenarioError(f"{where}.height: must be > 0 (got {b['height']:g})")
        rows.append([float(b[k]) for k in keys])
    meta = {k: data[k] for k in ("description", "source") if k in data}
    return City(data["name"], (float(size[0]), float(size[1])), np.array(rows).reshape(-1, 5), meta)


def _is_number(v: object) -> bool:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # a JSON integer too large for a float
        return False


def load_city(path: str | Path) -> City:
    """A JSON city file (docs/model.md section 3), validated; a bad file is one ScenarioError line."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"city file {path}: not found") from None
    except (OSError, ValueError, RecursionError) as exc:  # ValueError: bad UTF-8, bad JSON, huge integers
        raise ScenarioError(f"city file {path}: not readable JSON ({exc})") from None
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

    The first street runs along x = 0 and y = 0 so nodes can stand on the map border.
    """
    rng = np.random.default_rng(seed)
    lx, ly = size
    lo, hi = height_range
    boxes = []
    y0 = street
    while y0 + 1e-9 < ly:
        y1 = min(y0 + block[1], ly)
        x0 = street
        while x0 + 1e-9 < lx:
            x1 = min(x0 + block[0], lx)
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


def truncated_rayleigh(rng: np.random.Generator, scale: float, lo: float, hi: float, n: int) -> np.ndarray:
    """Inverse-CDF sampling of a Rayleigh(scale) law restricted to [lo, hi]."""
    cdf = lambda x: 1.0 - np.exp(-(x**2) / (2 * scale**2))  # noqa: E731
    u = rng.uniform(cdf(lo), cdf(hi), size=n)
    return np.clip(np.sqrt(-2 * scale**2 * np.log1p(-u)), lo, hi)
