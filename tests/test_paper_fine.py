"""The peer-scale builtin `paper-fine` and the scale-benchmark scenarios: their sizes worked by hand, nodes outside
the buildings and within reach, and the DP optimum on a cropped copy against brute force by the reference."""

import copy
import functools
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

import reference as ref
from skyharvest.planner import optimal_plan
from skyharvest.scenario import BUILTIN_SCENARIOS, load_scenario, scenario_from_dict
from skyharvest.world import Lattice

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "scenarios"
PAPER_NODES = [(200.0, 80.0), (460.0, 200.0), (60.0, 320.0), (320.0, 120.0), (195.0, 250.0), (450.0, 450.0)]


def packaged_raw():
    return tomllib.loads((resources.files("skyharvest") / "data" / "scenarios" / "paper-fine.toml").read_text())


def lattice_of(s):
    return Lattice(tuple(s.uav.start), tuple(s.uav.end), s.uav.step, tuple(s.city.size))


def strictly_inside_a_footprint(xy, boxes):
    x, y = xy
    return bool(((boxes[:, 0] < x) & (x < boxes[:, 2]) & (boxes[:, 1] < y) & (y < boxes[:, 3])).any())


def reach_gap(s, xy):
    """Metres from a node to the nearest lattice point some flight start -> point -> end can visit on the battery."""
    u = s.uav
    gx, gy = np.meshgrid(np.arange(0.0, s.city.size[0] + 1e-9, u.step), np.arange(0.0, s.city.size[1] + 1e-9, u.step))
    pts = np.column_stack([gx.ravel(), gy.ravel()])  # every start below sits on this 0-based grid
    legs = np.abs(pts - u.start).sum(axis=1) + np.abs(pts - u.end).sum(axis=1)
    ok = legs <= u.battery * u.step + 1e-9
    return float(np.hypot(*(pts[ok] - xy).T).min())


@pytest.fixture(scope="module")
def fine():
    return load_scenario("paper-fine")


def test_paper_fine_is_builtin_and_its_packaged_file_loads(fine, tmp_path):
    assert "paper-fine" in BUILTIN_SCENARIOS
    f = tmp_path / "paper-fine.toml"
    f.write_text((resources.files("skyharvest") / "data" / "scenarios" / "paper-fine.toml").read_text())
    from_file = load_scenario(f)
    assert np.array_equal(from_file.nodes_xy, fine.nodes_xy) and np.array_equal(from_file.known, fine.known)
    assert fine.spec.city.builtin == "eurecom-urban-600x800" and len(fine.city.boxes) == 186


def test_paper_fine_sizes_by_hand(fine):
    u = fine.uav
    assert tuple(fine.city.size) == (600.0, 800.0) and u.step == 20.0
    assert (u.battery, u.samples_per_step, u.altitude) == (60.0, 4, 60.0)
    assert tuple(u.start) == (100.0, 100.0) and tuple(u.end) == (300.0, 400.0)
    lat = lattice_of(fine)
    # start 100 m = 5 steps from x = 0 and 500 m = 25 steps from x = 600: 5 + 25 + 1 = 31 columns;
    # 5 steps from y = 0 and 700 m = 35 steps from y = 800: 41 rows.
    assert lat.shape == (31, 41) and lat.n == 31 * 41 == 1271
    assert np.array_equal(lat.positions.min(axis=0), [0.0, 0.0]) and np.array_equal(lat.positions.max(axis=0), [600.0, 800.0])
    assert fine.nodes_xy.shape == (10, 2) and int(fine.known.sum()) == 3
    assert [tuple(p) for p in fine.nodes_xy[:6]] == PAPER_NODES and list(fine.known[:2]) == [True, True]
    # The end is 10 + 15 = 25 moves away: 25 of the 60 steps of battery go to the shortest path.
    assert abs(u.end[0] - u.start[0]) / u.step + abs(u.end[1] - u.start[1]) / u.step == 25


