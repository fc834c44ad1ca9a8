"""Scenario files (docs/model.md section 2): TOML in, a validated scenario out, or one clear error line.

This module loads a scenario (a file, or a builtin one by name), builds its city and checks the spec
against it (nodes inside buildings, the tallest roof); ``Scenario`` is the loaded result. The file format
itself, checked by pydantic before the city is loaded (strict: a string is never a number, unknown keys
are refused), is ``scenario_spec``. Every failure is a ``ScenarioError`` whose message names the key.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from .channel import PathLoss, Radio, SegmentedChannel
from .city import HEIGHT, X_MAX, X_MIN, Y_MAX, Y_MIN, City, builtin_city, generate_city, load_city
from ._io import check_nesting, read_text
from .errors import ScenarioError, SkyharvestError
from .scenario_spec import (CHANNEL_MODELS, ChannelSpec, CitySpec, GeneratorSpec,  # noqa: F401 (re-exported)
                            MapErrorsSpec, MaterialsSpec, NodeSpec, Pair, RayTracedChannelSpec,
                            RayTracingSpec, SafetySpec, ScenarioSpec, SegmentSpec, ShadowingSpec, UavSpec,
                            _first_error, size_problem)

BUILTIN_SCENARIOS = ("paper", "paper-raytraced", "one-anchor-nlos", "wide-tall-anchor", "round-trip", "long-mission",
                     "fleet-paper", "fleet-city", "paper-fine")


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario with its city loaded; ``world()`` builds the true world."""

    spec: ScenarioSpec
    city: City
    source: str

    @property
    def uav(self) -> UavSpec:
        """The UAV ([uav]), or the first of a fleet ([[uavs]]): its lattice is the fleet's."""
        return self.spec.uav_list[0]

    @property
    def uavs(self) -> list[UavSpec]:
        return self.spec.uav_list

    @property
    def data_caps(self) -> np.ndarray:
        """What each node holds (inf: unlimited), docs/model.md section 15."""
        return np.array([np.inf if n.data is None else n.data for n in self.spec.nodes], dtype=float)

    @property
    def is_fleet(self) -> bool:
        """Whether the fleet model is needed: several UAVs, or a node with finite data. A one-entry [[uavs]]
        without caps is exactly a [uav] scenario."""
        return len(self.uavs) > 1 or bool(np.isfinite(self.data_caps).any())

    def for_uav(self, u: int) -> "Scenario":
        """The scenario seen by UAV ``u`` alone (its [uav]; same city, channel and nodes, caps dropped): what
        its world, safety controller, measurement log and learner are built from."""
        spec = self.spec.model_copy(update={"uav": self.uavs[u], "uavs": None})
        out = Scenario(spec, self.city, f"{self.source} (uav {u})")
        # the city's LoS indexes and the UAV's map are the fleet's, not rebuilt (or redrawn) per UAV
        for key in ("los_index", "uav_city", "uav_los_index"):
            out.__dict__[key] = getattr(self, key)
        return out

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
    def raytraced(self) -> bool:
        return self.spec.channel.model == "raytraced"

    @property
    def channel(self):
        """The true channel: ``SegmentedChannel``, or ``raytracing.RayTracedChannel`` (model = "raytraced")."""
        return self.true_channel()

    def true_channel(self, cache: bool | None = None):
        """``channel``; ``cache``: read and write the ray-tracing cache (None: unless SKYHARVEST_NO_CACHE)."""
        c = self.spec.channel
        if c.model == "raytraced":
            from .raytracing import RayTracedChannel

            return RayTracedChannel(self.city, c.raytracing, c.los.sigma_db, c.nlos.sigma_db,
                                    anchor=tuple(self.uav.start), cell_size=c.raytracing.cell(self.uav), cache=cache)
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

    @cached_property
    def uav_city(self) -> City:
        """The 3D map the UAV knows: the true city itself unless [map_errors] perturbs it (map_errors.py).

        The truth (LoS class, gains, scoring) always uses ``city``; what the UAV infers or plans from its map
        (the learner's LoS split, the feasible node positions, the learned world) uses this.
        """
        if self.spec.map_errors is None:
            return self.city
        from .map_errors import uav_map

        return uav_map(self.city, self.spec.map_errors, anchors_xy=self.nodes_xy[self.known],
                       node_height=self.node_height, altitude=self.uav.altitude)

    @cached_property
    def uav_los_index(self):
        """Exact LoS against ``uav_city`` (the very ``los_index`` when the map is the true city)."""
        if self.uav_city is self.city:
            return self.los_index
        from .geometry import LosIndex

        return LosIndex(self.uav_city)

    def world(self, cache: bool | None = None):
        """The true world: true node positions and the true channel (``cache``: see ``true_channel``)."""
        from .world import World

        return World.from_scenario(self, channel=self.true_channel(cache) if cache is not None else None)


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
    if not path.exists() and not path.is_symlink():
        builtin = f" (builtin scenarios: {', '.join(BUILTIN_SCENARIOS)})"
        raise ScenarioError(f"{path}: scenario file not found{builtin}")
    try:  # a FIFO, device or oversized file is refused without blocking or reading it whole
        text = read_text(path, "scenario file")
    except SkyharvestError as exc:
        raise ScenarioError(_one_line(str(exc))) from None
    return scenario_from_text(text, origin=str(path), base=path.resolve().parent)


