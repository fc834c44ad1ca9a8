"""Random scenario suites: N valid, diverse scenarios from one documented distribution.

A method tuned on the paper scenario can fail on a city, anchor layout or channel it has never seen; the
suite is what a generalization benchmark runs on. ``skyharvest scenarios --n N --seed S --out DIR``
writes ``DIR/s{S}_000.toml``, ``DIR/s{S}_000.city.json`` (generated cities only), ... and
``DIR/suite.json`` (each scenario's file, drawn parameters and tags). Scenario i is drawn from its own
random stream (``SeedSequence(S, spawn_key=(i,))``), so it depends on S and i only: the same seed gives
byte-identical files and ``--n 10`` is a prefix of ``--n 30``. Generated cities are written out as city files so a
suite stays the same even if the city generator changes.

Distribution of one scenario (uniform on the grid shown):

| parameter | drawn from |
|---|---|
| city | builtin EURECOM 600 x 800 m (p = 0.2) or a generated Manhattan grid (p = 0.8) |
| generated size Lx, Ly | 300-1000 m each, 10 m grid (not necessarily square) |
| block, street, lots | block 40-120 m per axis (5 m grid); street 10-30 m (1 m); 1-3 lots per axis |
| fill, heights | fill 0.70-1.00 (0.05); Rayleigh scale 8-25 m (1 m), truncated to [5, min(H, h - 5)] m, H 25-60 m |
| altitude h | 40-100 m (1 m) for a generated city, 46-100 m for EURECOM (its tallest roof is 40.9 m) |
| step c | 30-60 m (5 m), among the steps whose lattice bound (Lx/c + 1)(Ly/c + 1) is <= 300 positions |
| lattice offset | start = offset + c (i, j), offset 0..c-1 m per axis (1 m) |
| start, end | start uniform on the lattice; end = start (round trip) w.p. 0.3, else uniform 1..b-4 moves away |
| battery b | 12-40 (0.5 grid); always >= shortest path + 4 moves |
| S (samples per step) | 4-10 |
| nodes K, anchors | K 3-12; anchors 1..min(3, K - 1) (at least one unknown node); order shuffled |
| node positions | uniform over the street area (outside every building), 0.01 m grid |
| anchor beside a tall building | p = 0.35: one anchor 1-3 m (0.01 m) from a wall of one of the 5 tallest buildings |
| node height | 0-2 m (0.1 m) |
| alpha LoS / NLoS | 2.00-2.50 / 2.50-4.00 (0.01) |
| beta LoS / NLoS | -40.0..-30.0 dB / -40.0..beta_LoS dB (0.1 dB) |
| sigma LoS / NLoS | 1.0-4.0 dB / sigma_LoS..4.0 dB (0.1 dB) |
| tx power, noise | 20 dBm, -80 dBm (the paper's) |

A fleet suite (``--uavs U``, files ``s{S}u{U}_000.toml``, ...) draws the same scenarios and adds UAVs 1..U-1
from a stream of their own: each at UAV 0's altitude (p = 0.3) or 5 m per index above it, starting on a free
lattice cell within 3 moves of UAV 0's start, ending within 3 moves of its end, battery from its shortest
path + 4 moves to 40 (0.5 grid).

NLoS is never above LoS (alpha_NLoS >= alpha_LoS, beta_NLoS <= beta_LoS) and never less noisy. The
channel ranges, their sources and the measured lattice sizes and world-build times are in docs/suite.md.
Tags in suite.json: ``generated`` | ``eurecom``, ``one-anchor``, ``fleet``, ``shared-altitude`` (two UAVs of a fleet at one altitude),
``anchor-beside-tall-building``, ``round-trip``, ``long-mission`` (battery >= 30), ``many-nodes``
(K >= 9), ``large-city`` (a side >= 800 m).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from .._io import atomic_write, toml_value
from ..city import HEIGHT, X_MAX, X_MIN, Y_MAX, Y_MIN, City, builtin_city, generate_city
from ..errors import SkyharvestError
from ..limits import MAX_SUITE_SCENARIOS, MAX_UAVS
from ..scenario import _inside_union, scenario_from_dict
from ..world import Lattice

SUITE_FORMAT = "skyharvest-scenario-suite"
SUITE_VERSION = 1
MANIFEST = "suite.json"
EURECOM = "eurecom-urban-600x800"
MAX_LATTICE = 300  # positions: keeps a world build and a DP well under a second (README)
MARGIN_MOVES = 4  # battery above the shortest path, so the mission has choices
TALLEST = 5  # "one of the tallest buildings": the 5 tallest
TX_POWER_DBM, NOISE_DBM = 20.0, -80.0

# The distribution, as written to suite.json (the docstring's table in data).
DISTRIBUTION = {
    "p_eurecom": 0.2, "p_round_trip": 0.3, "p_anchor_beside_tall_building": 0.35,
    "size_m": [300, 1000], "block_m": [40, 120], "street_m": [10, 30], "lots": [1, 3], "fill": [0.7, 1.0],
    "height_scale_m": [8, 25], "height_top_m": [25, 60], "height_low_m": 5.0, "roof_clearance_m": 5.0,
    "altitude_m": [40, 100], "step_m": [30, 60], "max_lattice_positions": MAX_LATTICE,
    "battery": [12.0, 40.0], "battery_margin_moves": MARGIN_MOVES, "samples_per_step": [4, 10],
    "nodes": [3, 12], "anchors": [1, 3], "node_height_m": [0.0, 2.0], "wall_distance_m": [1.0, 3.0],
    "tallest_buildings": TALLEST,
    "alpha_los": [2.0, 2.5], "alpha_nlos": [2.5, 4.0], "beta_db": [-40.0, -30.0], "sigma_db": [1.0, 4.0],
    "tx_power_dbm": TX_POWER_DBM, "noise_dbm": NOISE_DBM,
}


@dataclass(frozen=True)
class SuiteScenario:
    """One drawn scenario: its files' text and what was drawn."""

    seed: int
    index: int
    toml: str
    city_json: str | None  # None for the builtin city
    params: dict
    tags: tuple[str, ...]
    uavs: int = 1

    @property
    def stem(self) -> str:
        return suite_stem(self.seed, self.index, self.uavs)

    @property
    def files(self) -> dict[str, str]:
        out = {f"{self.stem}.city.json": self.city_json} if self.city_json is not None else {}
        out[f"{self.stem}.toml"] = self.toml  # after its city: a scenario never names a missing file
        return out

    def manifest_entry(self) -> dict:
        return {"index": self.index, "file": f"{self.stem}.toml",
                "city_file": f"{self.stem}.city.json" if self.city_json is not None else None,
                "tags": list(self.tags), "params": self.params}