def test_paper_fine_nodes_outside_buildings_spread_and_within_reach(fine):
    boxes = fine.city.boxes
    for xy in fine.nodes_xy:
        assert not strictly_inside_a_footprint(xy, boxes), xy
        assert reach_gap(fine, xy) <= 15.0, xy
    lo, hi = fine.nodes_xy.min(axis=0), fine.nodes_xy.max(axis=0)
    assert hi[0] - lo[0] >= 400 and hi[1] - lo[1] >= 500  # spread over the 600 x 800 m map
    assert len({tuple(p) for p in fine.nodes_xy}) == 10


def test_dp_equals_brute_force_on_a_cropped_copy(monkeypatch):
    """Same city and channel, battery 6.5 and an end (1, 2) cells away: every action sequence is enumerable."""
    raw = copy.deepcopy(packaged_raw())
    raw["uav"].update(battery=6.5, start=[180.0, 240.0], end=[200.0, 280.0])
    s = scenario_from_dict(raw, "paper-fine cropped")
    plan = optimal_plan(s.world())

    seqs = []

    def go(xy, b, seq):  # every sequence the reference safety rule allows, depth first
        if b == 0:
            assert np.allclose(xy, s.uav.end)
            seqs.append(list(seq))
            return
        for a in range(5):
            if ref.safe(s, xy, b, a):
                seq.append(a)
                go(ref.move(s, xy, a), b - (1 if a == 0 else 2), seq)
                seq.pop()

    go(np.asarray(s.uav.start, float), 13, [])
    assert len(seqs) > 1000
    exact = ref.step_expected_data  # the reference's own step value, cached per (point, action): same numbers
    step = functools.lru_cache(maxsize=None)(lambda x, y, a: exact(s, (x, y), a))
    monkeypatch.setattr(ref, "step_expected_data", lambda sc, xy, a: step(float(xy[0]), float(xy[1]), int(a)))
    values = [ref.trajectory_value(s, q) for q in seqs]
    best = max(values)
    assert plan.expected_data == pytest.approx(best, rel=1e-9)
    assert ref.trajectory_value(s, plan.actions) == pytest.approx(best, rel=1e-9)
    assert max(values) - min(values) > 1.0  # the choice matters: a wrong table cannot tie by luck


@pytest.mark.parametrize("name,shape,battery,n_nodes,n_known", [
    ("peer-large", (51, 61), 80.0, 10, 3),
    ("paper-fine-6", (31, 41), 60.0, 6, 2),
    ("paper-fine-20", (31, 41), 60.0, 20, 4),
])
def test_benchmark_scenarios_load(name, shape, battery, n_nodes, n_known, fine):
    s = load_scenario(BENCH / f"{name}.toml")
    lat = lattice_of(s)
    assert lat.shape == shape and lat.n == shape[0] * shape[1]
    u = s.uav
    assert (u.battery, u.samples_per_step, u.step) == (battery, 4, 20.0)
    assert s.nodes_xy.shape == (n_nodes, 2) and int(s.known.sum()) == n_known
    assert abs(u.end[0] - u.start[0]) / u.step + abs(u.end[1] - u.start[1]) / u.step <= battery
    for xy in s.nodes_xy:
        assert not strictly_inside_a_footprint(xy, s.city.boxes), xy
        assert reach_gap(s, xy) <= 15.0, xy
    if name == "peer-large":
        assert tuple(s.city.size) == (1000.0, 1200.0) and lat.n == 3111  # 1000/20 + 1 = 51, 1200/20 + 1 = 61
    else:
        assert (tuple(u.start), tuple(u.end)) == ((100.0, 100.0), (300.0, 400.0))
        first = PAPER_NODES if n_nodes == 6 else [tuple(p) for p in fine.nodes_xy]
        assert [tuple(p) for p in s.nodes_xy[:len(first)]] == first
