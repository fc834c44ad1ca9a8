"""The safety controller as a property: every flight ends at v_F with battery 0, safe actions pass."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from skyharvest.safety import SafetyController
from skyharvest.scenario import scenario_from_dict
from skyharvest.world import COST_HALF

from conftest import tiny_scenario_dict

WORLDS = {
    "tiny": scenario_from_dict(tiny_scenario_dict(battery=5.5), "tiny").world(),
    "roundtrip": scenario_from_dict(tiny_scenario_dict(battery=3.0, start=(100, 100), end=(100, 100)), "rt").world(),
    "corner": scenario_from_dict(tiny_scenario_dict(battery=6.0, start=(0, 0), end=(150, 150)), "c").world(),
}


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(WORLDS)), actions=st.lists(st.integers(0, 4), min_size=0, max_size=30),
       tail=st.integers(0, 4))
def test_every_flight_ends_at_end_with_empty_battery(name, actions, tail):
    world = WORLDS[name]
    sc = SafetyController(world.lattice, world.battery_half, penalty=2.0)
    p, b, n = world.lattice.start_index, world.battery_half, 0
    while b > 0:
        a = actions[n] if n < len(actions) else tail
        was_safe = bool(sc.safe[p, b, a])
        a_exec, overridden = sc.shield(p, b, a)
        assert overridden == (not was_safe)
        if was_safe:
            assert a_exec == a  # a safe action is never overridden
        assert sc.safe[p, b, a_exec]  # the replacement is itself safe
        p = int(world.lattice.neighbor[p, a_exec])
        assert p >= 0
        b -= int(COST_HALF[a_exec])
        assert b >= 2 * world.lattice.dist_to_end[p]  # the end stays reachable
        n += 1
    assert b == 0 and p == world.lattice.end_index


def test_fallback_is_shortest_path_first_action():
    world = WORLDS["corner"]  # end at (150, 150)
    sc = SafetyController(world.lattice, world.battery_half)
    lat = world.lattice
    at = lambda x, y: lat.index((x, y))  # noqa: E731
    assert sc.fallback[at(0, 0)] == 1  # x differs: move right first
    assert sc.fallback[at(150, 0)] == 3  # x matches: up
    assert sc.fallback[at(150, 150)] == 0  # at v_F: hover
    assert sc.fallback[at(150, 100)] == 3


def test_safe_set_enumerated_by_hand():
    world = scenario_from_dict(tiny_scenario_dict(battery=7.0, start=(0, 0), end=(150, 150)), "c7").world()
    sc = SafetyController(world.lattice, world.battery_half)
    lat = world.lattice
    p = lat.index((0, 0))
    # 6 moves from (0,0) to (150,150): with 12 half units only moves toward the end are safe.
    assert list(np.flatnonzero(sc.safe[p, 12])) == [1, 3]
    # one half unit to spare: hovering becomes safe too, never moving away.
    assert list(np.flatnonzero(sc.safe[p, 13])) == [0, 1, 3]
    # two to spare: off-map moves still refused.
    assert list(np.flatnonzero(sc.safe[p, 14])) == [0, 1, 3]
    q = lat.index((50, 50))  # 4 moves from the end
    assert list(np.flatnonzero(sc.safe[q, 8])) == [1, 3]
    assert list(np.flatnonzero(sc.safe[q, 10])) == [0, 1, 3]
    assert list(np.flatnonzero(sc.safe[q, 12])) == [0, 1, 2, 3, 4]
