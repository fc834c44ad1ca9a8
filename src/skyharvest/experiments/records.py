"""The files a sweep reads back, checked as untrusted input: one validator per record kind.

A sweep folder may sit on a shared filesystem, so a run summary (``runs/<id>.json``), an error record
(``runs/<id>.error.json``), the manifest and an ``events.jsonl`` row are checked for types, shapes,
ranges and finiteness before anything uses them; a bad one is refused in one line naming the file and
the field. Names that become paths (run ids, scenario tags, methods) are safe names: one path component,
no separator, no ``..``, no control character. This module is also the one place that derives those
names (``scenario_tag``, ``run_id_of``) and the figure inputs a summary stores (``figure_inputs``), so
that ``report`` never has to rebuild the scenario a summary names.

A fleet run's summary (docs/model.md section 15) is checked as strictly: ``FLEET_KEYS`` (its UAV count and
its yardstick: the best-known joint plan = ``optimum``, an upper bound, ``exact``), every action list one
list per UAV, scores up to upper bound / best-known, and figure inputs per UAV (``FLEET_FIGURE_KEYS``).
"""

from __future__ import annotations

import re
from pathlib import Path

from .. import limits
from .._io import read_json_object
from ..agents.evaluate import FLOWN_KEYS
from ..errors import SkyharvestError
from .checks import (MAX_DISTANCE_M, MAX_NAME, MAX_TEXT, _UNSAFE_CHAR, _Check,  # noqa: F401 (re-exported)
                     is_safe_name)

MAX_SCORE = 1.5  # a score is expected data over the exact optimum: above 1 only by rounding; 1.5 is a typo
MAX_STEPS = 2 * limits.MAX_BATTERY_STEPS  # actions of one flight (hovering costs half a move)
MAX_DATA = 1e12  # expected data, bits/s/Hz
MAX_SECONDS = 1e9
MAX_SEED = 2**63 - 1
MANIFEST_VERSION = 1

def safe_name(text: str) -> str:
    """``text`` made a safe name: every other character becomes ``_``, ``..`` becomes ``_``."""
    s = _UNSAFE_CHAR.sub("_", text).replace("..", "_")
    s = re.sub(r"^[^\w]+", "", s)[:MAX_NAME].rstrip(" .")
    return s if is_safe_name(s) else "scenario"


def scenario_tag(scenario: str) -> str:
    """The name of a scenario in run ids and report file names: the file's name without ``.toml`` (a
    builtin name as it is), made safe, so that no file name derived from it leaves its folder."""
    name = Path(scenario).name
    if name.endswith(".toml") and len(name) > len(".toml"):
        name = name[: -len(".toml")]
    return safe_name(name)


def run_id_of(scenario: str, method: str, seed: int) -> str:
    return f"{scenario_tag(scenario)}__{method}__seed{seed}"


# ---- run summary ----------------------------------------------------------------------------------------
SUMMARY_KEYS = ("status", "run_id", "scenario_arg", "method", "seed", "optimum", "real_episodes_to_95", "curve",
                "seconds")
FIGURE_KEYS = ("city_size", "city_boxes", "nodes_xy", "known", "trajectory")
# a fleet's summary (docs/model.md section 15): scored over the best-known joint plan, one action list per UAV
FLEET_KEYS = ("fleet", "uavs", "best_expected_data", "upper_bound", "exact")
FLEET_FIGURE_KEYS = ("city_size", "city_boxes", "nodes_xy", "known", "trajectories", "altitudes")
ROUNDING = 1e-9  # relative: a flight's data recomputed in another order than its yardstick's


