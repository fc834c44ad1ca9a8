"""Scenario files (docs/model.md section 2): TOML in, a validated scenario out, or one clear error line.

Structure and types are checked by pydantic (strict: a string is never a number, unknown keys are
refused); the checks that need the city (nodes inside buildings, the tallest roof) run after the city
is loaded. Every failure is a ``ScenarioError`` whose message names the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .channel import PathLoss, Radio, SegmentedChannel
from .city import HEIGHT, X_MAX, X_MIN, Y_MAX, Y_MIN, City, builtin_city, generate_city, load_city
from .errors import ScenarioError

BUILTIN_SCENARIOS = ("paper",)

Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
PositivePair = Annotated[list[Annotated[float, Field(gt=0)]], Field(min_length=2, max_length=2)]


class _Strict(BaseModel):
    # allow_inf_nan=False: inf / nan (legal TOML) are refused for every number, so no check downstream
    # can overflow (round(inf)) or silently pass (nan compares false).
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class GeneratorSpec(_Strict):
    """Procedural Manhattan city (docs/model.md section 3); every number is a parameter."""

    size: PositivePair = [600.0, 800.0]
    seed: int = Field(0, ge=0)  # numpy's default_rng refuses negative seeds
    block: PositivePair = [80.0, 100.0]
    street: float = Field(20.0, ge=0)
    lots: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=2, max_length=2)] = [2, 2]
    height_scale: float = Field(15.0, gt=0)
    height_range: PositivePair = [5.0, 40.0]
    fill: float = Field(1.0, ge=0, le=1)

    @field_validator("height_range")
    @classmethod
    def _ordered(cls, v):
        if v[0] > v[1]:
            raise ValueError("must be [low, high] with low <= high")  # _first_error appends (got ...)
        return v


class CitySpec(_Strict):
    file: str | None = None
    builtin: str | None = None
    generator: GeneratorSpec | None = None

    @model_validator(mode="after")
    def _exactly_one(self):
        given = [k for k in ("file", "builtin", "generator") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"needs exactly one of file, builtin or [city.generator] (got {given or 'none'})")
        return self


class UavSpec(_Strict):
    start: Pair
    end: Pair
    altitude: float = Field(gt=0)
    step: float = Field(gt=0)
    battery: float  # > 0 and a multiple of 0.5, checked below with one message for both
    samples_per_step: int = Field(ge=1)

    @field_validator("battery")
    @classmethod
    def _half_units(cls, v):
        # math.remainder never overflows (round(2 * v) does for v near the float maximum).
        if not v > 0 or abs(math.remainder(v, 0.5)) > 1e-9:
            raise ValueError("must be a positive multiple of 0.5")  # _first_error appends (got ...)
        return v

    @model_validator(mode="after")
    def _end_on_lattice(self):
        steps = [(e - s) / self.step for s, e in zip(self.start, self.end)]
        if not all(math.isfinite(k) for k in steps):
            raise ValueError(f"step: {self.step:g} is too small for the distance from start to end")
        if any(abs(k - round(k)) > 1e-9 for k in steps):
            raise ValueError(f"end: (end - start)/step must be whole numbers (got {steps[0]:g}, {steps[1]:g})")
        need = sum(abs(round(k)) for k in steps)
        if self.battery < need:
            raise ValueError(f"battery: {self.battery:g} is below the shortest path from start to end ({need} moves)")
        return self


class SegmentSpec(_Strict):
    alpha: float = Field(gt=0)
    beta_db: float
    sigma_db: float = Field(gt=0)


class ChannelSpec(_Strict):
    tx_power_dbm: float
    noise_dbm: float
    node_height: float = Field(0.0, ge=0)
    los: SegmentSpec
    nlos: SegmentSpec


class NodeSpec(_Strict):
    position: Pair
    known: bool = False
    name: str | None = None


class SafetySpec(_Strict):
    penalty: float = Field(1.0, gt=0)  # lambda of eq. 10, subtracted when the controller overrides


class ScenarioSpec(_Strict):
    city: CitySpec
    uav: UavSpec
    channel: ChannelSpec
    nodes: Annotated[list[NodeSpec], Field(min_length=1)]
    safety: SafetySpec = SafetySpec()

    @field_validator("nodes")
    @classmethod
    def _one_anchor(cls, v):
        if not any(n.known for n in v):
            raise ValueError("needs at least one anchor (a node with known = true)")
        return v


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario with its city loaded; ``world()`` builds the true world."""

    spec: ScenarioSpec
    city: City
    source: str

    @property
    def uav(self) -> UavSpec:
        return self.spec.uav

    @property
    def nodes_xy(self) -> np.ndarray:
        return np.array([n.position for n in self.spec.nodes], dtype=float)

    @property
    def known(self) -> np.ndarray:
        return np.array([n.known for n in self.spec.nodes], dtype=bool)

    @property
    def radio(self) -> Radio:
        c = self.spec.channel
        return Radio(c.tx_power_dbm, c.noise_dbm)

    @property
    def channel(self) -> SegmentedChannel:
        c = self.spec.channel
        return SegmentedChannel(PathLoss(**c.los.model_dump()), PathLoss(**c.nlos.model_dump()))

    @property
    def node_height(self) -> float:
        return self.spec.channel.node_height

    @property
    def penalty(self) -> float:
        return self.spec.safety.penalty

    @cached_property
    def los_index(self):
        from .geometry import LosIndex

        return LosIndex(self.city)

    def world(self):
        """The true world: true node positions and the true channel."""
        from .world import World

        return World.from_scenario(self)