def scenario_from_text(text: str, origin: str = "scenario", base: Path | None = None) -> Scenario:
    try:
        check_nesting(text, origin, "scenario")  # tomllib recurses once per level: refuse deep files first
        raw = tomllib.loads(text)
    except SkyharvestError as exc:
        raise ScenarioError(_one_line(str(exc))) from None
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise ScenarioError(f"{origin}: not valid TOML ({_one_line(str(exc))})") from None
    return scenario_from_dict(raw, origin=origin, base=base)


def scenario_from_dict(raw: dict, origin: str = "scenario", base: Path | None = None) -> Scenario:
    try:
        spec = ScenarioSpec.model_validate(raw)
    except ValidationError as exc:
        raise ScenarioError(f"{origin}: {_one_line(_first_error(exc))}") from None
    city = _load_city(spec.city, origin, base)
    _check_against_city(spec, city, origin)
    scenario = Scenario(spec, city, origin)
    if spec.map_errors is not None:
        try:
            _ = scenario.uav_city  # drawn now, so a map-error problem is refused at load time
        except ScenarioError as exc:
            raise ScenarioError(f"{origin}: {exc}") from None
    return scenario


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
        try:
            return generate_city(
                size=tuple(g.size), seed=g.seed, block=tuple(g.block), street=g.street, lots=tuple(g.lots),
                height_scale=g.height_scale, height_range=tuple(g.height_range), fill=g.fill,
            )
        except ScenarioError as exc:  # generate_city names its parameter (`block`: ...): name the key
            raise ScenarioError(re.sub(r"^`(\w+)`", r"city.generator.\1", str(exc))) from None
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: {exc}") from None
    except (ValueError, MemoryError) as exc:  # a generator setting numpy cannot honour
        raise ScenarioError(f"{origin}: city.generator: cannot generate the city ({_one_line(str(exc))})") from None


def _check_against_city(spec: ScenarioSpec, city: City, origin: str) -> None:
    def fail(msg: str):
        raise ScenarioError(f"{origin}: {msg}")

    lx, ly = city.size
    problem = size_problem(spec, (lx, ly))  # lattice, planning and link tables, radio map: before any is built
    if problem:
        fail(problem)
    h = spec.channel.node_height
    for i, u in enumerate(spec.uav_list):
        name = f"uavs[{i}]" if spec.uavs else "uav"
        for key in ("start", "end"):
            x, y = getattr(u, key)
            if not bool(city.inside_map(np.array([x, y]))[0]):
                fail(f"{name}.{key}: {[x, y]} is outside the map [0, {lx:g}] x [0, {ly:g}]")
        if u.altitude <= city.max_height:
            fail(f"{name}.altitude: {u.altitude:g} m is not above the tallest building ({city.max_height:g} m)")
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