def check_run_summary(d, path) -> dict:
    """A finished run's summary as ``report`` and ``sweep`` use it; returns it, or raises one line. Its curve
    points carry the flown flight (``FLOWN_KEYS``) unless an older version wrote it."""
    from ..agents.evaluate import real_episodes_to

    c = _Check(path, "run summary")
    c.obj(d, "", SUMMARY_KEYS)
    if d["status"] != "ok":
        c.fail("status", "must be 'ok' in a run summary", d["status"])
    c.name(d["run_id"], "run_id")
    c.text(d["scenario_arg"], "scenario_arg")
    c.name(d["method"], "method")
    c.integer(d["seed"], "seed", 0, MAX_SEED)
    if d["run_id"] != run_id_of(d["scenario_arg"], d["method"], d["seed"]):
        c.fail("run_id", f"is not the run of its scenario, method and seed "
               f"({run_id_of(d['scenario_arg'], d['method'], d['seed'])!r})", d["run_id"])
    if Path(path).name != f"{d['run_id']}.json":
        c.fail("run_id", "does not match the file name", d["run_id"])
    c.number(d["optimum"], "optimum", 1e-300, MAX_DATA)
    c.number(d["seconds"], "seconds", 0.0, MAX_SECONDS)
    fleet = _check_fleet(c, d)
    curve = c.array(d["curve"], "curve", limits.MAX_ITERATIONS, 1)
    flown = isinstance(curve[0], dict) and any(k in curve[0] for k in FLOWN_KEYS)
    if fleet is not None and not flown:
        c.fail("curve[0].flown_actions", "missing (a fleet summary stores every flight)", show=False)
    for i, e in enumerate(curve):
        f = f"curve[{i}]"
        c.obj(e, f, ("real_episodes", "score", "expected_data", "actions"))
        if c.integer(e["real_episodes"], f"{f}.real_episodes", 1, limits.MAX_ITERATIONS) != i + 1:
            c.fail(f"{f}.real_episodes", f"must be {i + 1} (episodes 1, 2, ... in order)", e["real_episodes"])
        _check_flight(c, e, f, d["optimum"], "", min_steps=0, fleet=fleet)  # the greedy flight after the episode
        _check_flown(c, e, f, d["optimum"], flown, fleet)
        if fleet is not None and "planned_expected_data" in e:
            c.number(e["planned_expected_data"], f"{f}.planned_expected_data", 0.0, MAX_DATA)
        c.distances(e.get("localization_error_m"), f"{f}.localization_error_m")
    to95 = real_episodes_to([e["score"] for e in curve], 0.95)
    if d["real_episodes_to_95"] != to95 or isinstance(d["real_episodes_to_95"], bool):
        c.fail("real_episodes_to_95", f"does not match the curve (which gives {to95})", d["real_episodes_to_95"])
    c.distances(d.get("localization_error_m"), "localization_error_m")
    if "localization_error_m" in curve[-1] and d.get("localization_error_m") != curve[-1]["localization_error_m"]:
        c.fail("localization_error_m", "must be the last curve entry's", d.get("localization_error_m"))
    est = d.get("estimated_positions")
    if est is not None:
        c.points(est, "estimated_positions", limits.MAX_NODES, 1)
    if d.get("figure") is not None:
        if fleet is None:
            _check_figure(c, d["figure"], est)
        else:
            _check_fleet_figure(c, d["figure"], est, fleet, curve[-1]["actions"])
    return d


