"""The scenario file format (docs/model.md section 2): pydantic models of every TOML table, and the one-line
message a validation failure becomes.

Kept apart from ``scenario`` (which loads a file, builds the city and checks the spec against it) so the
format itself reads in one place: each key, its type, default and bounds, and the checks that need only
the file (strict types, unknown keys refused, inf / nan refused). ``_first_error`` turns pydantic's first
error into "key.path: reason (got value)".
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Union

from pydantic import (BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError, field_validator,
                      model_validator)

from .scenario_size import size_problem  # noqa: F401 (re-exported: scenario.py, the suite)
from .limits import (MAX_ABS_DB, MAX_BATTERY_STEPS, MAX_BUILDING_HEIGHT_M, MAX_BUILDINGS, MAX_CITY_EXTENT_M, MAX_COORDINATE_M, MAX_NODES, MAX_SAMPLES_PER_STEP, MAX_SIGMA_DB, MAX_UAVS, MIN_LENGTH_M)

CHANNEL_MODELS = ("segmented", "raytraced")

# Every number is bounded by the resource limits (limits.py, docs/model.md "Limits"), so a valid file is one
# the tool can build and solve in this machine's memory: nothing downstream overflows, hangs or allocates
# without bound.
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Height = Annotated[float, Field(ge=0, le=MAX_COORDINATE_M)]
Length = Annotated[float, Field(ge=MIN_LENGTH_M, le=MAX_CITY_EXTENT_M)]  # a side, a step, a cell
Decibels = Annotated[float, Field(ge=-MAX_ABS_DB, le=MAX_ABS_DB)]
Sigma = Annotated[float, Field(gt=0, le=MAX_SIGMA_DB)]
Pair = Annotated[list[Coordinate], Field(min_length=2, max_length=2)]
LengthPair = Annotated[list[Length], Field(min_length=2, max_length=2)]


class _Strict(BaseModel):
    # allow_inf_nan=False: inf / nan (legal TOML) are refused for every number, so no check downstream
    # can overflow (round(inf)) or silently pass (nan compares false).
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class GeneratorSpec(_Strict):
    """Procedural Manhattan city (docs/model.md section 3); every number is a parameter."""

    size: LengthPair = [600.0, 800.0]
    seed: int = Field(0, ge=0)  # numpy's default_rng refuses negative seeds
    block: LengthPair = [80.0, 100.0]
    street: float = Field(20.0, ge=0, le=MAX_CITY_EXTENT_M)
    lots: Annotated[list[Annotated[int, Field(ge=1, le=MAX_BUILDINGS)]], Field(min_length=2, max_length=2)] = [2, 2]
    height_scale: float = Field(15.0, gt=0, le=MAX_BUILDING_HEIGHT_M)
    height_range: Annotated[list[Annotated[float, Field(gt=0, le=MAX_BUILDING_HEIGHT_M)]],
                            Field(min_length=2, max_length=2)] = [5.0, 40.0]
    fill: float = Field(1.0, ge=0, le=1)

    @field_validator("height_range")
    @classmethod
    def _ordered(cls, v):
        if v[0] > v[1]:
            raise ValueError("must be [low, high] with low <= high")  # _first_error appends (got ...)
        return v

    @model_validator(mode="after")
    def _buildings_bounded(self):
        n = self.buildings_bound()
        if n > MAX_BUILDINGS:
            raise ValueError(f"lots: {self.lots} lots per block over a {self.size[0]:g} x {self.size[1]:g} m city of "
                             f"{self.block[0]:g} x {self.block[1]:g} m blocks give up to {n:,} buildings "
                             f"(at most {MAX_BUILDINGS:,})")
        return self

    def buildings_bound(self) -> int:
        """An upper bound on the buildings ``city.generate_city`` makes (blocks per axis x lots)."""
        from .city import generated_buildings_bound

        return generated_buildings_bound(self.size, self.block, self.street, self.lots)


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
    altitude: float = Field(gt=0, le=MAX_COORDINATE_M)
    step: Length
    battery: float = Field(le=MAX_BATTERY_STEPS)  # > 0 and a multiple of 0.5, checked below with one message
    samples_per_step: int = Field(ge=1, le=MAX_SAMPLES_PER_STEP)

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
    alpha: float = Field(gt=0, le=MAX_ABS_DB / 10)  # 10 alpha is dB per decade of distance
    beta_db: Decibels
    sigma_db: Sigma


class ChannelSpec(_Strict):
    # model is left out of dumps, so the measurement-log fingerprint of a segmented scenario is unchanged
    model: Literal["segmented"] = Field("segmented", exclude=True)
    tx_power_dbm: Decibels
    noise_dbm: Decibels
    node_height: Height = 0.0
    los: SegmentSpec
    nlos: SegmentSpec

    @model_validator(mode="before")
    @classmethod
    def _no_raytracing(cls, data):
        if isinstance(data, dict) and "raytracing" in data:
            raise ValueError('raytracing: needs [channel] model = "raytraced"')
        return data


class ShadowingSpec(_Strict):
    """A LoS class of the ray-traced channel: only its shadowing spread, the mean gain is ray-traced."""

    sigma_db: Sigma

    @model_validator(mode="before")
    @classmethod
    def _no_path_loss(cls, data):
        if isinstance(data, dict):
            for key in ("alpha", "beta_db"):
                if key in data:
                    raise ValueError(f"{key}: a ray-traced channel has no alpha or beta_db (give only sigma_db)")
        return data


class MaterialsSpec(_Strict):
    buildings: str = "concrete"  # ITU-R P.2040 names, as in Sionna RT (raytracing.ITU_MATERIALS)
    ground: str = "medium_dry_ground"


class RayTracingSpec(_Strict):
    """[channel.raytracing]: how the true mean gains are ray-traced (meaning: raytracing.py)."""

    frequency_ghz: float = Field(2.4, gt=0)
    max_depth: int = Field(3, ge=0, le=8)  # interactions per ray (reflections, transmissions)
    ground: bool = True
    diffraction: bool = True  # first-order diffraction at building edges
    refraction: bool = False  # transmission through walls
    samples: int = Field(4_000_000, ge=1_000, le=1_000_000_000)  # rays per node
    seed: int = Field(0, ge=0, le=2**31 - 1)
    cell_size: float | None = Field(None, gt=0, le=MAX_CITY_EXTENT_M)  # metres; default step / samples_per_step
    smoothing_m: float = Field(5.0, ge=0, le=MAX_CITY_EXTENT_M)  # sd of the Gaussian window over the radio map
    wall_thickness: float = Field(0.2, gt=0, le=MAX_CITY_EXTENT_M)  # metres
    floor_db: Decibels = -150.0  # gain of a link with no ray at all
    materials: MaterialsSpec = MaterialsSpec()

    def cell(self, uav: UavSpec) -> float:
        """Radio-map cell side: ``cell_size``, or the spacing of the sample points."""
        return self.cell_size or uav.step / uav.samples_per_step

    @model_validator(mode="after")
    def _materials_at_frequency(self):
        from .raytracing import material_problem

        for key in ("buildings", "ground") if self.ground else ("buildings",):
            problem = material_problem(getattr(self.materials, key), self.frequency_ghz)
            if problem:
                raise ValueError(f"materials.{key}: {problem}")
        return self


class RayTracedChannelSpec(_Strict):
    model: Literal["raytraced"]
    tx_power_dbm: Decibels
    noise_dbm: Decibels
    node_height: Height = 0.0
    los: ShadowingSpec
    nlos: ShadowingSpec
    raytracing: RayTracingSpec = RayTracingSpec()

    @model_validator(mode="after")
    def _above_ground(self):
        if self.raytracing.ground and not self.node_height > 0:
            raise ValueError(f"node_height: must be > 0 with a ground plane (channel.raytracing.ground = true) "
                             f"(got {self.node_height:g})")
        return self


def _channel_model(value) -> str:
    if isinstance(value, dict):
        return value.get("model", "segmented")
    return getattr(value, "model", "segmented")


class MapErrorsSpec(_Strict):
    """[map_errors]: how the 3D map the UAV knows differs from the true city (meaning: map_errors.py)."""

    height_sd: float = Field(0.0, ge=0, le=MAX_COORDINATE_M)  # metres of Gaussian noise on each building's height
    missing: float = Field(0.0, ge=0, le=1)  # fraction of the true buildings absent from the map
    added: float = Field(0.0, ge=0, le=1)  # phantom buildings, as a fraction of the true count
    seed: int = Field(0, ge=0)


class NodeSpec(_Strict):
    position: Pair
    known: bool = False
    name: str | None = None
    # what the node holds, in the units of collected data (bits/s/Hz x steps); absent: unlimited. Fleet model
    # (docs/model.md section 15): the cap applies to what all UAVs together collect from the node.
    data: float | None = Field(None, gt=0, le=MAX_COORDINATE_M)


class SafetySpec(_Strict):
    penalty: float = Field(1.0, gt=0)  # lambda of eq. 10, subtracted when the controller overrides


class ScenarioSpec(_Strict):
    city: CitySpec
    uav: UavSpec | None = None  # exactly one of [uav] and [[uavs]] (a fleet, docs/model.md section 15)
    uavs: Annotated[list[UavSpec], Field(min_length=1, max_length=MAX_UAVS)] | None = None
    channel: Annotated[Union[Annotated[ChannelSpec, Tag("segmented")],
                             Annotated[RayTracedChannelSpec, Tag("raytraced")]], Discriminator(_channel_model)]
    nodes: Annotated[list[NodeSpec], Field(min_length=1, max_length=MAX_NODES)]
    safety: SafetySpec = SafetySpec()
    map_errors: MapErrorsSpec | None = None

    @model_validator(mode="before")
    @classmethod
    def _one_uav_form(cls, data):
        if isinstance(data, dict):
            if "uav" in data and "uavs" in data:
                raise ValueError("uavs: give either [uav] or [[uavs]], not both")
        return data

    @property
    def uav_list(self) -> list[UavSpec]:
        """Every UAV: the one of [uav], or those of [[uavs]] in order."""
        return [self.uav] if self.uav is not None else list(self.uavs)

    @model_validator(mode="after")
    def _fleet_shares_lattice(self):
        if self.uav is None and self.uavs is None:
            raise ValueError("uav: missing key (or [[uavs]] for a fleet)")
        if not self.uavs:
            return self
        first = self.uavs[0]
        for i, u in enumerate(self.uavs[1:], start=1):
            for key in ("step", "samples_per_step"):
                if getattr(u, key) != getattr(first, key):
                    raise ValueError(f"uavs[{i}].{key}: must equal uavs[0].{key} ({getattr(first, key):g}) "
                                     f"(got {getattr(u, key):g})")
            for key in ("start", "end"):
                k = [(v - s) / first.step for v, s in zip(getattr(u, key), first.start)]
                if any(abs(x - round(x)) > 1e-9 for x in k):
                    raise ValueError(f"uavs[{i}].{key}: {getattr(u, key)} is not on the lattice of uavs[0] "
                                     f"(start {first.start}, step {first.step:g})")
        for i, u in enumerate(self.uavs):
            for j in range(i):
                o = self.uavs[j]
                if u.altitude == o.altitude and all(abs(a - b) <= 1e-9 for a, b in zip(u.start, o.start)):
                    raise ValueError(f"uavs[{i}].start: {u.start} is the start of uavs[{j}] at the same altitude "
                                     f"({u.altitude:g} m): two UAVs may not share a cell")
        return self

    @model_validator(mode="before")
    @classmethod
    def _known_model(cls, data):
        ch = data.get("channel") if isinstance(data, dict) else None
        if isinstance(ch, dict) and "model" in ch and ch["model"] not in CHANNEL_MODELS:
            raise ValueError(f"channel.model: must be \"segmented\" or \"raytraced\" (got {_got(ch['model'])})")
        return data

    @field_validator("nodes")
    @classmethod
    def _one_anchor(cls, v):
        if not any(n.known for n in v):
            raise ValueError("needs at least one anchor (a node with known = true)")
        return v

    @model_validator(mode="after")
    def _sizes_of_generated_city(self):
        if self.city.generator is not None:  # a file or builtin city: checked once loaded (scenario.py)
            problem = size_problem(self, tuple(self.city.generator.size))
            if problem:
                raise ValueError(problem)
        return self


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
    parts = tuple(err["loc"])
    if len(parts) > 1 and parts[0] == "channel" and parts[1] in CHANNEL_MODELS:
        parts = parts[:1] + parts[2:]  # the union's tag is not a key of the file
    loc = _format_loc(tuple(p for p in parts if not str(p).startswith("function-")))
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
