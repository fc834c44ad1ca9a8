"""`skyharvest scenarios`: every written scenario is valid and inside the documented distribution.

The ranges below are docs/suite.md's table, typed in again on purpose: they are checked against the written
files (TOML, city JSON), never against the generator's own constants, so a wrong constant is caught too.
"""

import json
import math
import shutil
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from skyharvest.city import builtin_city
from skyharvest.cli import main

N, SEED = 40, 7


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "skyharvest.cli", *args], capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def suite_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite") / "s"
    assert main(["scenarios", "--n", str(N), "--seed", str(SEED), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def manifest(suite_dir):
    return json.loads((suite_dir / "suite.json").read_text())


@pytest.fixture(scope="module")
def written(suite_dir, manifest):
    """Each scenario as the files say: (manifest entry, TOML dict, city boxes (n, 5), city size)."""
    out = []
    for e in manifest["scenarios"]:
        raw = tomllib.loads((suite_dir / e["file"]).read_text())
        if "file" in raw["city"]:
            city = json.loads((suite_dir / raw["city"]["file"]).read_text())
            keys = ("x_min", "y_min", "x_max", "y_max", "height")
            boxes = np.array([[b[k] for k in keys] for b in city["buildings"]])
            size = tuple(city["size"])
        else:
            c = builtin_city(raw["city"]["builtin"])
            boxes, size = np.asarray(c.boxes), c.size
        out.append((e, raw, boxes, size))
    return out


def footprint_distance(xy, boxes):
    dx = np.maximum(np.maximum(boxes[:, 0] - xy[0], xy[0] - boxes[:, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 1] - xy[1], xy[1] - boxes[:, 3]), 0.0)
    return np.hypot(dx, dy)


def lattice_positions(start, step, size):
    """Brute force: every start + step (i, j) inside the map."""
    n = 0
    for i in range(-50, 51):
        for j in range(-50, 51):
            x, y = start[0] + step * i, start[1] + step * j
            n += (0 <= x <= size[0]) and (0 <= y <= size[1])
    return n


def on_grid(v, unit):
    return abs(v / unit - round(v / unit)) < 1e-9


def test_every_scenario_loads_and_builds_a_world(suite_dir, manifest):
    from skyharvest.scenario import load_scenario

    assert manifest["n"] == N and manifest["seed"] == SEED and len(manifest["scenarios"]) == N
    for e in manifest["scenarios"]:
        sc = load_scenario(suite_dir / e["file"])  # the docs/model.md section 2 validator on the written file
        world = sc.world()
        assert world.lattice.n == e["params"]["lattice_positions"] <= 300
        assert np.isfinite(world.step_data).all() and world.step_data.max() > 0


def test_relative_city_paths_survive_moving_the_suite(suite_dir, tmp_path, manifest):
    from skyharvest.scenario import load_scenario

    moved = tmp_path / "elsewhere"
    shutil.copytree(suite_dir, moved)
    generated = [e for e in manifest["scenarios"] if e["city_file"]]
    assert generated
    for e in generated[:3]:
        raw = tomllib.loads((moved / e["file"]).read_text())
        assert raw["city"]["file"] == e["city_file"] and "/" not in e["city_file"]
        assert load_scenario(moved / e["file"]).city.size[0] >= 300


def test_parameters_stay_inside_the_documented_ranges(written):
    for e, raw, boxes, size in written:
        u, ch, nodes = raw["uav"], raw["channel"], raw["nodes"]
        where = e["file"]
        if "builtin" in raw["city"]:
            assert raw["city"]["builtin"] == "eurecom-urban-600x800", where
        else:
            assert all(300 <= s <= 1000 and on_grid(s, 10) for s in size), where
            assert boxes[:, 4].min() >= 5.0 - 1e-9, where
        assert 40 <= u["altitude"] <= 100 and u["altitude"] >= boxes[:, 4].max() + 5 - 1e-9, where
        assert 30 <= u["step"] <= 60 and on_grid(u["step"], 5), where
        assert 4 <= u["samples_per_step"] <= 10, where
        assert lattice_positions(u["start"], u["step"], size) <= 300, where
        moves = [(e_ - s_) / u["step"] for s_, e_ in zip(u["start"], u["end"])]
        assert all(on_grid(m, 1) for m in moves), where  # the end is on the start's lattice
        assert all(0 <= p[i] <= size[i] for p in (u["start"], u["end"]) for i in (0, 1)), where
        shortest = sum(abs(round(m)) for m in moves)
        assert 12 <= u["battery"] <= 40 and on_grid(u["battery"], 0.5), where
        assert u["battery"] >= shortest + 4, where  # a margin: the mission has choices
        assert 3 <= len(nodes) <= 12, where
        anchors = sum(n["known"] for n in nodes)
        assert 1 <= anchors <= 3 and anchors < len(nodes), where
        assert 0 <= ch["node_height"] <= 2, where
        for n in nodes:
            x, y = n["position"]
            assert 0 <= x <= size[0] and 0 <= y <= size[1], where
            inside = (boxes[:, 0] < x) & (x < boxes[:, 2]) & (boxes[:, 1] < y) & (y < boxes[:, 3])
            assert not inside.any(), (where, n)
        los, nlos = ch["los"], ch["nlos"]
        assert 2.0 <= los["alpha"] <= 2.5 and 2.5 <= nlos["alpha"] <= 4.0, where
        assert -40 <= nlos["beta_db"] <= los["beta_db"] <= -30, where
        assert 1.0 <= los["sigma_db"] <= nlos["sigma_db"] <= 4.0, where
        assert (ch["tx_power_dbm"], ch["noise_dbm"]) == (20.0, -80.0), where


def test_tags_match_the_files(written):
    for e, raw, boxes, size in written:
        u, nodes, tags = raw["uav"], raw["nodes"], set(e["tags"])
        assert ("round-trip" in tags) == (u["start"] == u["end"]), e["file"]
        assert ("one-anchor" in tags) == (sum(n["known"] for n in nodes) == 1), e["file"]
        assert ("eurecom" in tags) == ("builtin" in raw["city"]) == ("generated" not in tags), e["file"]
        assert ("long-mission" in tags) == (u["battery"] >= 30), e["file"]
        assert ("many-nodes" in tags) == (len(nodes) >= 9), e["file"]
        assert ("large-city" in tags) == (max(size) >= 800), e["file"]
        assert ("anchor-beside-tall-building" in tags) == any(n.get("name") == "beside-tall-building" for n in nodes)


def test_anchor_beside_a_tall_building_is_1_to_3_m_from_a_tallest_wall(written):
    tagged = [w for w in written if "anchor-beside-tall-building" in w[0]["tags"]]
    assert len(tagged) >= 5
    for e, raw, boxes, size in tagged:
        (k,) = [i for i, n in enumerate(raw["nodes"]) if n.get("name") == "beside-tall-building"]
        assert e["params"]["beside_anchor"]["node"] == k and raw["nodes"][k]["known"]
        tallest = boxes[np.argsort(-boxes[:, 4], kind="stable")[:5]]
        d = footprint_distance(raw["nodes"][k]["position"], tallest)
        assert 1.0 - 1e-9 <= d.min() <= 3.0 + 1e-9, (e["file"], d.min())


def test_the_suite_is_diverse(written):
    tags = [set(w[0]["tags"]) for w in written]
    for t in ("eurecom", "generated", "round-trip", "one-anchor", "long-mission", "many-nodes", "large-city"):
        assert 0 < sum(t in s for s in tags) < N, t
    sizes = {w[3] for w in written}
    assert any(a != b for a, b in sizes)  # not necessarily square
    assert len({w[1]["uav"]["step"] for w in written}) >= 4
    assert len({len(w[1]["nodes"]) for w in written}) >= 6
    assert len({w[1]["uav"]["samples_per_step"] for w in written}) >= 5
    altitudes = [w[1]["uav"]["altitude"] for w in written]
    assert max(altitudes) - min(altitudes) >= 30


def test_same_seed_same_bytes_and_n_is_a_prefix(suite_dir, manifest, tmp_path):
    again, prefix, other = tmp_path / "again", tmp_path / "prefix", tmp_path / "other"
    assert main(["scenarios", "--n", str(N), "--seed", str(SEED), "--out", str(again)]) == 0
    assert main(["scenarios", "--n", "10", "--seed", str(SEED), "--out", str(prefix)]) == 0
    assert main(["scenarios", "--n", "3", "--seed", str(SEED + 1), "--out", str(other)]) == 0
    names = sorted(p.name for p in suite_dir.iterdir())
    assert names == sorted(p.name for p in again.iterdir())
    for name in names:
        assert (again / name).read_bytes() == (suite_dir / name).read_bytes(), name
    short = json.loads((prefix / "suite.json").read_text())
    assert short["scenarios"] == manifest["scenarios"][:10]
    for p in prefix.iterdir():
        if p.name != "suite.json":
            assert p.read_bytes() == (suite_dir / p.name).read_bytes(), p.name
    body = lambda p: p.read_text().split("\n", 2)[2]  # after the two comment lines
    assert body(other / "s8_000.toml") != body(suite_dir / "s7_000.toml")


@pytest.mark.parametrize("args,needle", [
    (["--n", "0"], "--n: must be a whole number >= 1"),
    (["--n", "-3"], "--n: must be a whole number >= 1"),
    (["--n", "ten"], "--n: must be a whole number >= 1"),
    (["--n", "2.5"], "--n: must be a whole number >= 1"),
    (["--seed", "-1"], "--seed: must be a whole number >= 0"),
])
def test_bad_arguments_one_line_exit_2_nothing_written(args, needle, tmp_path, capsys):
    out = tmp_path / "suite"
    assert main(["scenarios", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and err.startswith("skyharvest: error: ")
    assert not out.exists()


def test_existing_files_are_refused_unless_force(tmp_path, capsys):
    out = tmp_path / "suite"
    assert main(["scenarios", "--n", "3", "--seed", "1", "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    # A larger suite over a smaller one: refused as a whole, so s003/s004 are not written either.
    r = run_cli("scenarios", "--n", "5", "--seed", "1", "--out", str(out))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "already exist" in r.stderr and "--force" in r.stderr and r.stdout == ""
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.name != "notes.txt"}
    assert after == before
    # Another seed has new scenario names, but suite.json is taken: refused, and none of them written.
    assert main(["scenarios", "--n", "3", "--seed", "2", "--out", str(out)]) == 2
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != "notes.txt"} == before
    assert main(["scenarios", "--n", "5", "--seed", "2", "--out", str(out), "--force"]) == 0
    assert json.loads((out / "suite.json").read_text())["seed"] == 2
    assert (out / "notes.txt").read_text() == "mine"  # --force replaces the suite's files only
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "taken"
    f.write_text("x")
    assert main(["scenarios", "--n", "2", "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a directory" in err and f.read_text() == "x"


def test_stream_of_scenario_i_does_not_depend_on_n():
    from skyharvest.experiments.suite import draw_scenario, generate_suite

    assert generate_suite(4, 3)[3].toml == draw_scenario(3, 3).toml
    assert draw_scenario(3, 3).toml != draw_scenario(3, 2).toml
    assert not math.isnan(draw_scenario(3, 0).params["altitude"])


def test_drawn_blocks_and_nlos_gains_cover_exactly_their_documented_ranges():
    """Over 150 scenarios: each axis' block size takes every value of 40-120 m on the 5 m grid and no other, the
    same set on both axes (docs/suite.md: "block 40-120 m per axis"), and β_NLoS stays within -40.0 dB to β_LoS."""
    # catches: suite.py `"block": [_grid(rng, 8, 24, 5.0), _grid(rng, 8, 24, 5.0)]` -> the y axis' 24 -> 25;
    # `beta_nlos = _grid(rng, -400, ...)` -> -401 (-40.1 dB)
    from skyharvest.experiments.suite import draw_scenario

    drawn = [draw_scenario(11, i).params for i in range(150)]
    blocks = np.array([p["city"]["block"] for p in drawn if p["city"]["kind"] == "generated"])
    assert len(blocks) > 100
    for axis in (0, 1):
        assert set(blocks[:, axis].tolist()) == set(np.arange(40.0, 121.0, 5.0).tolist()), axis
    for p in drawn:
        los, nlos = p["channel"]["los"]["beta_db"], p["channel"]["nlos"]["beta_db"]
        assert -40.0 <= nlos <= los <= -30.0, p


def test_every_step_whose_lattice_fits_can_be_drawn(monkeypatch):
    """The step is drawn among all of 30-60 m whose lattice has at most 300 positions, the bound included: on a
    700 x 950 m city (brute-force counts: 300 positions at 50 m, 352 at 45 m) steps 50, 55 and 60 m all occur."""
    # catches: suite.py `_lattice_bound(city.size, c) <= MAX_LATTICE` -> `<` (a lattice of exactly 300 left out)
    from skyharvest.city import generate_city
    from skyharvest.experiments import suite

    spec = {"size": [700.0, 950.0], "seed": 1, "block": [80.0, 100.0], "street": 20.0, "lots": [2, 2],
            "height_scale": 15.0, "height_range": [5.0, 30.0], "fill": 0.9}

    def fixed_city(rng, altitude, name):
        city = generate_city(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()}, name=name)
        return city, {"kind": "generated", **spec}

    monkeypatch.setattr(suite, "_draw_city", fixed_city)
    monkeypatch.setitem(suite.DISTRIBUTION, "p_eurecom", 0.0)
    fits = {c for c in range(30, 61, 5) if lattice_positions((0.0, 0.0), c, (700.0, 950.0)) <= 300}
    assert fits == {50, 55, 60} and lattice_positions((0.0, 0.0), 50, (700.0, 950.0)) == 300
    assert {suite.draw_scenario(3, i).params["step"] for i in range(40)} == {50.0, 55.0, 60.0}