def _check_fleet(c: _Check, d: dict) -> dict | None:
    """A fleet summary's yardstick (None for one UAV, whose summary has none of ``FLEET_KEYS``): the number of
    UAVs, the best-known plan (= ``optimum``, what every score is over), an upper bound at least that, and
    ``exact`` only where the bound meets the plan. Returns {"uavs", "max_score"}: no safe joint flight
    exceeds the bound, so no score exceeds upper_bound / best_expected_data."""
    from ..agents import registry

    known = d["method"] in registry.names()
    if "fleet" not in d or d["fleet"] is False:
        if known and registry.spec(d["method"]).fleet:
            c.fail("fleet", f"{'missing' if 'fleet' not in d else 'must be true'}: {d['method']} is a fleet method "
                   "(a fleet summary has fleet: true)", show=False)
        extra = [k for k in FLEET_KEYS[1:] if k in d]
        if extra:
            c.fail(extra[0], "only in a fleet summary (fleet: true)", show=False)
        return None
    if d["fleet"] is not True:
        c.fail("fleet", "must be true or false", d["fleet"])
    if known and not registry.spec(d["method"]).fleet:
        c.fail("method", "is not a fleet method (a fleet summary is a fleet method's)", d["method"])
    c.obj(d, "", FLEET_KEYS)
    n = c.integer(d["uavs"], "uavs", 1, limits.MAX_UAVS)
    best = c.number(d["best_expected_data"], "best_expected_data", 1e-300, MAX_DATA)
    if best != d["optimum"]:
        c.fail("best_expected_data", "must be the optimum (every score is over the best-known joint plan)", best)
    bound = c.number(d["upper_bound"], "upper_bound", 0.0, MAX_DATA)
    if bound < best * (1 - ROUNDING):
        c.fail("upper_bound", f"must be at least best_expected_data ({best:g})", bound)
    if not isinstance(d["exact"], bool):
        c.fail("exact", "must be true or false", d["exact"])
    if d["exact"] and bound > best * (1 + 1e-6):
        c.fail("exact", f"must be false: the upper bound ({bound:g}) is above the best-known plan ({best:g})",
               d["exact"])
    return {"uavs": n, "max_score": bound / best * (1 + ROUNDING)}


def _check_flown(c: _Check, e: dict, f: str, optimum: float, stored: bool, fleet: dict | None = None) -> None:
    """The flight a curve point's real episode flew: every one of ``FLOWN_KEYS`` in every point, or (a
    summary written before flights were scored) none in any."""
    if not stored:
        extra = [k for k in FLOWN_KEYS if k in e]
        if extra:
            c.fail(f"{f}.{extra[0]}", "must be absent, as in curve[0] (a summary stores every flight or none)",
                   show=False)
        return
    for k in FLOWN_KEYS:
        if k not in e:
            c.fail(f"{f}.{k}", "missing", show=False)
    _check_flight(c, e, f, optimum, "flown_", min_steps=1, fleet=fleet)


def _check_flight(c: _Check, e: dict, f: str, optimum: float, prefix: str, min_steps: int,
                  fleet: dict | None = None) -> None:
    """``{prefix}actions`` (actions 0..4; for a fleet one such list per UAV), ``{prefix}score`` and
    ``{prefix}expected_data`` = score x optimum."""
    field = f"{f}.{prefix}actions"
    if fleet is None:
        _check_actions(c, e[f"{prefix}actions"], field, min_steps)
    else:
        joint = c.array(e[f"{prefix}actions"], field, limits.MAX_UAVS)
        if len(joint) != fleet["uavs"]:
            c.fail(field, f"must hold one action list per UAV ({fleet['uavs']})", len(joint))
        for u, acts in enumerate(joint):
            _check_actions(c, acts, f"{field}[{u}]", min_steps)
    hi = MAX_SCORE if fleet is None else fleet["max_score"]
    c.number(e[f"{prefix}score"], f"{f}.{prefix}score", 0.0, hi)
    c.number(e[f"{prefix}expected_data"], f"{f}.{prefix}expected_data", 0.0, MAX_DATA)
    if abs(e[f"{prefix}expected_data"] - e[f"{prefix}score"] * optimum) > 1e-6 * max(1.0, optimum):
        c.fail(f"{f}.{prefix}expected_data", f"must be {prefix}score x optimum", e[f"{prefix}expected_data"])


def _check_actions(c: _Check, acts, field: str, min_steps: int) -> None:
    for j, a in enumerate(c.array(acts, field, MAX_STEPS, min_steps)):
        c.integer(a, f"{field}[{j}]", 0, 4)


def _check_figure(c: _Check, f, est) -> None:
    c.obj(f, "figure", FIGURE_KEYS, FIGURE_KEYS)
    size = _check_figure_world(c, f, est)
    c.points(f["trajectory"], "figure.trajectory", MAX_STEPS + 1, 1, (0.0, 0.0), tuple(size))