def _format_loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _got(value: object, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = _format_loc(tuple(p for p in err["loc"] if not str(p).startswith("function-")))
    kind, ctx, value = err["type"], err.get("ctx") or {}, err.get("input")
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg.removeprefix("Value error, ")
    elif msg.startswith("Input should be "):
        msg = "must be " + msg.removeprefix("Input should be ")
    if kind == "extra_forbidden":
        msg = "unknown key"
    elif kind == "missing":
        msg = "missing key"
    elif kind in ("model_type", "model_attributes_type", "dict_type"):
        msg = f"must be a table (got {_got(value)})"
    elif kind in ("too_short", "too_long"):
        n = len(value) if hasattr(value, "__len__") else ctx.get("actual_length")
        if kind == "too_short":
            want = ctx.get("min_length")
            msg = f"must have at least {want} item{'s' if want != 1 else ''} (got {n})"
        else:
            msg = f"must have at most {ctx.get('max_length')} items (got {n})"
    elif kind.endswith("_type") and isinstance(value, dict):
        msg += " (got a table)"
    elif "input" in err and not isinstance(value, dict):
        # A list of tables (the nodes) would only repeat the file; anything else is short and useful.
        if not (isinstance(value, list) and any(isinstance(v, dict) for v in value)):
            msg += f" (got {_got(value)})"
    # Model-level checks name their own key inside the message ("end: ...", "battery: ...").
    if ":" in msg.split(" ")[0]:
        key, _, msg = msg.partition(": ")
        loc = f"{loc}.{key}" if loc else key
    return f"{loc}: {msg}" if loc else msg


def _one_line(text: str) -> str:
    """Messages quote parser and OS errors; keep the promise of a single line whatever they hold."""
    return " ".join(text.split())


def resolve_scenario_path(name_or_path: str | Path) -> Path | None:
    """A path to a file, or None for a builtin scenario name."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml" or str(name_or_path) not in BUILTIN_SCENARIOS:
        return p
    return None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario file, or a builtin one by name (``paper``)."""
    path = resolve_scenario_path(name_or_path)
    if path is None:
        ref = resources.files("skyharvest") / "data" / "scenarios" / f"{name_or_path}.toml"
        return scenario_from_text(ref.read_text(), origin=f"builtin scenario {name_or_path}", base=None)
    try:
        text = path.read_text()
    except FileNotFoundError:
        builtin = f" (builtin scenarios: {', '.join(BUILTIN_SCENARIOS)})"
        raise ScenarioError(f"{path}: scenario file not found{builtin}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenario ({_one_line(str(exc))})") from None
    return scenario_from_text(text, origin=str(path), base=path.resolve().parent)


def scenario_from_text(text: str, origin: str = "scenario", base: Path | None = None) -> Scenario:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{origin}: not valid TOML ({_one_line(str(exc))})") from None
    return scenario_from_dict(raw, origin=origin, base=base)


def scenario_from_dict(raw: dict, origin: str = "scenario", base: Path | None = None) -> Scenario:
    try:
        spec = ScenarioSpec.model_validate(raw)
    except ValidationError as exc:
        raise ScenarioError(f"{origin}: {_one_line(_first_error(exc))}") from None
    city = _load_city(spec.city, origin, base)
    _check_against_city(spec, city, origin)
    return Scenario(spec, city, origin)


def _load_city(c: CitySpec, origin: str, base: Path | None) -> City:
    try:
        if c.builtin is not None:
            return builtin_city(c.builtin)
        if c.file is not None:
            path = Path(c.file)
            if not path.is_absolute():
                if base is None:
                    raise ScenarioError("city.file: a relative path needs a scenario file to resolve against")
                path = base / path
            try:
                return load_city(path)
            except ScenarioError as exc:
                # city.py says "city file <path>: <reason>"; name the scenario key instead.
                text = str(exc).removeprefix("city file ")
                raise ScenarioError(f"city.file: {_one_line(text)}") from None
        g = c.generator
        return generate_city(
            size=tuple(g.size), seed=g.seed, block=tuple(g.block), street=g.street, lots=tuple(g.lots),
            height_scale=g.height_scale, height_range=tuple(g.height_range), fill=g.fill,
        )
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: {exc}") from None
    except (ValueError, MemoryError) as exc:  # a generator setting numpy cannot honour
        raise ScenarioError(f"{origin}: city.generator: cannot generate the city ({_one_line(str(exc))})") from None


def _check_against_city(spec: ScenarioSpec, city: City, origin: str) -> None:
    def fail(msg: str):
        raise ScenarioError(f"{origin}: {msg}")

    u = spec.uav
    lx, ly = city.size
    for key in ("start", "end"):
        x, y = getattr(u, key)
        if not bool(city.inside_map(np.array([x, y]))[0]):
            fail(f"uav.{key}: {[x, y]} is outside the map [0, {lx:g}] x [0, {ly:g}]")
    if u.altitude <= city.max_height:
        fail(f"uav.altitude: {u.altitude:g} m is not above the tallest building ({city.max_height:g} m)")
    h = spec.channel.node_height
    if h >= u.altitude:
        fail(f"channel.node_height: {h:g} m must be below the UAV altitude ({u.altitude:g} m)")
    for i, n in enumerate(spec.nodes):
        xy = np.array(n.position)
        if not bool(city.inside_map(xy)[0]):
            fail(f"nodes[{i}].position: {n.position} is outside the map [0, {lx:g}] x [0, {ly:g}]")
        if bool(city.inside_building(xy, h)[0]):
            fail(f"nodes[{i}].position: {n.position} is inside a building")
        if _inside_union(city, xy, h):
            fail(f"nodes[{i}].position: {n.position} is inside a building (on a wall between touching buildings)")
    if not math.isfinite(u.battery):
        fail("uav.battery: must be finite")


def _inside_union(city: City, xy: np.ndarray, z: float) -> bool:
    """Whether (x, y) at height z is interior to the union of the footprints (docs/model.md section 3).

    ``City.inside_building`` tests each box's interior alone, so a point on a wall two touching boxes share
    (the generator's lots touch exactly) passes it although it is inside the solid. Such a point is interior
    to the union iff each of its four open quadrants starts inside some closed box containing the point.
    """
    x, y = float(xy[0]), float(xy[1])
    b = city.boxes
    near = b[(b[:, X_MIN] <= x) & (x <= b[:, X_MAX]) & (b[:, Y_MIN] <= y) & (y <= b[:, Y_MAX]) & (z < b[:, HEIGHT])]
    if not len(near):
        return False
    east, west = near[:, X_MAX] > x, near[:, X_MIN] < x
    north, south = near[:, Y_MAX] > y, near[:, Y_MIN] < y
    return all(q.any() for q in (east & north, west & north, east & south, west & south))
