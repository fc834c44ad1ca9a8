"""The builtin hard scenarios of issue 8 hold the property each was built for, checked from first principles."""

import numpy as np
import pytest

from skyharvest.geometry import los_reference
from skyharvest.scenario import BUILTIN_SCENARIOS, load_scenario

HARD = ("one-anchor-nlos", "wide-tall-anchor", "round-trip", "long-mission")


def wall_distance(xy, boxes):
    """Euclidean distance from a ground point to each box footprint (0 inside)."""
    dx = np.maximum(np.maximum(boxes[:, 0] - xy[0], xy[0] - boxes[:, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 1] - xy[1], xy[1] - boxes[:, 3]), 0.0)
    return np.hypot(dx, dy)


@pytest.mark.parametrize("name", HARD)
def test_hard_scenarios_are_builtin_and_load(name):
    assert name in BUILTIN_SCENARIOS
    sc = load_scenario(name)
    assert sc.known.any() and (~sc.known).any()


def test_one_anchor_nlos_sees_the_uav_only_in_nlos():
    sc = load_scenario("one-anchor-nlos")
    assert sc.known.sum() == 1 and len(sc.nodes_xy) == 4
    assert sc.city.size == (400.0, 400.0) and sc.uav.step == 40.0 and sc.node_height == 1.5
    world = sc.world()
    anchor = np.append(sc.nodes_xy[sc.known][0], sc.node_height)
    uav = np.column_stack([world.points_xy, np.full(len(world.points_xy), sc.uav.altitude)])
    # The numpy slab oracle, not the grid walk the world uses: every measurement point is blocked.
    assert not los_reference(sc.city.boxes, uav, anchor[None, :]).any()
    assert not world.los[:, sc.known].any()
    # ... while the unknown nodes do see the UAV in LoS somewhere (their LoS curve is learnable).
    assert world.los[:, ~sc.known].any(axis=0).all()
    d = wall_distance(anchor[:2], sc.city.boxes)
    assert d.min() == pytest.approx(1.5) and sc.city.boxes[np.argmin(d), 4] == sc.city.max_height


def test_wide_tall_anchor_stands_beside_the_tallest_building():
    sc = load_scenario("wide-tall-anchor")
    assert sc.city.size == (900.0, 700.0) and len(sc.nodes_xy) == 9
    assert (sc.uav.altitude, sc.uav.step, sc.node_height) == (80.0, 45.0, 2.0)
    tallest = sc.city.boxes[np.argmax(sc.city.boxes[:, 4])]
    d = [wall_distance(xy, tallest[None, :])[0] for xy in sc.nodes_xy[sc.known]]
    assert min(d) == pytest.approx(1.5)


def test_round_trip_and_long_mission():
    rt = load_scenario("round-trip")
    assert rt.uav.start == rt.uav.end and "generator" in rt.spec.city.model_dump(exclude_none=True)
    lm = load_scenario("long-mission")
    assert lm.spec.city.builtin == "eurecom-urban-600x800"
    assert lm.uav.battery == 30.0 and len(lm.nodes_xy) == 8 and lm.known.sum() == 3
    paper = load_scenario("paper")
    np.testing.assert_array_equal(lm.nodes_xy[:6], paper.nodes_xy)  # the paper's nodes, plus two
