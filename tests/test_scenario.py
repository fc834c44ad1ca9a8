"""Scenario files (docs/model.md sections 2 and 3): what loads, what is refused, and how the refusal reads.

Every refusal is checked on a broken copy of the paper scenario written to a real TOML file and loaded
with ``load_scenario``, so the whole path (TOML parser, pydantic models, city checks) is exercised. The
message must be ONE line, start with the file name, then name the key, and carry no Python internals.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from skyharvest.city import X_MAX, X_MIN, Y_MAX, Y_MIN, builtin_city
from skyharvest.errors import ScenarioError, SkyharvestError
from skyharvest.scenario import Scenario, load_scenario, scenario_from_dict, scenario_from_text

from conftest import paper_layout

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data" / "scenarios"
PACKAGED_CITY = resources.files("skyharvest") / "data" / "cities" / "eurecom-urban-600x800.json"
# SHA-256 of the paper's city file as published with the paper's scenario (186 boxes, 5-41 m).
EURECOM_SHA256 = "e25e5f4c9f8f71a003216ba89ad09e7bb48e7edaed61a0fcdb3ec85fb093e482"

# The paper scenario: start (100, 100), end (300, 400), step 50 -> shortest path 4 + 6 = 10 moves.
SHORTEST_PATH = 10


# ------------------------------------------------------------------------------------------ helpers


def paper_dict() -> dict:
    """The builtin paper scenario as the dict TOML gives (a fresh copy to break)."""
    text = (resources.files("skyharvest") / "data" / "scenarios" / "paper.toml").read_text()
    return tomllib.loads(text)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, str)):
        return json.dumps(v)  # a JSON string is a valid TOML basic string for our plain values
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def dump_toml(d: dict) -> str:
    """Enough TOML writing for scenarios: top-level scalars, [tables] (nested ones inline), [[arrays]]."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, (dict, list))]
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for item in v:
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in item.items()]
        elif isinstance(v, list):
            lines.insert(0, f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def write_scenario(folder: Path, d: dict, name: str = "x.toml") -> Path:
    path = folder / name
    path.write_text(dump_toml(d))
    return path


def assert_one_clean_line(msg: str) -> None:
    assert msg and "\n" not in msg and "\r" not in msg, msg
    for internal in ("Traceback", "pydantic", "errors.pydantic.dev", "For further information", "Spec",
                     "instance of", "Value error", "Input should", "after validation"):
        assert internal not in msg, f"{internal!r} leaks into {msg!r}"


def refused(folder: Path, d: dict, key: str, *reason: str) -> str:
    """Load ``d`` from a file; it must fail with '<file>: <key>: <reason...>' on one line, writing nothing."""
    path = write_scenario(folder, d)
    before = sorted(folder.rglob("*"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert_one_clean_line(msg)
    assert msg.startswith(f"{path}: {key}: "), f"expected key {key!r} in {msg!r}"
    for part in reason:
        assert part in msg, f"expected {part!r} in {msg!r}"
    assert sorted(folder.rglob("*")) == before, "a refused scenario must not write anything"
    e = info.value
    assert e.__cause__ is None and (e.__context__ is None or e.__suppress_context__), "no chained traceback"
    return msg


def accepted(folder: Path, d: dict) -> Scenario:
    return load_scenario(write_scenario(folder, d))


def setin(d: dict, dotted: str, value) -> dict:
    *parents, last = dotted.split(".")
    for p in parents:
        d = d[p]
    d[last] = value
    return d


def delin(d: dict, dotted: str) -> None:
    *parents, last = dotted.split(".")
    for p in parents:
        d = d[p]
    del d[last]


def broken(dotted: str, value) -> dict:
    d = paper_dict()
    setin(d, dotted, value)
    return d


def free_point_on_wall(city) -> list[float]:
    """A point on some building's west wall (mid-height of the wall) that no building's interior holds."""
    for b in city.boxes:
        p = [float(b[X_MIN]), float((b[Y_MIN] + b[Y_MAX]) / 2)]
        if 0 <= p[0] and not city.inside_building(np.array(p))[0]:
            return p
    pytest.fail("no free wall point in the city")


# ------------------------------------------------------------------------------ the paper scenario


def test_builtin_paper_scenario_loads():
    s = load_scenario("paper")
    assert isinstance(s, Scenario)
    assert s.city.size == (600.0, 800.0)
    assert len(s.city.boxes) == 186
    assert 5.0 <= s.city.boxes[:, 4].min() and s.city.max_height <= 41.0
    u = s.uav
    assert (u.start, u.end, u.altitude, u.step, u.battery, u.samples_per_step) == (
        [100.0, 100.0], [300.0, 400.0], 60.0, 50.0, 20.0, 10)
    assert s.nodes_xy.shape == (6, 2)
    assert s.known.tolist() == [True, True, False, False, False, False]
    assert s.node_height == 0.0
    assert s.radio.__class__.__name__ == "Radio"
    c = s.spec.channel
    assert (c.los.alpha, c.los.beta_db, c.los.sigma_db) == (2.27, -30.0, math.sqrt(2))
    assert (c.nlos.alpha, c.nlos.beta_db, c.nlos.sigma_db) == (3.64, -35.0, math.sqrt(5))
    assert (c.tx_power_dbm, c.noise_dbm) == (20.0, -80.0)


def test_packaged_city_is_the_papers_city():
    import hashlib

    assert hashlib.sha256(PACKAGED_CITY.read_bytes()).hexdigest() == EURECOM_SHA256
    data = json.loads(PACKAGED_CITY.read_text())
    assert data["name"] == "eurecom-urban-600x800" and data["size"] == [600, 800] and len(data["buildings"]) == 186
    heights = [b["height"] for b in data["buildings"]]
    assert 5.0 <= min(heights) <= 5.5 and 40.0 < max(heights) <= 41.0
    licence = resources.files("skyharvest") / "data" / "cities" / "eurecom-urban-600x800.LICENSE.txt"
    text = licence.read_text()
    assert "BSD 3-Clause" in text and "Jichao Chen" in text and "Jichao Chen" in data["source"]


def _same_scenario(a: Scenario, b: Scenario) -> None:
    assert a.spec.uav == b.spec.uav
    assert a.spec.channel == b.spec.channel
    assert a.spec.nodes == b.spec.nodes
    assert a.city.size == b.city.size
    np.testing.assert_array_equal(a.city.boxes, b.city.boxes)


def test_distributed_paper_scenario_matches_builtin(tmp_path):
    paper = load_scenario(paper_layout(tmp_path / "dist"))
    assert paper.spec.city.file == "../data/eurecom-urban-600x800.json"
    _same_scenario(paper, load_scenario("paper"))


def test_relative_city_path_resolves_against_the_scenario_folder_not_the_cwd(tmp_path, monkeypatch):
    builtin = load_scenario("paper")
    root = tmp_path / "dist"
    paper = paper_layout(root)
    # From an unrelated cwd, by absolute path.
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    _same_scenario(load_scenario(paper), builtin)
    # From a cwd where "../data/..." would point elsewhere (tmp_path/data), by a relative path.
    monkeypatch.chdir(root)
    s = load_scenario(Path("scenarios") / "paper.toml")
    _same_scenario(s, builtin)
    # Same, but a decoy city sits where a cwd-relative lookup would land.
    decoy_root = tmp_path / "decoy"
    (decoy_root / "data").mkdir(parents=True)
    decoy = {"name": "decoy", "size": [1, 1], "buildings": []}
    (decoy_root / "data" / "eurecom-urban-600x800.json").write_text(json.dumps(decoy))
    (decoy_root / "cwd").mkdir()
    monkeypatch.chdir(decoy_root / "cwd")
    _same_scenario(load_scenario(os.path.relpath(paper)), builtin)


def test_scenario_and_city_copied_elsewhere(tmp_path, monkeypatch):
    """Copy a scenario with its relative city into tmp_path (the paper's layout, and side by side)."""
    builtin = load_scenario("paper")
    d = paper_dict()
    # The paper's layout: scenarios/paper.toml + data/<city>.json, the scenario written from the dict.
    (tmp_path / "a" / "scenarios").mkdir(parents=True)
    (tmp_path / "a" / "data").mkdir()
    shutil.copyfile(PACKAGED_CITY, tmp_path / "a" / "data" / "eurecom-urban-600x800.json")
    d["city"] = {"file": "../data/eurecom-urban-600x800.json"}
    path = write_scenario(tmp_path / "a" / "scenarios", d, "paper.toml")
    # Side by side, with a plain relative name.
    (tmp_path / "b").mkdir()
    shutil.copyfile(PACKAGED_CITY, tmp_path / "b" / "city.json")
    d["city"] = {"file": "city.json"}
    side = write_scenario(tmp_path / "b", d, "mine.toml")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    _same_scenario(load_scenario(path), builtin)
    _same_scenario(load_scenario(side), builtin)
    _same_scenario(load_scenario(os.path.relpath(side)), builtin)
    # Moving the city away makes it fail with the path resolved against the scenario folder.
    (tmp_path / "b" / "city.json").unlink()
    with pytest.raises(ScenarioError) as info:
        load_scenario(os.path.relpath(side))
    msg = str(info.value)
    assert_one_clean_line(msg)
    assert "city.file: " in msg and str((tmp_path / "b" / "city.json").resolve()) in msg and "not found" in msg


def test_absolute_city_path_and_text_and_dict_entry_points(tmp_path):
    d = paper_dict()
    d["city"] = {"file": str(Path(str(PACKAGED_CITY)).resolve())}
    s = scenario_from_text(dump_toml(d), origin="inline")  # absolute: no base needed
    _same_scenario(s, load_scenario("paper"))
    assert s.source == "inline"
    d["city"] = {"file": "city.json"}
    with pytest.raises(ScenarioError, match=r"^inline: city\.file: a relative path needs a scenario file"):
        scenario_from_dict(d, origin="inline")
    shutil.copyfile(PACKAGED_CITY, tmp_path / "city.json")
    _same_scenario(scenario_from_dict(d, origin="inline", base=tmp_path), s)


def test_scenario_error_is_a_skyharvest_error():
    assert issubclass(ScenarioError, SkyharvestError)


# --------------------------------------------------------------------------- structure and types


@pytest.mark.parametrize(
    "dotted, value, key",
    [
        ("bogus", 1, "bogus"),
        ("uav.speed", 10.0, "uav.speed"),
        ("channel.los.gamma", 1.0, "channel.los.gamma"),
        ("city.name", "x", "city.name"),
    ],
)
def test_unknown_key(tmp_path, dotted, value, key):
    refused(tmp_path, broken(dotted, value), key, "unknown key")


def test_unknown_key_in_a_node_and_in_an_unknown_section(tmp_path):
    d = paper_dict()
    d["nodes"][2]["height"] = 3.0
    refused(tmp_path, d, "nodes[2].height", "unknown key")
    refused(tmp_path, broken("agent", {"lr": 0.1}), "agent", "unknown key")


@pytest.mark.parametrize(
    "dotted, value, key, reason",
    [
        ("uav.altitude", "60", "uav.altitude", "number"),
        ("uav.battery", "20", "uav.battery", "number"),
        ("channel.tx_power_dbm", "20 dBm", "channel.tx_power_dbm", "number"),
        ("uav.altitude", True, "uav.altitude", "number"),
        ("uav.step", False, "uav.step", "number"),
        ("channel.los.alpha", True, "channel.los.alpha", "number"),
        ("uav.samples_per_step", 10.0, "uav.samples_per_step", "integer"),
        ("uav.samples_per_step", True, "uav.samples_per_step", "integer"),
        ("uav.start", [100.0, 100.0, 60.0], "uav.start", "at most 2"),
        ("uav.start", [100.0], "uav.start", "at least 2"),
        ("uav.end", [], "uav.end", "at least 2"),
        ("uav.start", "100,100", "uav.start", "list"),
        ("uav.start", [100.0, "100"], "uav.start[1]", "number"),
        ("uav", 5, "uav", "table"),
        ("channel.los", 2.27, "channel.los", "table"),
        ("nodes", {"position": [200.0, 80.0], "known": True}, "nodes", "list"),
    ],
)
def test_wrong_type(tmp_path, dotted, value, key, reason):
    refused(tmp_path, broken(dotted, value), key, reason)


def test_wrong_type_in_nodes(tmp_path):
    d = paper_dict()
    d["nodes"][0]["known"] = "yes"
    refused(tmp_path, d, "nodes[0].known", "boolean", "'yes'")
    d = paper_dict()
    d["nodes"][2]["position"] = [60.0, 320.0, 0.0]
    refused(tmp_path, d, "nodes[2].position", "at most 2")
    d = paper_dict()
    d["nodes"][3]["position"] = ["320", 120.0]
    refused(tmp_path, d, "nodes[3].position[0]", "number")


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
@pytest.mark.parametrize("dotted", ["uav.battery", "uav.altitude", "uav.step", "channel.noise_dbm"])
def test_non_finite_numbers_are_refused(tmp_path, dotted, value):
    refused(tmp_path, broken(dotted, value), dotted, "finite")


@pytest.mark.parametrize(
    "dotted",
    ["city", "uav", "channel", "nodes", "uav.start", "uav.end", "uav.altitude", "uav.step", "uav.battery",
     "uav.samples_per_step", "channel.tx_power_dbm", "channel.noise_dbm", "channel.los", "channel.nlos",
     "channel.los.alpha", "channel.nlos.beta_db", "channel.los.sigma_db"],
)
def test_missing_required_key(tmp_path, dotted):
    d = paper_dict()
    delin(d, dotted)
    refused(tmp_path, d, dotted, "missing key")


def test_missing_node_position_and_optional_defaults(tmp_path):
    d = paper_dict()
    del d["nodes"][2]["position"]
    refused(tmp_path, d, "nodes[2].position", "missing key")
    d = paper_dict()
    del d["channel"]["node_height"]
    for n in d["nodes"][2:]:
        n.pop("known", None)
    s = accepted(tmp_path, d)
    assert s.node_height == 0.0 and s.known.tolist() == [True, True, False, False, False, False]


# ------------------------------------------------------------------------------------------- city


@pytest.mark.parametrize(
    "city, got",
    [
        ({}, "none"),
        ({"builtin": "eurecom-urban-600x800", "file": "city.json"}, "'file', 'builtin'"),
        ({"builtin": "eurecom-urban-600x800", "generator": {}}, "'builtin', 'generator'"),
        ({"file": "city.json", "generator": {"seed": 1}}, "'file', 'generator'"),
        ({"file": "c.json", "builtin": "eurecom-urban-600x800", "generator": {}}, "'file', 'builtin', 'generator'"),
    ],
)
def test_city_needs_exactly_one_source(tmp_path, city, got):
    refused(tmp_path, broken("city", city), "city", "exactly one of file, builtin or [city.generator]", got)


def test_unknown_builtin_city(tmp_path):
    refused(tmp_path, broken("city", {"builtin": "paris"}), "city.builtin", "'paris'", "eurecom-urban-600x800")


def test_missing_city_file(tmp_path):
    msg = refused(tmp_path, broken("city", {"file": "nowhere/city.json"}), "city.file", "not found")
    assert str(tmp_path.resolve() / "nowhere" / "city.json") in msg


@pytest.mark.parametrize(
    "content, reason",
    [
        ('{"name": "c", "size": [600, 800], "buildings": [', "not readable JSON"),
        ("", "not readable JSON"),
        (b"\xff\xfe\x00garbage", "not UTF-8 text"),
        ("[1, 2, 3]", "JSON object"),
        ('{"name": "c", "size": [600, 800]}', "missing key 'buildings'"),
        ('{"name": "c", "size": [600, -800], "buildings": []}', "size"),
        ('{"name": "c", "size": [600, 800], "buildings": [], "extra": 1}', "unknown key 'extra'"),
        ('{"name": "c", "size": [600, 800], "buildings": [{"x_min": 0, "y_min": 0, "x_max": 10, "y_max": 10}]}',
         "buildings[0]"),
        ('{"name": "c", "size": [600, 800], "buildings": [{"x_min": 10, "y_min": 0, "x_max": 0, "y_max": 10, '
         '"height": 5}]}', "buildings[0]"),
    ],
)
def test_corrupt_city_file(tmp_path, content, reason):
    city = tmp_path / "city.json"
    city.write_bytes(content if isinstance(content, bytes) else content.encode())
    msg = refused(tmp_path, broken("city", {"file": "city.json"}), "city.file", reason)
    assert str(city.resolve()) in msg


def test_city_file_that_is_a_directory(tmp_path):
    (tmp_path / "city.json").mkdir()
    refused(tmp_path, broken("city", {"file": "city.json"}), "city.file", "a directory")


# -------------------------------------------------------------------------------- city-dependent


def test_node_inside_a_building(tmp_path):
    city = builtin_city("eurecom-urban-600x800")
    b = city.boxes[0]
    centre = [float((b[X_MIN] + b[X_MAX]) / 2), float((b[Y_MIN] + b[Y_MAX]) / 2)]
    d = paper_dict()
    d["nodes"][2]["position"] = centre
    refused(tmp_path, d, "nodes[2].position", "inside a building")


def test_node_above_a_low_roof_is_not_inside(tmp_path):
    """A node higher than a roof is not in that building (z = node_height is part of the test)."""
    city = builtin_city("eurecom-urban-600x800")
    for b in city.boxes:
        xy = np.array([(b[X_MIN] + b[X_MAX]) / 2, (b[Y_MIN] + b[Y_MAX]) / 2])
        if not city.inside_building(xy, b[4] + 1.0)[0] and b[4] + 1.0 < 60.0:
            break
    d = paper_dict()
    d["nodes"][2]["position"] = [float(v) for v in xy]
    refused(tmp_path, d, "nodes[2].position", "inside a building")
    d["channel"]["node_height"] = float(b[4] + 1.0)
    accepted(tmp_path, d)


@pytest.mark.parametrize("pos", [[-1.0, 320.0], [60.0, -0.5], [600.5, 320.0], [60.0, 800.001], [1e6, 1e6]])
def test_node_outside_the_map(tmp_path, pos):
    d = paper_dict()
    d["nodes"][2]["position"] = pos
    refused(tmp_path, d, "nodes[2].position", "outside the map", "[0, 600] x [0, 800]")


@pytest.mark.parametrize(
    "key, value",
    [("start", [-50.0, 100.0]), ("start", [100.0, -100.0]), ("end", [300.0, 850.0]), ("end", [650.0, 400.0])],
)
def test_start_or_end_outside_the_map(tmp_path, key, value):
    # Each value keeps the lattice and the battery valid, so only the map check can refuse it.
    refused(tmp_path, broken(f"uav.{key}", value), f"uav.{key}", "outside the map")


@pytest.mark.parametrize("end", [[310.0, 400.0], [300.0, 425.0], [300.5, 400.0]])
def test_end_not_on_the_start_lattice(tmp_path, end):
    refused(tmp_path, broken("uav.end", end), "uav.end", "whole numbers")


def test_end_on_lattice_with_another_step(tmp_path):
    d = broken("uav.step", 25.0)
    d["uav"]["end"] = [325.0, 400.0]  # (225, 300) / 25 = (9, 12)
    d["uav"]["battery"] = 21.0
    assert accepted(tmp_path, d).uav.end == [325.0, 400.0]
    d["uav"]["step"] = 30.0
    refused(tmp_path, d, "uav.end", "whole numbers")


def test_tiny_step_does_not_crash(tmp_path):
    refused(tmp_path, broken("uav.step", 5e-324), "uav.step", "greater than or equal to 0.01", "(got 5e-324)")


@pytest.mark.parametrize("battery", [20.3, 20.25, 19.9, 0.1, 10.000001])
def test_battery_not_a_multiple_of_half(tmp_path, battery):
    refused(tmp_path, broken("uav.battery", battery), "uav.battery", "positive multiple of 0.5", f"(got {battery})")


@pytest.mark.parametrize("battery", [0.0, -0.5, -20.0, 0])
def test_battery_not_positive(tmp_path, battery):
    refused(tmp_path, broken("uav.battery", battery), "uav.battery", "positive multiple of 0.5")


@pytest.mark.parametrize("battery", [9.5, 9.0, 0.5])
def test_battery_below_the_shortest_path(tmp_path, battery):
    d = broken("uav.battery", battery)
    refused(tmp_path, d, "uav.battery", "below the shortest path", f"{SHORTEST_PATH} moves")


def test_huge_battery_is_refused_not_overflowed(tmp_path):
    refused(tmp_path, broken("uav.battery", 1e308), "uav.battery", "less than or equal to 10000", "(got 1e+308)")


@pytest.mark.parametrize("altitude", [40.939, 40.0, 20.0, 5.0])
def test_altitude_not_above_the_tallest_building(tmp_path, altitude):
    refused(tmp_path, broken("uav.altitude", altitude), "uav.altitude", "not above the tallest building", "40.939")


@pytest.mark.parametrize("altitude", [0.0, -60.0])
def test_altitude_not_positive(tmp_path, altitude):
    refused(tmp_path, broken("uav.altitude", altitude), "uav.altitude")


def test_altitude_just_above_the_tallest_building_is_accepted(tmp_path):
    assert accepted(tmp_path, broken("uav.altitude", 40.94)).uav.altitude == 40.94


@pytest.mark.parametrize("h", [60.0, 60, 75.5])
def test_node_height_not_below_the_altitude(tmp_path, h):
    refused(tmp_path, broken("channel.node_height", h), "channel.node_height", "below the UAV altitude")


def test_negative_node_height(tmp_path):
    refused(tmp_path, broken("channel.node_height", -1.0), "channel.node_height")


def test_no_anchor(tmp_path):
    d = paper_dict()
    for n in d["nodes"]:
        n["known"] = False
    msg = refused(tmp_path, d, "nodes", "anchor", "known = true")
    assert len(msg) < 200, "the message must not quote the whole node list"


def test_zero_nodes(tmp_path):
    d = paper_dict()
    d["nodes"] = []
    refused(tmp_path, d, "nodes", "at least 1")
    del d["nodes"]
    refused(tmp_path, d, "nodes", "missing key")


@pytest.mark.parametrize("sps", [0, -1, -10])
def test_samples_per_step_below_one(tmp_path, sps):
    refused(tmp_path, broken("uav.samples_per_step", sps), "uav.samples_per_step", f"(got {sps})")


@pytest.mark.parametrize("step", [0.0, -50.0, 0])
def test_step_not_positive(tmp_path, step):
    refused(tmp_path, broken("uav.step", step), "uav.step", "greater than or equal to 0.01")


@pytest.mark.parametrize("seg", ["los", "nlos"])
@pytest.mark.parametrize("field, value", [("sigma_db", 0.0), ("sigma_db", -1.4), ("alpha", 0.0), ("alpha", -2.0)])
def test_channel_segment_values(tmp_path, seg, field, value):
    refused(tmp_path, broken(f"channel.{seg}.{field}", value), f"channel.{seg}.{field}", "greater than 0")


def test_safety_penalty(tmp_path):
    refused(tmp_path, broken("safety", {"penalty": 0.0}), "safety.penalty", "greater than 0")
    refused(tmp_path, broken("safety", {"lambda": 1.0}), "safety.lambda", "unknown key")
    assert accepted(tmp_path, broken("safety", {"penalty": 2.5})).penalty == 2.5
    assert load_scenario("paper").penalty > 0


# --------------------------------------------------------------------------- files and TOML syntax


@pytest.mark.parametrize(
    "text",
    [
        "[uav\nstart = [1.0, 2.0]\n",
        "[uav]\nstart = = [1.0, 2.0]\n",
        "[uav]\nstep = 50.0\nstep = 25.0\n",
        'title = "unterminated\n',
        "\x00",
    ],
)
def test_invalid_toml(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert_one_clean_line(msg)
    assert msg.startswith(f"{path}: not valid TOML (")
    assert "line" in msg


def test_invalid_toml_from_text():
    with pytest.raises(ScenarioError, match=r"^here: not valid TOML \(.*line 1"):
        scenario_from_text("a = = 1", origin="here")


def test_empty_scenario_file(tmp_path):
    path = tmp_path / "empty.toml"
    path.write_text("")
    with pytest.raises(ScenarioError, match=rf"^{path}: city: missing key$"):
        load_scenario(path)


def test_scenario_file_that_does_not_exist(tmp_path):
    for missing in (tmp_path / "nope.toml", tmp_path / "dir" / "nope.toml", "nope-not-builtin"):
        with pytest.raises(ScenarioError) as info:
            load_scenario(missing)
        msg = str(info.value)
        assert_one_clean_line(msg)
        assert msg.startswith(f"{missing}: scenario file not found")
        assert "paper" in msg  # names the builtin scenarios
    assert not (tmp_path / "dir").exists()


def test_scenario_path_that_is_a_directory_or_not_utf8(tmp_path):
    (tmp_path / "d.toml").mkdir()
    with pytest.raises(ScenarioError, match=r"unreadable scenario file \(a directory\)") as info:
        load_scenario(tmp_path / "d.toml")
    assert_one_clean_line(str(info.value))
    (tmp_path / "latin.toml").write_bytes(b"# caf\xe9\n")
    with pytest.raises(ScenarioError, match=r"unreadable scenario file \(not UTF-8 text: byte 5\)") as info:
        load_scenario(tmp_path / "latin.toml")
    assert_one_clean_line(str(info.value))


# -------------------------------------------------------------------------------- the generator


def _generated_dict() -> dict:
    return tomllib.loads((DATA / "generated.toml").read_text())


def test_generator_scenario_loads():
    s = load_scenario(DATA / "generated.toml")
    assert s.city.size == (300.0, 300.0)
    assert len(s.city.boxes) > 0
    h = s.city.boxes[:, 4]
    assert 5.0 <= h.min() and h.max() <= 40.0
    assert s.city.max_height < s.uav.altitude
    assert not s.city.inside_building(s.nodes_xy).any()
    # Buildings stay inside the map and off the first streets (x < 20 or y < 20 is street).
    b = s.city.boxes
    assert (b[:, X_MIN] >= 20.0).all() and (b[:, Y_MIN] >= 20.0).all()
    assert (b[:, X_MAX] <= 300.0).all() and (b[:, Y_MAX] <= 300.0).all()


def test_generator_is_reproducible_by_seed(tmp_path):
    a = load_scenario(DATA / "generated.toml")
    b = load_scenario(DATA / "generated.toml")
    np.testing.assert_array_equal(a.city.boxes, b.city.boxes)
    d = _generated_dict()
    d["city"]["generator"]["seed"] = 8
    c = accepted(tmp_path, d)
    assert a.city.boxes.shape == c.city.boxes.shape
    np.testing.assert_array_equal(a.city.boxes[:, :4], c.city.boxes[:, :4])  # same grid
    assert not np.array_equal(a.city.boxes[:, 4], c.city.boxes[:, 4])  # other heights


def test_generator_defaults_give_the_paper_size(tmp_path):
    d = _generated_dict()
    d["city"] = {"generator": {}}
    d["nodes"] = [{"position": [10.0, 10.0], "known": True}]
    s = accepted(tmp_path, d)
    assert s.city.size == (600.0, 800.0)


@pytest.mark.parametrize(
    "field, value, key, reason",
    [
        ("size", [-300.0, 300.0], "city.generator.size[0]", "greater than or equal to 0.01"),
        ("size", [300.0, 0.0], "city.generator.size[1]", "greater than or equal to 0.01"),
        ("size", [300.0], "city.generator.size", "at least 2"),
        ("block", [80.0, -1.0], "city.generator.block[1]", "greater than or equal to 0.01"),
        ("street", -20.0, "city.generator.street", "greater than or equal to 0"),
        ("lots", [0, 2], "city.generator.lots[0]", "greater than or equal to 1"),
        ("lots", [2.0, 2], "city.generator.lots[0]", "integer"),
        ("height_scale", 0.0, "city.generator.height_scale", "greater than 0"),
        ("height_range", [40.0, 5.0], "city.generator.height_range", "low <= high"),
        ("height_range", [-5.0, 40.0], "city.generator.height_range[0]", "greater than 0"),
        ("fill", 1.5, "city.generator.fill", "less than or equal to 1"),
        ("fill", -0.1, "city.generator.fill", "greater than or equal to 0"),
        ("seed", -1, "city.generator.seed", "greater than or equal to 0"),
        ("seed", 1.5, "city.generator.seed", "integer"),
        ("seed", "0", "city.generator.seed", "integer"),
        ("streets", 20.0, "city.generator.streets", "unknown key"),
    ],
)
def test_generator_bad_values(tmp_path, field, value, key, reason):
    d = _generated_dict()
    d["city"]["generator"][field] = value
    refused(tmp_path, d, key, reason)


def test_node_on_a_wall_shared_by_touching_generated_buildings(tmp_path):
    """The city is the union of its boxes: a wall between two touching lots is inside the solid."""
    s = load_scenario(DATA / "generated.toml")
    b = s.city.boxes
    # Two lots of the first block touch along x = 60 (lots split the block [20, 100] in two).
    assert ((b[:, X_MAX] == 60.0) & (b[:, Y_MIN] == 20.0)).any()
    assert ((b[:, X_MIN] == 60.0) & (b[:, Y_MIN] == 20.0)).any()
    for pos in ([60.0, 40.0], [60.0, 70.0], [40.0, 70.0]):  # shared wall, 4-lot corner, shared wall
        assert not s.city.inside_building(np.array(pos))[0]  # no single box holds it...
        d = _generated_dict()
        d["nodes"][1]["position"] = pos
        refused(tmp_path, d, "nodes[1].position", "inside a building")  # ...but the union does
    # The outer walls and corners of the block are boundary: accepted.
    for pos in ([20.0, 40.0], [60.0, 20.0], [20.0, 20.0], [100.0, 120.0]):
        d = _generated_dict()
        d["nodes"][1]["position"] = pos
        accepted(tmp_path, d)


# --------------------------------------------------------------------- accepted edge cases


def test_round_trip_scenario_loads(tmp_path):
    d = broken("uav.end", [100.0, 100.0])
    d["uav"]["battery"] = 5.0
    s = accepted(tmp_path, d)
    assert s.uav.start == s.uav.end == [100.0, 100.0]
    d["uav"]["battery"] = 0.5  # the smallest battery: one hover
    assert accepted(tmp_path, d).uav.battery == 0.5


def test_integers_where_floats_are_expected(tmp_path):
    d = paper_dict()
    d["uav"].update(start=[100, 100], end=[300, 400], altitude=60, step=50, battery=20)
    d["channel"].update(tx_power_dbm=20, noise_dbm=-80, node_height=0)
    d["channel"]["los"].update(alpha=2, beta_db=-30)
    d["nodes"][0]["position"] = [200, 80]
    text = dump_toml(d)
    assert "altitude = 60\n" in text and "start = [100, 100]" in text
    s = accepted(tmp_path, d)
    u = s.uav
    for v in (*u.start, *u.end, u.altitude, u.step, u.battery, s.spec.channel.tx_power_dbm,
              s.spec.channel.los.alpha, s.node_height, *s.spec.nodes[0].position):
        assert type(v) is float, (v, type(v))
    assert u.altitude == 60.0 and u.battery == 20.0
    assert s.nodes_xy.dtype == float


@pytest.mark.parametrize("pos", [[600.0, 400.0], [600.0, 0.0], [0.0, 400.0], [300.0, 0.0]])
def test_node_exactly_on_the_map_border(tmp_path, pos):
    city = builtin_city("eurecom-urban-600x800")
    assert not city.inside_building(np.array(pos))[0], "choose a border point off the buildings"
    d = paper_dict()
    d["nodes"][2]["position"] = pos
    assert accepted(tmp_path, d).spec.nodes[2].position == pos


def test_start_and_end_on_the_map_border(tmp_path):
    d = paper_dict()
    d["uav"].update(start=[0.0, 0.0], end=[600.0, 800.0], battery=28.0)  # 12 + 16 moves exactly
    s = accepted(tmp_path, d)
    assert s.uav.end == [600.0, 800.0]
    d["uav"]["battery"] = 27.5
    refused(tmp_path, d, "uav.battery", "below the shortest path", "28 moves")


def test_battery_exactly_the_shortest_path(tmp_path):
    assert accepted(tmp_path, broken("uav.battery", float(SHORTEST_PATH))).uav.battery == SHORTEST_PATH
    assert accepted(tmp_path, broken("uav.battery", SHORTEST_PATH + 0.5)).uav.battery == SHORTEST_PATH + 0.5


def test_node_on_a_building_wall_is_accepted(tmp_path):
    city = builtin_city("eurecom-urban-600x800")
    p = free_point_on_wall(city)
    d = paper_dict()
    d["nodes"][2]["position"] = p
    assert accepted(tmp_path, d).spec.nodes[2].position == p
    # A hair inside the wall is interior.
    d["nodes"][2]["position"] = [p[0] + 1e-6, p[1]]
    refused(tmp_path, d, "nodes[2].position", "inside a building")


def test_node_on_a_wall_and_corner_of_a_small_city(tmp_path):
    (tmp_path / "city.json").write_text(json.dumps({
        "name": "one-block", "size": [200.0, 200.0],
        "buildings": [{"x_min": 50.0, "y_min": 50.0, "x_max": 150.0, "y_max": 150.0, "height": 20.0}],
    }))
    d = paper_dict()
    d["city"] = {"file": "city.json"}
    d["uav"].update(start=[0.0, 0.0], end=[200.0, 200.0], step=50.0, battery=8.0, altitude=30.0)
    d["nodes"] = [{"position": p, "known": i == 0}
                  for i, p in enumerate([[50.0, 100.0], [150.0, 150.0], [100.0, 50.0], [0.0, 200.0]])]
    s = accepted(tmp_path, d)
    assert s.city.max_height == 20.0 and len(s.spec.nodes) == 4
    d["nodes"][1]["position"] = [149.999, 149.999]
    refused(tmp_path, d, "nodes[1].position", "inside a building")
    d["nodes"][1]["position"] = [100.0, 100.0]
    d["channel"]["node_height"] = 20.0  # on the roof: not in the interior
    accepted(tmp_path, d)


def test_optional_node_name(tmp_path):
    d = paper_dict()
    d["nodes"][0]["name"] = "u1"
    assert accepted(tmp_path, d).spec.nodes[0].name == "u1"
    d["nodes"][0]["name"] = 1
    refused(tmp_path, d, "nodes[0].name", "string")


def test_scenario_is_immutable():
    s = load_scenario("paper")
    with pytest.raises(Exception):
        s.spec.uav.battery = 30.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        s.city.boxes[0, 0] = 1.0


def test_paper_dict_round_trips_through_the_test_writer(tmp_path):
    """Guard for the helpers above: the written copy of paper.toml is the same scenario."""
    d = paper_dict()
    assert tomllib.loads(dump_toml(d)) == d
    _same_scenario(accepted(tmp_path, copy.deepcopy(d)), load_scenario("paper"))


def test_a_refused_value_is_echoed_whole_up_to_80_characters_then_cut():
    """scenario_spec: "(got ...)" shows the value's repr when it is at most 80 characters long, else its
    first 77 characters and "..." (a refusal stays one short line)."""
    def got(value):
        with pytest.raises(ScenarioError) as info:
            scenario_from_dict(broken("uav.altitude", value), origin="s.toml")
        return str(info.value)

    assert got("x" * 78).endswith(f"(got '{'x' * 78}')")  # repr: 80 characters
    assert got("x" * 79).endswith(f"(got '{'x' * 76}...)")  # repr: 81 -> 77 + "..."
