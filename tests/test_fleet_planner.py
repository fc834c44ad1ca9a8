"""The fleet's yardstick (fleet_planner) against exhaustive search over the joint model rebuilt from scratch.

``RefFleet`` (test_fleet.py) applies docs/model.md section 15 directly from rates it computes in metres with
tests/reference.py; its optimum is a recursion over every joint safe action sequence. The exact DP, the best
responses, iterated best response and the upper bound are held to it on tiny 2- and 3-UAV fleets.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from skyharvest import fleet_planner
from skyharvest.fleet import Fleet
from skyharvest.scenario import load_scenario, scenario_from_dict
from test_fleet import CASES, CASES3, HOVER, NODES, RefFleet, fleet_raw, uav, write_box_city, xy_of

import reference as ref

TOL = 1e-9


@pytest.fixture(scope="module")
def box_city(tmp_path_factory) -> str:
    return write_box_city(tmp_path_factory.mktemp("fleet-planner"))


@pytest.fixture(scope="module")
def solved(box_city):
    """Per case: (scenario, fleet, reference, brute-force optimum)."""
    out = {}
    for name, uavs in {**CASES, **CASES3}.items():
        s = scenario_from_dict(fleet_raw(box_city, uavs), origin=name)
        rf = RefFleet(s)
        out[name] = (s, Fleet.from_scenario(s), rf, rf.optimum())
    return out


def clean(fleet, actions) -> bool:
    flight = fleet.fly(actions)
    return flight.conflicts == 0 and not any(any(o) for o in flight.overridden)


# ---- 7. the exact joint optimum ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CASES))
def test_joint_optimum_is_the_brute_force_optimum(solved, name):
    _, fleet, rf, best = solved[name]
    assert np.isfinite(best)
    value, actions = fleet_planner.joint_optimum(fleet)
    assert value == pytest.approx(best, abs=TOL)
    assert rf.fly(actions)[0] == pytest.approx(best, abs=TOL)  # the plan attains it, safely and separated
    assert clean(fleet, actions)
    plan = fleet_planner.best_plan(fleet)
    assert plan.exact and plan.best_expected_data == pytest.approx(best, abs=TOL)
    assert plan.upper_bound == plan.best_expected_data == fleet.fly(plan.actions).expected_data


def test_separation_binds_in_the_one_altitude_cases(solved):
    """Without the rule (the UAVs at two altitudes) the crossing and blocking fleets would collect more: the
    brute force above checks the rule, not only the slots."""
    for name in ("one-altitude-crossing", "one-altitude-blocking"):
        _, _, rf, best = solved[name]
        free = copy.copy(rf)
        free.alt = list(range(rf.n))
        assert free.optimum() > best + 0.1


def test_joint_optimum_refuses_what_it_cannot_solve(solved, box_city):
    with pytest.raises(ValueError, match="at most 2 UAVs"):
        fleet_planner.joint_optimum(solved["three"][1])
    nodes = copy.deepcopy(NODES)
    nodes[0]["data"] = 2.0
    capped = Fleet.from_scenario(scenario_from_dict(fleet_raw(box_city, CASES["two-altitudes"], nodes)))
    assert not fleet_planner.exact_fits(capped)
    with pytest.raises(ValueError, match="no finite node data"):
        fleet_planner.joint_optimum(capped)


# ---- 8. iterated best response ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CASES) + list(CASES3))
def test_iterated_best_response_reaches_the_optimum(solved, name):
    _, fleet, rf, best = solved[name]
    value, actions = fleet_planner.iterated_best_response(fleet)
    assert value == pytest.approx(best, abs=TOL)
    assert rf.fly(actions)[0] == pytest.approx(value, abs=TOL) and clean(fleet, actions)


# Fleets where iterated best response from the placement orders stops at a local optimum (a random search over
# 3 x 2 lattices: about 1.6 % of 1,436 feasible 2- and 3-UAV fleets): one at one altitude, one at two.
LOCAL = {
    "local-one-altitude": [uav((100, 0), (50, 50), 60, 2.5), uav((50, 0), (100, 0), 60, 2.5)],
    "local-two-altitudes": [uav((50, 0), (100, 50), 70, 2.5), uav((100, 50), (0, 0), 60, 4)],
}


@pytest.mark.parametrize("name", list(LOCAL))
def test_best_known_plan_is_feasible_and_certified(box_city, name):
    """Where best response is only a local optimum: its plan is still a safe, separated joint plan, below the
    optimum, and the upper bound is above the optimum, so the yardstick does not claim exactness; the exact
    DP (two UAVs) still finds the optimum."""
    s = scenario_from_dict(fleet_raw(box_city, LOCAL[name]))
    fleet, rf = Fleet.from_scenario(s), RefFleet(s)
    best = rf.optimum()
    value, actions = fleet_planner.iterated_best_response(fleet)
    assert value <= best + TOL and clean(fleet, actions)
    assert rf.fly(actions)[0] == pytest.approx(value, abs=TOL)
    heuristic = fleet_planner.best_plan(fleet, exact=False)
    assert heuristic.upper_bound >= best - TOL
    assert heuristic.exact == (heuristic.upper_bound - heuristic.best_expected_data <= TOL * max(1, value))
    if heuristic.exact:
        assert heuristic.best_expected_data == pytest.approx(best, abs=TOL)
    assert fleet_planner.best_plan(fleet).best_expected_data == pytest.approx(best, abs=TOL)


# Fleets at one altitude where a placement order leaves a UAV no flight clear of those placed before it, though
# the optimum exists (4.5 % of 512 random feasible fleets). Two UAVs: UAV 0 (battery 1) can only hover twice at
# (50, 0), on UAV 1's way from (0, 0) to (100, 0), so UAV 1 must wait a step; placed first, it flies straight
# through. Three UAVs: best_plan has no exact DP to fall back on.
BLOCKED = {
    "blocked-two": [uav((50, 0), (50, 0), 60, 1), uav((0, 0), (100, 0), 60, 2.5)],
    "blocked-three": [uav((0, 0), (50, 50), 60, 2.5), uav((50, 50), (0, 50), 60, 2), uav((50, 0), (100, 50), 60, 3)],
}


@pytest.mark.parametrize("name", list(BLOCKED))
def test_iterated_best_response_survives_a_blocked_order(box_city, name):
    s = scenario_from_dict(fleet_raw(box_city, BLOCKED[name]))
    fleet, rf = Fleet.from_scenario(s), RefFleet(s)
    best = rf.optimum()
    assert np.isfinite(best)
    plan = fleet_planner.best_plan(fleet, exact=False)
    assert plan.best_expected_data <= best + TOL and clean(fleet, plan.actions)
    assert plan.upper_bound >= best - TOL


# ---- 9. one UAV's best response -------------------------------------------------------------------------------
def others_of(rf, fleet, u, plans):
    """By hand from the others' flights: (T, K) their best rate to each node at step t, and (T + 1, cells)
    the cells they hold at u's altitude after step t - 1 while still flying (common ids: UAV 0's lattice)."""
    T = int(fleet.battery_half.max())
    best, held = np.zeros((T, rf.K)), np.zeros((T + 1, fleet.n_cells), dtype=bool)
    cell = fleet.worlds[0].lattice.index
    for v, seq in plans.items():
        if v == u:
            continue
        xy, b = rf.start()[v]
        same = rf.alt[v] == rf.alt[u]
        held[0, cell(xy)] |= same
        for t, a in enumerate(seq):
            best[t] = np.maximum(best[t], rf.rate(v, xy, a))
            xy, b = xy_of(ref.move(rf.sc[v], xy, a)), b - (1 if a == HOVER else 2)
            if same and b > 0:
                held[t + 1, cell(xy)] = True
    return best, held


def solo_best(rf, v):
    return max(rf.sequences(v), key=lambda seq: sum(rf.rate(v, *st).mean() for st in rf.steps(v, seq)))


@pytest.mark.parametrize("name", list(CASES) + list(CASES3))
def test_best_response_is_the_best_marginal_flight(solved, name):
    _, fleet, rf, _ = solved[name]
    checked = 0
    for u in range(fleet.n):
        plans = {v: solo_best(rf, v) for v in range(fleet.n) if v != u}
        others = [v for v in plans]
        base = rf.fly({**plans, u: []}, present=others)
        if base is None:  # the others' solo flights clash among themselves
            continue
        # brute force: marginal data = fleet data with u minus without u, over u's own safe sequences
        marginal = {}
        for seq in rf.sequences(u):
            r = rf.fly({**plans, u: seq})
            if r is not None:
                marginal[tuple(seq)] = r[0] - base[0]
        M, held = others_of(rf, fleet, u, plans)
        acts, value = fleet_planner.best_response(fleet, u, M, held)
        assert value == pytest.approx(max(marginal.values()), abs=TOL)
        assert marginal[tuple(acts)] == pytest.approx(value, abs=TOL)
        # with no cells forbidden: the best of sum_t sum_k max(R_u - M_t, 0) / K over every safe sequence
        free = max(sum(float(np.maximum(rf.rate(u, *st) - M[t], 0).sum()) / rf.K
                       for t, st in enumerate(rf.steps(u, seq))) for seq in rf.sequences(u))
        assert fleet_planner.best_response(fleet, u, M, None)[1] == pytest.approx(free, abs=TOL)
        checked += 1
    assert checked >= 2


def test_best_response_alone_is_the_solo_optimum(solved):
    _, fleet, rf, _ = solved["one-altitude-crossing"]
    T = int(fleet.battery_half.max())
    for u in range(fleet.n):
        acts, value = fleet_planner.best_response(fleet, u, np.zeros((T, fleet.n_nodes)))
        assert value == pytest.approx(rf.solo_optimum(u), abs=TOL)
        assert value == pytest.approx(fleet_planner.solo_optimum(fleet, u), abs=TOL)


# ---- 10. the upper bound ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CASES) + list(CASES3))
def test_upper_bound_is_above_the_optimum(solved, name):
    _, fleet, rf, best = solved[name]
    solo = sum(rf.solo_optimum(u) for u in range(fleet.n))
    assert fleet_planner.upper_bound(fleet, iterations=0) == pytest.approx(solo, abs=TOL)
    assert fleet_planner.upper_bound(fleet, iterations=0) == pytest.approx(
        sum(fleet_planner.solo_optimum(fleet, u) for u in range(fleet.n)), abs=TOL)
    bound = fleet_planner.upper_bound(fleet)
    assert best - TOL <= bound <= solo + TOL
    # the UAVs compete for slots (the solo sum is far above the optimum), and the prices close most of that gap
    # (a regression guard on these fleets: the subgradient steps close 96-100 % of it)
    assert solo > best + 1.0
    assert bound <= best + 0.1 * (solo - best)


def test_upper_bound_with_finite_data(box_city):
    """Caps (node 0 holds 2, node 1 holds 4): the bound stays above the capped optimum (brute force over the
    joint flights and what each node still holds), the best plan below it."""
    nodes = copy.deepcopy(NODES)
    nodes[0]["data"], nodes[1]["data"] = 2.0, 4.0
    s = scenario_from_dict(fleet_raw(box_city, CASES["two-altitudes"], nodes))
    fleet, rf = Fleet.from_scenario(s), RefFleet(s)
    best = rf.optimum()
    uncapped = RefFleet(scenario_from_dict(fleet_raw(box_city, CASES["two-altitudes"]))).optimum()
    assert best < uncapped - 1.0
    plan = fleet_planner.best_plan(fleet)
    assert plan.best_expected_data <= best + TOL
    assert plan.best_expected_data == pytest.approx(rf.fly(plan.actions)[0], abs=TOL)
    assert fleet_planner.upper_bound(fleet) >= best - TOL and plan.upper_bound >= best - TOL
    # every node capped: sum_k cap_k bounds the data
    for n in nodes:
        n["data"] = 1.0
    tight = Fleet.from_scenario(scenario_from_dict(fleet_raw(box_city, CASES["two-altitudes"], nodes)))
    assert fleet_planner.upper_bound(tight) <= 3.0 + TOL


def test_three_uavs_against_brute_force(solved):
    _, fleet, rf, best = solved["three"]
    plan = fleet_planner.best_plan(fleet)
    assert plan.best_expected_data == pytest.approx(best, abs=TOL)
    assert plan.upper_bound >= best - TOL
    assert plan.exact == (plan.upper_bound - plan.best_expected_data <= TOL * max(1, best))
    assert rf.fly(plan.actions)[0] == pytest.approx(best, abs=TOL) and clean(fleet, plan.actions)


@pytest.mark.slow
def test_upper_bound_on_fleet_paper():
    fleet = Fleet.from_scenario(load_scenario("fleet-paper"))
    assert fleet.n == 3 and len(set(fleet.altitudes.tolist())) == 3
    plan = fleet_planner.best_plan(fleet)
    assert clean(fleet, plan.actions)
    assert fleet.fly(plan.actions).expected_data == plan.best_expected_data
    solo = fleet_planner.upper_bound(fleet, iterations=0)
    assert solo == pytest.approx(sum(fleet_planner.solo_optimum(fleet, u) for u in range(3)), rel=1e-12)
    bound = fleet_planner.upper_bound(fleet, iterations=10)
    assert plan.best_expected_data - TOL <= bound <= solo + TOL
    assert plan.best_expected_data - TOL <= plan.upper_bound <= bound + TOL


# ---- 11. the plan's JSON --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["one-altitude-crossing", "three"])
def test_fleet_plan_json(solved, name):
    s, fleet, _, _ = solved[name]
    plan = fleet_planner.best_plan(fleet)
    out = json.loads(json.dumps(plan.to_json()))
    assert set(out) == {"best_expected_data", "upper_bound", "exact", "actions", "trajectories"}
    assert out["best_expected_data"] == plan.best_expected_data and out["upper_bound"] == plan.upper_bound
    assert out["exact"] is plan.exact
    assert out["actions"] == plan.actions and len(out["actions"]) == fleet.n
    assert len(out["trajectories"]) == fleet.n
    for u, spec in enumerate(s.uavs):
        t = out["trajectories"][u]
        assert len(t) == len(out["actions"][u]) + 1
        assert t[0] == spec.start and t[-1] == spec.end
        assert all(isinstance(a, int) for a in out["actions"][u])
        # each step moves by the action's offset (x right, y up)
        for (x0, y0), (x1, y1), a in zip(t, t[1:], out["actions"][u]):
            dx, dy = ref.MOVES[a]
            assert (x1 - x0, y1 - y0) == (50.0 * dx, 50.0 * dy)


def test_compiled_best_response_equals_its_numpy_reference():
    """fleet_response.best_response (numba loops) against tests/reference.py's vectorised numpy DP: same
    flights, same values, with random others' rates and held cells on the 3-UAV fleet-paper."""
    from reference import best_response_reference
    from skyharvest.fleet_response import best_response, horizon
    from skyharvest.scenario import load_scenario

    fleet = Fleet.from_scenario(load_scenario("fleet-paper"))
    rng = np.random.default_rng(3)
    T = horizon(fleet)
    for trial in range(4):
        others = np.zeros((T, fleet.n_nodes)) if trial == 0 else rng.random((T, fleet.n_nodes)) * 2.0
        held = None if trial < 2 else rng.random((T + 1, fleet.n_cells)) < 0.08
        for u in range(fleet.n):
            got, want = best_response(fleet, u, others, held), best_response_reference(fleet, u, others, held)
            assert got[0] == want[0] and got[1] == pytest.approx(want[1], rel=1e-12, abs=1e-12)