def _check_fleet_figure(c: _Check, f, est, fleet: dict, actions: list) -> None:
    """A fleet's figure inputs: the world, and per UAV its altitude and the positions of the final joint
    flight (its start, then one position per action of ``actions``, the last curve point's)."""
    c.obj(f, "figure", FLEET_FIGURE_KEYS, FLEET_FIGURE_KEYS)
    size = _check_figure_world(c, f, est)
    n = fleet["uavs"]
    for i, a in enumerate(c.array(f["altitudes"], "figure.altitudes", n, n)):
        c.number(a, f"figure.altitudes[{i}]", limits.MIN_LENGTH_M, limits.MAX_COORDINATE_M)
    for u, t in enumerate(c.array(f["trajectories"], "figure.trajectories", n, n)):
        steps = len(actions[u]) + 1
        c.points(t, f"figure.trajectories[{u}]", steps, steps, (0.0, 0.0), tuple(size))


def _check_figure_world(c: _Check, f: dict, est) -> list:
    """The figure's city and nodes (one UAV or a fleet); returns the city's size."""
    size = c.array(f["city_size"], "figure.city_size", 2, 2)
    for k in range(2):
        c.number(size[k], f"figure.city_size[{k}]", limits.MIN_LENGTH_M, limits.MAX_CITY_EXTENT_M)
    m = limits.MAX_COORDINATE_M
    for i, b in enumerate(c.array(f["city_boxes"], "figure.city_boxes", limits.MAX_BUILDINGS)):
        c.array(b, f"figure.city_boxes[{i}]", 5, 5)
        x0, y0, x1, y1 = (c.number(b[k], f"figure.city_boxes[{i}][{k}]", -m, m) for k in range(4))
        c.number(b[4], f"figure.city_boxes[{i}][4]", 0.0, m)
        if not (x0 < x1 and y0 < y1):
            c.fail(f"figure.city_boxes[{i}]", "must be [x_min, y_min, x_max, y_max, height]", b)
    nodes = c.points(f["nodes_xy"], "figure.nodes_xy", limits.MAX_NODES, 1)
    known = c.array(f["known"], "figure.known", len(nodes), len(nodes))
    for i, k in enumerate(known):
        if not isinstance(k, bool):
            c.fail(f"figure.known[{i}]", "must be true or false", k)
    if est is not None and len(est) != len(nodes):
        c.fail("estimated_positions", f"must hold one position per node ({len(nodes)})", len(est))
    return size


def load_run_summary(path) -> dict:
    return check_run_summary(read_json_object(path, "run summary"), path)


def figure_inputs(scenario, actions) -> dict:
    """What Fig. 2 draws, stored in a run summary: the city, the true nodes, the flown positions. For a fleet
    (``scenario.is_fleet``; ``actions`` one list per UAV) every UAV's positions and altitude instead."""
    import numpy as np

    city = scenario.city
    out = {"city_size": [float(x) for x in city.size], "city_boxes": np.asarray(city.boxes, float).tolist(),
           "nodes_xy": scenario.nodes_xy.tolist(), "known": [bool(k) for k in scenario.known]}
    if not scenario.is_fleet:
        return {**out, "trajectory": _positions(scenario, scenario.uav, actions)}
    if not isinstance(actions, (list, tuple)) or len(actions) != len(scenario.uavs):
        raise SkyharvestError(f"{scenario.source}: a stored joint flight must hold one action list per UAV "
                              f"({len(scenario.uavs)})")
    return {**out, "trajectories": [_positions(scenario, u, a) for u, a in zip(scenario.uavs, actions)],
            "altitudes": [float(u.altitude) for u in scenario.uavs]}


def _positions(scenario, uav, actions) -> list:
    """The lattice positions of ``uav`` flying ``actions`` from its start, the start included."""
    import numpy as np

    from ..world import Lattice

    lat = Lattice(tuple(uav.start), tuple(uav.end), uav.step, scenario.city.size)
    p, path = lat.start_index, [lat.start_index]
    for a in actions:
        p = int(lat.neighbor[p, a])
        if p < 0:
            raise SkyharvestError(f"{scenario.source}: a stored flight leaves the lattice")
        path.append(p)
    return lat.positions[np.array(path)].tolist()