def suite_stem(seed: int, index: int, uavs: int = 1) -> str:
    """File stem of scenario ``index``: the seed (and a fleet's size) is in the name, so two suites can share
    one sweep."""
    return f"s{seed}_{index:03d}" if uavs == 1 else f"s{seed}u{uavs}_{index:03d}"


def scenario_rng(seed: int, index: int) -> np.random.Generator:
    """The stream of scenario ``index``: independent of how many scenarios the suite has."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))


def _grid(rng: np.random.Generator, lo: int, hi: int, unit: float = 1.0) -> float:
    """Uniform on {lo, ..., hi} * unit; dividing by 1 / unit gives 2.27, not 2.2700000000000005."""
    k = int(rng.integers(lo, hi + 1))
    return k / round(1 / unit) if unit < 1 else float(k * unit)


def _outside_buildings(city: City, xy: np.ndarray, z: float) -> bool:
    # The scenario validator's two tests (docs/model.md section 3: the city is the union of the boxes).
    return bool(city.inside_map(xy)[0]) and not bool(city.inside_building(xy, z)[0]) and not _inside_union(city, xy, z)


def _draw_city(rng: np.random.Generator, altitude: float, name: str) -> tuple[City, dict]:
    while True:  # redraw the rare city with no building at all (a few blocks, low fill)
        size = (_grid(rng, 30, 100, 10.0), _grid(rng, 30, 100, 10.0))
        g = {
            "size": list(size),
            "seed": int(rng.integers(0, 2**31)),
            "block": [_grid(rng, 8, 24, 5.0), _grid(rng, 8, 24, 5.0)],
            "street": _grid(rng, 10, 30),
            "lots": [int(rng.integers(1, 4)), int(rng.integers(1, 4))],
            "height_scale": _grid(rng, 8, 25),
            "height_range": [DISTRIBUTION["height_low_m"], min(_grid(rng, 25, 60), altitude - 5.0)],
            "fill": _grid(rng, 14, 20, 0.05),
        }
        city = generate_city(size=size, seed=g["seed"], block=tuple(g["block"]), street=g["street"],
                             lots=tuple(g["lots"]), height_scale=g["height_scale"],
                             height_range=tuple(g["height_range"]), fill=g["fill"], name=name)
        if len(city.boxes):
            return city, {"kind": "generated", **g}


def _lattice_bound(size: tuple[float, float], step: float) -> int:
    return (math.floor(size[0] / step) + 1) * (math.floor(size[1] / step) + 1)


def _street_point(rng: np.random.Generator, city: City, z: float) -> list[float]:
    lx, ly = city.size
    for _ in range(100_000):
        xy = np.round(rng.uniform([0.0, 0.0], [lx, ly]), 2)
        if _outside_buildings(city, xy, z):
            return [float(xy[0]), float(xy[1])]
    raise SkyharvestError(f"suite: city {city.name} has no street area to place a node")  # pragma: no cover


def _wall_distance(xy, box) -> float:
    dx = max(box[X_MIN] - xy[0], xy[0] - box[X_MAX], 0.0)
    dy = max(box[Y_MIN] - xy[1], xy[1] - box[Y_MAX], 0.0)
    return math.hypot(dx, dy)


def _beside_tall_building(rng: np.random.Generator, city: City, z: float) -> tuple[list[float], dict] | None:
    """A point 1-3 m outside a wall of one of the tallest buildings, in the street; None if none is found."""
    order = np.argsort(-city.boxes[:, HEIGHT], kind="stable")[:TALLEST]
    for _ in range(200):
        rank = int(rng.integers(len(order)))
        b = city.boxes[order[rank]]
        side = int(rng.integers(4))  # west, east, south, north wall
        d = _grid(rng, 100, 300, 0.01)
        t = rng.uniform(0.05, 0.95)
        along_x = b[X_MIN] + t * (b[X_MAX] - b[X_MIN])
        along_y = b[Y_MIN] + t * (b[Y_MAX] - b[Y_MIN])
        xy = [(b[X_MIN] - d, along_y), (b[X_MAX] + d, along_y), (along_x, b[Y_MIN] - d), (along_x, b[Y_MAX] + d)][side]
        xy = np.round(np.array(xy, dtype=float), 2)
        dist = _wall_distance(xy, b)  # after rounding: what the file says is what is recorded
        if 1.0 <= dist <= 3.0 and _outside_buildings(city, xy, z):
            return [float(xy[0]), float(xy[1])], {
                "building": int(order[rank]), "height_rank": rank + 1, "building_height": float(b[HEIGHT]),
                "wall": ("west", "east", "south", "north")[side], "wall_distance_m": round(dist, 6)}
    return None


def draw_scenario(seed: int, index: int, uavs: int = 1) -> SuiteScenario:
    """Scenario ``index`` of the suite with ``seed`` (see the module docstring for the distribution); with
    ``uavs`` > 1 the same draw flown by a fleet (the extra UAVs from a stream of their own)."""
    rng = scenario_rng(seed, index)
    stem = suite_stem(seed, index, uavs)
    eurecom = bool(rng.random() < DISTRIBUTION["p_eurecom"])
    if eurecom:
        altitude = _grid(rng, 46, 100)
        city, city_params = builtin_city(EURECOM), {"kind": "builtin", "name": EURECOM}
    else:
        altitude = _grid(rng, 40, 100)
        city, city_params = _draw_city(rng, altitude, name=f"suite-seed{seed}-{stem}")
    city_params = {**city_params, "buildings": len(city.boxes), "max_height": city.max_height}

    steps = [c for c in range(30, 61, 5) if _lattice_bound(city.size, c) <= MAX_LATTICE]
    step = float(steps[int(rng.integers(len(steps)))])
    offset = (float(rng.integers(0, int(step))), float(rng.integers(0, int(step))))
    lattice = Lattice(offset, offset, step, city.size)
    samples = int(rng.integers(4, 11))
    round_trip = bool(rng.random() < DISTRIBUTION["p_round_trip"])
    battery = _grid(rng, 24, 80, 0.5)
    start_p = int(rng.integers(lattice.n))
    start = [float(v) for v in lattice.positions[start_p]]
    if round_trip:
        end = list(start)
    else:
        moves = np.abs(lattice.ij - lattice.ij[start_p]).sum(axis=1)
        choices = np.flatnonzero((moves >= 1) & (moves <= battery - MARGIN_MOVES))
        end = [float(v) for v in lattice.positions[choices[int(rng.integers(len(choices)))]]]
    shortest = round((abs(end[0] - start[0]) + abs(end[1] - start[1])) / step)

    k = int(rng.integers(3, 13))
    n_anchors = int(rng.integers(1, min(3, k - 1) + 1))
    node_height = _grid(rng, 0, 20, 0.1)
    beside = None
    if rng.random() < DISTRIBUTION["p_anchor_beside_tall_building"]:
        beside = _beside_tall_building(rng, city, node_height)
    positions = [beside[0]] if beside else []
    positions += [_street_point(rng, city, node_height) for _ in range(k - len(positions))]
    known = [i < n_anchors for i in range(k)]  # the beside-building point, if any, is the first anchor
    order = [int(i) for i in rng.permutation(k)]
    nodes = [{"position": positions[i], "known": known[i]} for i in order]
    beside_node = order.index(0) if beside else None

    alpha_los = _grid(rng, 200, 250, 0.01)
    alpha_nlos = _grid(rng, 250, 400, 0.01)
    beta_los = _grid(rng, -400, -300, 0.1)
    beta_nlos = _grid(rng, -400, round(beta_los * 10), 0.1)
    sigma_los = _grid(rng, 10, 40, 0.1)
    sigma_nlos = _grid(rng, round(sigma_los * 10), 40, 0.1)
    channel = {"tx_power_dbm": TX_POWER_DBM, "noise_dbm": NOISE_DBM, "node_height": node_height,
               "los": {"alpha": alpha_los, "beta_db": beta_los, "sigma_db": sigma_los},
               "nlos": {"alpha": alpha_nlos, "beta_db": beta_nlos, "sigma_db": sigma_nlos}}
    uav = {"start": start, "end": end, "altitude": altitude, "step": step, "battery": battery,
           "samples_per_step": samples}

    tags = ["eurecom" if eurecom else "generated"]
    tags += ["one-anchor"] if n_anchors == 1 else []
    tags += ["anchor-beside-tall-building"] if beside else []
    tags += ["round-trip"] if round_trip else []
    tags += ["long-mission"] if battery >= 30 else []
    tags += ["many-nodes"] if k >= 9 else []
    tags += ["large-city"] if max(city.size) >= 800 else []

    city_key = {"builtin": EURECOM} if eurecom else {"file": f"{stem}.city.json"}
    raw = {"city": city_key, "uav": uav, "channel": channel, "nodes": nodes}
    if uavs > 1:
        fleet = [uav] + _draw_fleet(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, 1))),
                                    lattice, uav, uavs, city.max_height)
        raw = {"city": city_key, "uavs": fleet, "channel": channel, "nodes": nodes}
        tags.append("fleet")
        tags += ["shared-altitude"] if len({u["altitude"] for u in fleet}) < len(fleet) else []
    if beside:
        nodes[beside_node]["name"] = "beside-tall-building"
    # Validate in memory through the public loader (a generated city as its generator spec: the city file
    # holds exactly that city), so a scenario that would be refused is never written.
    check = dict(raw, city={"builtin": EURECOM} if eurecom else {"generator": {
        k: v for k, v in city_params.items() if k not in ("kind", "buildings", "max_height")}})
    scenario_from_dict(check, origin=f"suite scenario {stem}")

    params = {
        **({"uavs": [{k: u[k] for k in ("start", "end", "altitude", "battery")} for u in raw["uavs"]]}
           if uavs > 1 else {}),
        "city": city_params, "altitude": altitude, "step": step, "samples_per_step": samples,
        "lattice_shape": list(lattice.shape),
        "lattice_positions": lattice.n, "start": start, "end": end, "shortest_path_moves": shortest,
        "battery": battery, "nodes": k, "anchors": [i for i, n in enumerate(nodes) if n["known"]],
        "node_height": node_height, "channel": {"los": channel["los"], "nlos": channel["nlos"]},
        "beside_anchor": {"node": beside_node, **beside[1]} if beside else None,
    }
    flag = f" --uavs {uavs}" if uavs > 1 else ""
    header = (f"# skyharvest scenario suite, seed {seed}, scenario {index} "
              f"(`skyharvest scenarios --seed {seed}{flag}`; drawn parameters in {MANIFEST})\n# tags: {', '.join(tags)}\n")
    toml = header + _to_toml(raw)
    city_json = None if eurecom else json.dumps(city.to_dict(), indent=1) + "\n"
    return SuiteScenario(seed, index, toml, city_json, params, tuple(tags), uavs)


FLEET_NEAR_MOVES = 3  # a fleet's extra UAVs start (and end) within this many moves of UAV 0's start (end)


def _draw_fleet(rng: np.random.Generator, lattice: Lattice, uav: dict, n: int, max_height: float) -> list[dict]:
    """UAVs 1..n-1 of a fleet: each at UAV 0's altitude (p = 0.3) or 5 m per index above it, starting on a
    free lattice cell within ``FLEET_NEAR_MOVES`` of UAV 0's start (a shared depot), ending within as many
    moves of its end, with a battery of its own (>= its shortest path + the margin, up to 40)."""
    ij0 = lattice.ij[lattice.index(uav["start"])]
    ijF = lattice.ij[lattice.index(uav["end"])]
    taken = {(float(uav["altitude"]), tuple(uav["start"]))}
    out = []
    for u in range(1, n):
        alt = float(uav["altitude"]) if rng.random() < 0.3 else float(uav["altitude"]) + 5.0 * u
        near = np.abs(lattice.ij - ij0).sum(axis=1)
        starts = [p for p in np.flatnonzero(near <= FLEET_NEAR_MOVES)
                  if (alt, tuple(float(v) for v in lattice.positions[p])) not in taken]
        start = [float(v) for v in lattice.positions[starts[int(rng.integers(len(starts)))]]]
        ends = np.flatnonzero(np.abs(lattice.ij - ijF).sum(axis=1) <= FLEET_NEAR_MOVES)
        end = [float(v) for v in lattice.positions[ends[int(rng.integers(len(ends)))]]]
        taken.add((alt, tuple(start)))
        shortest = round((abs(end[0] - start[0]) + abs(end[1] - start[1])) / lattice.step)
        lo = 2 * (shortest + MARGIN_MOVES)
        battery = _grid(rng, lo, max(lo, 80), 0.5)
        out.append({"start": start, "end": end, "altitude": alt, "step": uav["step"], "battery": battery,
                    "samples_per_step": uav["samples_per_step"]})
    return out


def _to_toml(raw: dict) -> str:
    lines = []
    for section in ("city", "uav", "channel"):
        if section not in raw:
            continue
        lines.append(f"[{section}]")
        lines += [f"{k} = {toml_value(v)}" for k, v in raw[section].items()]
        lines.append("")
    for u in raw.get("uavs", []):
        lines.append("[[uavs]]")
        lines += [f"{k} = {toml_value(v)}" for k, v in u.items()]
        lines.append("")
    for node in raw["nodes"]:
        lines.append("[[nodes]]")
        lines += [f"{k} = {toml_value(v)}" for k, v in node.items()]
    return "\n".join(lines) + "\n"


def generate_suite(n: int, seed: int, uavs: int = 1) -> list[SuiteScenario]:
    return [draw_scenario(seed, i, uavs) for i in range(n)]


def manifest(suite: list[SuiteScenario], seed: int) -> dict:
    uavs = suite[0].uavs if suite else 1
    flag = f" --uavs {uavs}" if uavs > 1 else ""
    return {"format": SUITE_FORMAT, "version": SUITE_VERSION, "seed": seed, "n": len(suite),
            **({"uavs": uavs} if uavs > 1 else {}),
            "command": f"skyharvest scenarios --n {len(suite)} --seed {seed}{flag}",
            "distribution": DISTRIBUTION, "scenarios": [s.manifest_entry() for s in suite]}


def write_suite(out: str | Path, n: int, seed: int, force: bool = False, uavs: int = 1) -> list[SuiteScenario]:
    """Draw the suite, check that none of its files exists (unless ``force``), then write each atomically.

    The manifest is written last: a suite directory with a ``suite.json`` is complete.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SkyharvestError(f"`n`: must be a whole number >= 1 (got {n!r})")
    if n > MAX_SUITE_SCENARIOS:  # drawn in memory before anything is written
        raise SkyharvestError(f"`n`: {n:,} scenarios is over the limit of {MAX_SUITE_SCENARIOS:,} per suite")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SkyharvestError(f"`seed`: must be a whole number >= 0 (got {seed!r})")
    if isinstance(uavs, bool) or not isinstance(uavs, int) or not 1 <= uavs <= MAX_UAVS:
        raise SkyharvestError(f"`uavs`: must be a whole number 1..{MAX_UAVS} (got {uavs!r})")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SkyharvestError(f"`out` {out}: exists and is not a directory")
    suite = generate_suite(n, seed, uavs)
    files = {name: text for s in suite for name, text in s.files.items()}
    files[MANIFEST] = json.dumps(manifest(suite, seed), indent=1) + "\n"
    if not force:
        taken = [name for name in files if (out / name).exists()]
        if taken:
            raise SkyharvestError(f"`out` {out}: {len(taken)} of the suite's {len(files)} files already exist "
                                  f"(first: {out / taken[0]}); refusing to overwrite (pass `force=True`)")
    for name, text in files.items():
        atomic_write(out / name, partial(_write_readable, text=text), overwrite=force)
    return suite


def _write_readable(tmp: Path, text: str) -> None:
    tmp.write_text(text)
    os.chmod(tmp, 0o644)  # mkstemp makes it private; a suite is meant to be shared (sweeps, Ray workers)