# ---- error record ---------------------------------------------------------------------------------------
def check_error_record(d, path) -> dict:
    c = _Check(path, "error record")
    c.obj(d, "", ("status", "run_id", "error"))
    if d["status"] != "error":
        c.fail("status", "must be 'error' in an error record", d["status"])
    c.name(d["run_id"], "run_id")
    if Path(path).name != f"{d['run_id']}.error.json":
        c.fail("run_id", "does not match the file name", d["run_id"])
    c.text(d["error"], "error", 100_000)
    for k in ("scenario_arg", "method"):
        if k in d:
            c.text(d[k], k)
    if "seed" in d:
        c.integer(d["seed"], "seed", 0, MAX_SEED)
    if "traceback" in d and not isinstance(d["traceback"], str):
        c.fail("traceback", "must be a string", d["traceback"])
    return d


def load_error_record(path) -> dict:
    return check_error_record(read_json_object(path, "error record"), path)


# ---- manifest -------------------------------------------------------------------------------------------
SETTINGS_KEYS = ("scenarios", "methods", "seeds", "real_episodes", "config")


def check_manifest(d, path) -> dict:
    c = _Check(path, "manifest")
    c.obj(d, "", ("version", "settings"), ("created",))
    if isinstance(d["version"], bool) or d["version"] != MANIFEST_VERSION or not isinstance(d["version"], int):
        c.fail("version", f"unsupported manifest version (this version reads the number {MANIFEST_VERSION})",
               d["version"])
    if "created" in d:
        c.text(d["created"], "created", 64)
    s = c.obj(d["settings"], "settings", SETTINGS_KEYS, SETTINGS_KEYS)
    for i, x in enumerate(c.array(s["scenarios"], "settings.scenarios", 100_000, 1)):
        c.text(x, f"settings.scenarios[{i}]")
    methods = c.array(s["methods"], "settings.methods", 1000, 1)
    for i, x in enumerate(methods):
        c.name(x, f"settings.methods[{i}]")
    for i, x in enumerate(c.array(s["seeds"], "settings.seeds", limits.MAX_ITERATIONS, 1)):
        c.integer(x, f"settings.seeds[{i}]", 0, MAX_SEED)
    eps = c.obj(s["real_episodes"], "settings.real_episodes", tuple(methods), tuple(methods))
    for m, n in eps.items():
        c.integer(n, f"settings.real_episodes.{m}", 1, limits.MAX_ITERATIONS)
    c.obj(s["config"], "settings.config")
    return d


def load_manifest(path) -> dict:
    return check_manifest(read_json_object(path, "manifest"), path)


# ---- events.jsonl ---------------------------------------------------------------------------------------
EVENT_KEYS = ("method", "seed", "real_episodes", "score", "expected_data", "steps", "localization_error_m",
              "seconds")
EVENT_OPTIONAL = ("flown_score",)  # absent from rows written before flights were scored


def check_event(row, where) -> dict:
    """One ``events.jsonl`` row (``where``: the file and line), returned with every key of a current row.
    ``seconds`` may be null (a row rebuilt from the checkpoint, its time unknown); so may ``flown_score``,
    and a row without it (an older version's) is read with it null."""
    c = _Check(where, "run log row")
    c.obj(row, "", EVENT_KEYS, EVENT_KEYS + EVENT_OPTIONAL)
    row = {**row, "flown_score": row.get("flown_score")}
    if row["flown_score"] is not None:
        c.number(row["flown_score"], "flown_score", 0.0, MAX_SCORE)
    c.name(row["method"], "method")
    c.integer(row["seed"], "seed", 0, MAX_SEED)
    c.integer(row["real_episodes"], "real_episodes", 1, limits.MAX_ITERATIONS)
    c.number(row["score"], "score", 0.0, MAX_SCORE)
    c.number(row["expected_data"], "expected_data", 0.0, MAX_DATA)
    c.integer(row["steps"], "steps", 0, MAX_STEPS)
    c.distances(row["localization_error_m"], "localization_error_m")
    if row["seconds"] is not None:
        c.number(row["seconds"], "seconds", 0.0, MAX_SECONDS)
    return row
