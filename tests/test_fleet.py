"""The fleet model (docs/model.md section 15) against references built here from scratch.

``RefFleet`` recomputes the joint model in metres from tests/reference.py (sample points, LoS by the slab
oracle, gains, an 80-point expected rate, the battery rule) and from the words of the spec: the active UAV
with the largest R_{u,k} takes node k's slot (ties: lowest index), a UAV with battery 0 takes no part, UAVs
at one altitude never share a cell while both fly, and a node gives at most what it still holds. It never
reads ``Fleet``'s tables. The scenarios are tiny (a 3 x 2 lattice over a 100 m x 50 m map with one box
building, so some links are LoS and some NLoS) and asymmetric, so a swapped axis cannot pass.
"""

from __future__ import annotations

import copy
import itertools
import json
import tomllib
from functools import lru_cache
from importlib import resources

import numpy as np
import pytest

import reference as ref
from skyharvest import fleet_planner, mdp, planner
from skyharvest.errors import ScenarioError
from skyharvest.fleet import Fleet
from skyharvest.scenario import scenario_from_dict

HOVER, RIGHT, LEFT, UP, DOWN = range(5)

# One box building, symmetric about y = 25 (the tie test uses the mirror), west of node 0: links from the
# west half of the map to node 0 pass through it (NLoS), links from the east do not.
BOX_CITY = {"name": "box", "size": [100.0, 50.0],
            "buildings": [{"x_min": 55.0, "y_min": 10.0, "x_max": 90.0, "y_max": 40.0, "height": 30.0}]}
CHANNEL = {"tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": 0.0,
           "los": {"alpha": 2.27, "beta_db": -30.0, "sigma_db": 1.4142135623730951},
           "nlos": {"alpha": 3.64, "beta_db": -35.0, "sigma_db": 2.23606797749979}}
NODES = [{"position": [95.0, 25.0], "known": True}, {"position": [20.0, 45.0]}, {"position": [50.0, 5.0]}]


def uav(start, end, altitude, battery, samples=2):
    """One [[uavs]] table on the 50 m lattice."""
    return {"start": [float(v) for v in start], "end": [float(v) for v in end], "altitude": float(altitude),
            "step": 50.0, "battery": float(battery), "samples_per_step": samples}


# Tiny fleets (brute force is instant): two altitudes, one altitude (crossing flights, a shared end; in the last
# two the separation rule lowers the optimum), coinciding starts at two altitudes, unequal batteries
# throughout; and three UAVs, two of them at one altitude.
CASES = {
    "two-altitudes": [uav((0, 0), (100, 0), 60, 3), uav((0, 50), (100, 50), 70, 2.5)],
    "one-altitude": [uav((0, 0), (100, 0), 60, 3), uav((100, 50), (0, 50), 60, 2)],
    "one-altitude-shared-end": [uav((0, 0), (100, 0), 60, 3), uav((0, 50), (100, 0), 60, 3.5)],
    "same-start-two-altitudes": [uav((0, 0), (100, 50), 60, 3.5), uav((0, 0), (100, 0), 70, 3)],
    "one-altitude-crossing": [uav((0, 0), (100, 50), 60, 4), uav((50, 0), (0, 0), 60, 2.5)],
    "one-altitude-blocking": [uav((0, 50), (100, 0), 60, 3.5), uav((50, 50), (0, 50), 60, 2.5)],
}
CASES3 = {"three": [uav((0, 0), (100, 0), 60, 2), uav((0, 50), (100, 50), 60, 2.5), uav((0, 0), (50, 50), 70, 2)]}


def write_box_city(folder) -> str:
    path = folder / "box-city.json"
    path.write_text(json.dumps(BOX_CITY))
    return str(path)


def fleet_raw(city_file: str, uavs, nodes=None) -> dict:
    return {"city": {"file": city_file}, "channel": copy.deepcopy(CHANNEL), "uavs": copy.deepcopy(uavs),
            "nodes": copy.deepcopy(NODES if nodes is None else nodes)}


@pytest.fixture(scope="module")
def box_city(tmp_path_factory) -> str:
    return write_box_city(tmp_path_factory.mktemp("fleet"))


def xy_of(v) -> tuple[float, float]:
    return (float(v[0]), float(v[1]))


class UavView:
    """What tests/reference.py reads of a scenario (``uav``, ``spec``, ``city``, ``nodes_xy``), for the u-th
    entry of [[uavs]]: taken from the spec directly, not through ``Scenario.for_uav``."""

    def __init__(self, scenario, u):
        self.uav, self.spec, self.city = scenario.spec.uavs[u], scenario.spec, scenario.city
        self.nodes_xy = np.array([n.position for n in scenario.spec.nodes], dtype=float)


class RefFleet:
    """docs/model.md section 15 from scratch: the state is ((x, y) in metres, battery in half units) per UAV."""

    def __init__(self, scenario):
        self.sc = [UavView(scenario, u) for u in range(len(scenario.spec.uavs))]
        self.n, self.K = len(self.sc), len(scenario.spec.nodes)
        self.alt = [s.uav.altitude for s in self.sc]
        self.caps = np.array([np.inf if n.data is None else n.data for n in scenario.spec.nodes])
        self._rates = {}

    def start(self):
        return tuple((xy_of(s.uav.start), int(round(2 * s.uav.battery))) for s in self.sc)

    def rate(self, u, xy, a) -> np.ndarray:
        """R_{u,k}: (1/S) sum_s E[log2(1 + SNR_{s,k})] over u's own S points of the step (K,)."""
        key = (u, xy, a)
        if key not in self._rates:
            mu, sigma, _ = ref.links(self.sc[u], ref.step_points(self.sc[u], xy, a))
            self._rates[key] = ref.expected_rate(mu, sigma, self.sc[u]).mean(axis=0)
        return self._rates[key]

    def safe_actions(self, u, xy, b):
        return [a for a in range(5) if ref.safe(self.sc[u], xy, b, a)]

    def step(self, state, actions):
        """(rates (n, K), 0 for a UAV not taking part; next state), or None if an action is unsafe or two UAVs
        at one altitude would share a cell with both still flying. A UAV with battery 0 (or None) is out."""
        nxt, R = [], np.zeros((self.n, self.K))
        for u, (s, a) in enumerate(zip(state, actions)):
            if s is None or s[1] == 0:
                nxt.append(s)
                continue
            xy, b = s
            if a is None or not ref.safe(self.sc[u], xy, b, a):
                return None
            R[u] = self.rate(u, xy, a)
            nxt.append((xy_of(ref.move(self.sc[u], xy, a)), b - (1 if a == HOVER else 2)))
        for u, v in itertools.combinations(range(self.n), 2):
            if (nxt[u] is not None and nxt[v] is not None and self.alt[u] == self.alt[v]
                    and nxt[u][1] > 0 and nxt[v][1] > 0 and nxt[u][0] == nxt[v][0]):
                return None
        return R, tuple(nxt)

    @staticmethod
    def winners(R) -> list[int]:
        """Per node the UAV with the largest rate, ties to the lowest index (a loop, not argmax)."""
        out = []
        for k in range(R.shape[1]):
            w = 0
            for u in range(1, R.shape[0]):
                if R[u, k] > R[w, k]:
                    w = u
            out.append(w)
        return out

    def fly(self, actions, present=None):
        """(expected data, per node, per UAV) of a fixed joint flight, or None if it breaks safety or
        separation; ``present``: the UAVs that fly (the others are left out of the fleet)."""
        present = range(self.n) if present is None else present
        state = tuple(s if u in present else None for u, s in enumerate(self.start()))
        nxt = [0] * self.n
        remaining = self.caps.copy()
        total, per_node, per_uav = 0.0, np.zeros(self.K), np.zeros(self.n)
        while any(s is not None and s[1] > 0 for s in state):
            acts = []
            for u, s in enumerate(state):
                if s is None or s[1] == 0:
                    acts.append(None)
                    continue
                if nxt[u] >= len(actions[u]):
                    return None
                acts.append(actions[u][nxt[u]])
                nxt[u] += 1
            r = self.step(state, acts)
            if r is None:
                return None
            R, state = r
            got = np.minimum(R.max(axis=0) / self.K, remaining)
            remaining = remaining - got
            for k, w in enumerate(self.winners(R)):
                per_uav[w] += got[k]
            per_node += got
            total += float(got.sum())
        if any(nxt[u] != len(actions[u]) for u in present):
            return None
        return total, per_node, per_uav

    def optimum(self) -> float:
        """The maximum over joint safe action sequences, by exhaustive recursion (memoised on the state and
        what each node still holds)."""

        @lru_cache(maxsize=None)
        def value(state, remaining):
            if all(b == 0 for _, b in state):
                return 0.0
            choices = [self.safe_actions(u, xy, b) if b > 0 else [None] for u, (xy, b) in enumerate(state)]
            best = -np.inf
            for acts in itertools.product(*choices):
                r = self.step(state, acts)
                if r is not None:
                    got = np.minimum(r[0].max(axis=0) / self.K, remaining)
                    best = max(best, float(got.sum()) + value(r[1], tuple(np.asarray(remaining) - got)))
            return best

        return value(self.start(), tuple(self.caps))

    def sequences(self, u) -> list[list[int]]:
        """Every safe action sequence of UAV u alone, from its start until its battery is empty."""
        out = []

        def walk(xy, b, acts):
            if b == 0:
                out.append(acts)
                return
            for a in self.safe_actions(u, xy, b):
                walk(xy_of(ref.move(self.sc[u], xy, a)), b - (1 if a == HOVER else 2), acts + [a])

        (xy, b) = self.start()[u]
        walk(xy, b, [])
        return out

    def solo_optimum(self, u) -> float:
        return max(float(sum(self.rate(u, *s).mean() for s in self.steps(u, seq))) for seq in self.sequences(u))

    def steps(self, u, seq):
        """(xy, a) of every step of UAV u flying ``seq`` (no safety applied)."""
        xy, out = self.start()[u][0], []
        for a in seq:
            out.append((xy, a))
            xy = xy_of(ref.move(self.sc[u], xy, a))
        return out


# ---- 1. one entry of [[uavs]] is the [uav] form ------------------------------------------------------------
def test_one_entry_fleet_is_the_paper_scenario(paper, paper_world):
    raw = tomllib.loads((resources.files("skyharvest") / "data" / "scenarios" / "paper.toml").read_text())
    raw["uavs"] = [raw.pop("uav")]
    s = scenario_from_dict(raw, origin="paper as [[uavs]]")
    assert s.uav == paper.uav and s.uavs == [paper.uav]
    assert not s.is_fleet and not paper.is_fleet
    fleet = Fleet.from_scenario(s)
    assert fleet.n == 1
    assert np.array_equal(fleet.solo_step[0], paper_world.step_data)
    plan = planner.optimal_plan(paper_world)
    flight = fleet.fly([plan.actions])
    assert flight.expected_data == planner.expected_data(paper_world, plan.actions)  # bit for bit
    assert round(flight.expected_data, 4) == 130.8009  # docs/model.md section 9
    assert flight.executed == [plan.actions] and flight.overridden == [[False] * len(plan.actions)]
    assert np.array_equal(flight.positions[0], plan.trajectory)
    assert flight.per_uav[0] == pytest.approx(flight.expected_data, rel=1e-12)
    best = fleet_planner.best_plan(fleet)
    assert best.exact and best.actions == [plan.actions]
    assert best.best_expected_data == flight.expected_data == best.upper_bound


# ---- 2. the slot association -------------------------------------------------------------------------------
def hand_rate(world, xy, a) -> np.ndarray:
    """R_{u,k} by hand from the world's tables: the rows of the step's S points v + (s/S) a c (found by their
    coordinates in metres), averaged."""
    S, c = world.samples_per_step, world.lattice.step
    pts = np.asarray(xy, float) + (np.arange(1, S + 1)[:, None] / S) * c * np.asarray(ref.MOVES[a], float)
    idx = [int(np.argmin(np.linalg.norm(world.points_xy - q, axis=1))) for q in pts]
    assert np.allclose(world.points_xy[idx], pts, atol=1e-9)
    return world.expected_rate[idx].mean(axis=0)


def test_association_against_hand_worked_steps(box_city):
    s = scenario_from_dict(fleet_raw(box_city, CASES["two-altitudes"]))
    fleet = Fleet.from_scenario(s)
    w0, w1 = fleet.worlds
    assert w0.los.any() and not w0.los.all()  # some links LoS, some NLoS
    # UAV 0 flies (0, 0) -> (50, 0), UAV 1 hovers at (100, 50)
    steps = [((0.0, 0.0), RIGHT), ((100.0, 50.0), HOVER)]
    ps = [w0.lattice.index(steps[0][0]), w1.lattice.index(steps[1][0])]
    bs, acts = [6, 3], [steps[0][1], steps[1][1]]
    R = np.array([hand_rate(w, xy, a) for w, (xy, a) in zip(fleet.worlds, steps)])
    win = RefFleet.winners(R)
    assert set(win) == {0, 1}  # the step is a real split: each UAV wins some node
    assert np.array_equal(fleet.step_rates(ps, bs, acts), R)
    assert list(Fleet.associate(R)) == win
    data, per_node = fleet.step_data(ps, bs, acts)
    hand = np.array([R[w, k] for k, w in enumerate(win)]) / 3
    assert per_node == pytest.approx(hand, rel=1e-13)
    assert data == pytest.approx(hand.sum(), rel=1e-13)
    assert data > max(fleet.solo_step[0][ps[0], acts[0]], fleet.solo_step[1][ps[1], acts[1]])
    # the world's tables are the from-scratch rates (80-point Gauss-Hermite, slab LoS) to 1e-12
    rf = RefFleet(s)
    assert R == pytest.approx(np.array([rf.rate(u, xy, a) for u, (xy, a) in enumerate(steps)]), rel=1e-12)


def test_association_tie_goes_to_the_lowest_index(box_city):
    """Two UAVs at one altitude hovering at (50, 0) and (50, 50), mirror images about y = 25 like the box
    building, over node 0 at (95, 25) on the mirror line: bit-equal rates to node 0, in either UAV order."""
    for order in ((0, 50), (50, 0)):
        uavs = [uav((50, order[0]), (50, order[0]), 60, 1.5), uav((50, order[1]), (50, order[1]), 60, 1.5)]
        fleet = Fleet.from_scenario(scenario_from_dict(fleet_raw(box_city, uavs)))
        ps = [w.lattice.start_index for w in fleet.worlds]
        R = np.array([hand_rate(w, xy_of(w.lattice.start), HOVER) for w in fleet.worlds])
        assert R[0, 0] == R[1, 0] and R[0, 1] != R[1, 1]
        assert Fleet.associate(R)[0] == 0
        flight = fleet.fly([[HOVER] * 3, [HOVER] * 3])
        win = RefFleet.winners(R)
        assert win[0] == 0
        per_uav = np.zeros(2)
        for k, w in enumerate(win):
            per_uav[w] += R[w, k]  # three hovers, each 1/K = 1/3 of the rate
        assert flight.per_uav == pytest.approx(per_uav, rel=1e-13)
        assert flight.expected_data == pytest.approx(R.max(axis=0).sum(), rel=1e-13)
        assert fleet.step_data(ps, [3, 3], [HOVER, HOVER])[0] == pytest.approx(R.max(axis=0).sum() / 3, rel=1e-13)


def test_association_with_hand_written_rates(box_city):
    """Rates written by hand (a tie on node 0, a split on nodes 1 and 2): the flight's per-UAV and per-node
    data, step by step, while both fly and after UAV 1 lands."""
    fleet = Fleet.from_scenario(scenario_from_dict(fleet_raw(box_city, CASES["two-altitudes"])))
    P = fleet.worlds[0].lattice.n
    r0 = np.broadcast_to([3.0, 1.0, 6.0], (P, 5, 3)).copy()
    r1 = np.broadcast_to([3.0, 4.5, 1.5], (P, 5, 3)).copy()
    tied = fleet.with_rates([r0, r1])
    assert list(Fleet.associate(np.array([[3.0, 1.0, 6.0], [3.0, 4.5, 1.5]]))) == [0, 1, 0]
    acts = [[RIGHT, HOVER, HOVER, RIGHT], [RIGHT, RIGHT, HOVER]]  # UAV 1 lands after its third step
    flight = tied.fly(acts)
    # three joint steps: node 0 -> UAV 0 (tie), node 1 -> UAV 1, node 2 -> UAV 0; then UAV 0 alone
    assert flight.per_uav == pytest.approx([3 * (3.0 + 6.0) / 3 + (3.0 + 1.0 + 6.0) / 3, 3 * 4.5 / 3], rel=1e-14)
    assert flight.per_node == pytest.approx([4 * 3.0 / 3, (3 * 4.5 + 1.0) / 3, 4 * 6.0 / 3], rel=1e-14)
    assert flight.expected_data == pytest.approx(3 * (3.0 + 4.5 + 6.0) / 3 + (3.0 + 1.0 + 6.0) / 3, rel=1e-14)
    assert flight.conflicts == 0


def test_flight_per_uav_and_total_against_reference(box_city):
    s = scenario_from_dict(fleet_raw(box_city, CASES["two-altitudes"]))
    fleet, rf = Fleet.from_scenario(s), RefFleet(s)
    acts = [[RIGHT, HOVER, HOVER, RIGHT], [RIGHT, RIGHT, HOVER]]
    total, per_node, per_uav = rf.fly(acts)
    flight = fleet.fly(acts)
    assert flight.expected_data == pytest.approx(total, rel=1e-12)
    assert flight.per_node == pytest.approx(per_node, rel=1e-12)
    assert flight.per_uav == pytest.approx(per_uav, rel=1e-12)
    assert (per_uav > 0).all()
    assert [c.tolist() for c in flight.cells] == [[0, 2, 2, 2, 4], [1, 3, 5, 5]]
    assert np.array_equal(flight.positions[0], [[0, 0], [50, 0], [50, 0], [50, 0], [100, 0]])
    assert np.array_equal(flight.positions[1], [[0, 50], [50, 50], [100, 50], [100, 50]])


# ---- 3. a UAV with battery 0 takes no part -------------------------------------------------------------
def test_landed_uav_takes_no_part(box_city):
    """UAV 1 (battery 1: one move) lands at (50, 50) after the first step; from then on the step data is UAV
    0's solo step data, though UAV 1 hovering at its end would have won some node."""
    s = scenario_from_dict(fleet_raw(box_city, [uav((0, 0), (100, 0), 60, 3), uav((0, 50), (50, 50), 70, 1)]))
    fleet, rf = Fleet.from_scenario(s), RefFleet(s)
    w0, w1 = fleet.worlds
    end1 = w1.lattice.end_index
    for xy, a in (((50.0, 0.0), HOVER), ((0.0, 0.0), RIGHT), ((50.0, 0.0), RIGHT)):
        p0 = w0.lattice.index(xy)
        assert (rf.rate(1, (50.0, 50.0), HOVER) > rf.rate(0, xy, a)).any()  # taking part would change the data
        data, per_node = fleet.step_data([p0, end1], [4, 0], [a, HOVER])
        assert data == fleet.solo_step[0][p0, a]
        assert data == pytest.approx(rf.rate(0, xy, a).mean(), rel=1e-12)
        assert per_node == pytest.approx(rf.rate(0, xy, a) / 3, rel=1e-12)
        assert not fleet.step_rates([p0, end1], [4, 0], [a, HOVER])[1].any()
    acts = [[RIGHT, HOVER, HOVER, RIGHT], [RIGHT]]
    flight = fleet.fly(acts)
    solo_after = sum(rf.rate(0, xy, a).mean() for xy, a in rf.steps(0, acts[0])[1:])
    first = np.maximum(rf.rate(0, (0.0, 0.0), RIGHT), rf.rate(1, (0.0, 50.0), RIGHT)).sum() / 3
    assert flight.expected_data == pytest.approx(first + solo_after, rel=1e-12)
    assert flight.executed == acts and [len(c) for c in flight.cells] == [5, 2]
    # UAV 1's data is only what it won in its one step
    r0, r1 = rf.rate(0, (0.0, 0.0), RIGHT), rf.rate(1, (0.0, 50.0), RIGHT)
    assert flight.per_uav[1] == pytest.approx(r1[r1 > r0].sum() / 3, rel=1e-12)


# ---- 4. separation ----------------------------------------------------------------------------------------
def separation_fleet(box_city, altitude1=60.0):
    """UAV 0 (0, 0) -> (100, 50) and UAV 1 (100, 0) -> (0, 50), battery 4 each, UAV 1 at ``altitude1``."""
    raw = fleet_raw(box_city, [uav((0, 0), (100, 50), 60, 4), uav((100, 0), (0, 50), altitude1, 4)])
    return Fleet.from_scenario(scenario_from_dict(raw))


def test_separation_overrides_the_higher_index(box_city):
    fleet = separation_fleet(box_city)
    lat = fleet.worlds[0].lattice
    at = lambda *xy: lat.index(xy)  # noqa: E731 (both UAVs share the lattice)
    # both enter (50, 0): UAV 0 keeps RIGHT; UAV 1's fallback (LEFT, along x to its end) is the taken cell, so
    # it takes its lowest free safe action: HOVER (its safe actions at (100, 0) with 4 units: HOVER, LEFT, UP)
    assert [a for a in range(5) if fleet.safeties[1].safe[at(100, 0), 8, a]] == [HOVER, LEFT, UP]
    assert fleet.shield([at(0, 0), at(100, 0)], [8, 8], [RIGHT, LEFT]) == ([RIGHT, HOVER], [False, True], 0)
    # UAV 1 would hover where UAV 0 arrives: its fallback LEFT, to the cell UAV 0 leaves, is free (a swap)
    assert fleet.shield([at(50, 0), at(100, 0)], [8, 8], [RIGHT, HOVER]) == ([RIGHT, LEFT], [False, True], 0)
    # the lower index is never moved: the same clash with the roles swapped overrides UAV 1 again
    assert fleet.shield([at(100, 0), at(50, 0)], [8, 8], [HOVER, RIGHT]) == ([HOVER, LEFT], [False, True], 0)
    # with 2 units at (100, 50), UAV 1 has one safe action (LEFT, to (50, 50), still flying): UAV 0 takes
    # (50, 50) first, nothing is free, UAV 1 keeps LEFT and the step counts a conflict
    assert fleet.shield([at(50, 0), at(100, 50)], [8, 4], [UP, LEFT]) == ([UP, LEFT], [False, False], 1)
    # no clash: nothing changes
    assert fleet.shield([at(0, 0), at(100, 0)], [8, 8], [UP, UP]) == ([UP, UP], [False, False], 0)


def test_separation_does_not_apply_across_altitudes(box_city):
    fleet = separation_fleet(box_city, altitude1=70.0)
    at = lambda *xy: fleet.worlds[0].lattice.index(xy)  # noqa: E731
    assert fleet.shield([at(0, 0), at(100, 0)], [8, 8], [RIGHT, LEFT]) == ([RIGHT, LEFT], [False, False], 0)
    assert fleet.shield([at(50, 0), at(100, 0)], [8, 8], [RIGHT, HOVER]) == ([RIGHT, HOVER], [False, False], 0)
    _, _, _, nps, nbs = fleet.step([at(0, 0), at(100, 0)], [8, 8], [RIGHT, LEFT])
    assert nps.tolist() == [at(50, 0), at(50, 0)] and nbs.tolist() == [6, 6]


def test_landing_into_a_held_cell_is_no_conflict(box_city):
    fleet = separation_fleet(box_city)
    at = lambda *xy: fleet.worlds[0].lattice.index(xy)  # noqa: E731
    # UAV 1 lands (battery 2 -> 0) at its end (0, 50), where UAV 0 hovers on
    assert fleet.shield([at(0, 50), at(50, 50)], [8, 2], [HOVER, LEFT]) == ([HOVER, LEFT], [False, False], 0)
    # UAV 0 lands at its end (100, 50), where UAV 1 hovers on
    assert fleet.shield([at(50, 50), at(100, 50)], [2, 6], [RIGHT, HOVER]) == ([RIGHT, HOVER], [False, False], 0)
    # a landed UAV (battery 0) holds no cell: UAV 1 may fly into its end while it is done there
    assert fleet.shield([at(100, 50), at(50, 50)], [0, 6], [UP, RIGHT]) == ([HOVER, RIGHT], [False, False], 0)


# ---- 5. finite node data ---------------------------------------------------------------------------------
def test_finite_node_data_caps_the_stream(box_city):
    nodes = copy.deepcopy(NODES)
    nodes[0]["data"], nodes[1]["data"] = 2.0, 4.0  # node 2 unlimited
    s = scenario_from_dict(fleet_raw(box_city, CASES["two-altitudes"], nodes))
    assert s.is_fleet and s.data_caps.tolist() == [2.0, 4.0, np.inf]
    fleet, rf = Fleet.from_scenario(s), RefFleet(s)
    acts = [[RIGHT, HOVER, HOVER, RIGHT], [RIGHT, RIGHT, HOVER]]
    # by hand: min(remaining, best rate / K) per node per step, remaining decremented by what was collected
    state, remaining, total, per_node, partial = rf.start(), np.array([2.0, 4.0, np.inf]), 0.0, np.zeros(3), 0
    uncapped = np.zeros(3)
    for t in range(4):
        step = [acts[u][t] if state[u][1] > 0 else None for u in range(2)]
        R, state = rf.step(state, step)
        best = R.max(axis=0) / 3
        got = np.minimum(best, remaining)
        partial += int(((got > 0) & (got < best)).sum())
        remaining = remaining - got
        per_node += got
        uncapped += best
        total += got.sum()
    assert partial >= 1 and (uncapped[:2] > [2.0, 4.0]).all()  # both caps bind, one mid-step
    flight = fleet.fly(acts)
    assert flight.expected_data == pytest.approx(total, rel=1e-12)
    assert flight.per_node == pytest.approx(per_node, rel=1e-12)
    assert flight.per_node[:2] == pytest.approx([2.0, 4.0], rel=1e-12)
    assert flight.per_uav.sum() == pytest.approx(total, rel=1e-12)
    assert rf.fly(acts)[0] == pytest.approx(total, rel=1e-12)
    assert flight.expected_data < Fleet.from_scenario(scenario_from_dict(
        fleet_raw(box_city, CASES["two-altitudes"]))).fly(acts).expected_data - 1.0


def test_finite_node_data_one_uav(box_city):
    """One UAV with a capped node: the fleet model is needed (is_fleet) and the caps apply to it alone."""
    nodes = copy.deepcopy(NODES)
    nodes[2]["data"] = 1.5
    s = scenario_from_dict(fleet_raw(box_city, CASES["two-altitudes"][:1], nodes))
    assert s.is_fleet
    fleet, rf = Fleet.from_scenario(s), RefFleet(s)
    acts = [[RIGHT, HOVER, HOVER, RIGHT]]
    remaining, total = np.array([np.inf, np.inf, 1.5]), 0.0
    for xy, a in rf.steps(0, acts[0]):
        got = np.minimum(rf.rate(0, xy, a) / 3, remaining)
        remaining, total = remaining - got, total + got.sum()
    assert remaining[2] == pytest.approx(0.0, abs=1e-12)
    assert fleet.fly(acts).expected_data == pytest.approx(total, rel=1e-12)


# ---- 6. scenario refusals --------------------------------------------------------------------------------
def refusal(box_city, change) -> str:
    raw = fleet_raw(box_city, CASES["two-altitudes"])
    change(raw)
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(raw, origin="fleet")
    msg = str(err.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize("key, change", [
    ("uavs", lambda r: r.__setitem__("uav", r["uavs"][0])),
    ("uavs[1].step", lambda r: r["uavs"][1].update(step=25.0, battery=4.0)),
    ("uavs[1].samples_per_step", lambda r: r["uavs"][1].update(samples_per_step=3)),
    ("uavs[1].start", lambda r: r["uavs"][1].update(start=[25.0, 50.0], end=[75.0, 50.0])),
    ("uavs[1].end", lambda r: r["uavs"][1].update(end=[75.0, 50.0])),
    ("uavs[1].start", lambda r: r["uavs"][1].update(start=[0.0, 0.0], altitude=60.0, battery=3.5)),
    ("uavs[1].battery", lambda r: r["uavs"][1].update(battery=1.5)),
    ("nodes[1].data", lambda r: r["nodes"][1].update(data=0.0)),
    ("nodes[2].data", lambda r: r["nodes"][2].update(data=-1.0)),
])
def test_fleet_refusals_name_the_key(box_city, key, change):
    msg = refusal(box_city, change)
    assert msg.startswith(f"fleet: {key}: "), msg


def test_fleet_refusal_messages(box_city):
    assert "either [uav] or [[uavs]]" in refusal(box_city, lambda r: r.__setitem__("uav", r["uavs"][0]))
    assert "must equal uavs[0].step (50) (got 25)" in refusal(
        box_city, lambda r: r["uavs"][1].update(step=25.0, battery=4.0))
    assert "not on the lattice of uavs[0]" in refusal(
        box_city, lambda r: r["uavs"][1].update(start=[25.0, 50.0], end=[75.0, 50.0]))
    assert "is the start of uavs[0] at the same altitude" in refusal(
        box_city, lambda r: r["uavs"][1].update(start=[0.0, 0.0], altitude=60.0, battery=3.5))
    assert "below the shortest path" in refusal(box_city, lambda r: r["uavs"][1].update(battery=1.5))


def test_coinciding_starts_at_two_altitudes_are_accepted(box_city):
    s = scenario_from_dict(fleet_raw(box_city, CASES["same-start-two-altitudes"]))
    assert s.is_fleet and [u.altitude for u in s.uavs] == [60.0, 70.0]
    fleet = Fleet.from_scenario(s)
    assert [w.lattice.start_index for w in fleet.worlds] == [0, 0]
    assert [w.altitude for w in fleet.worlds] == [60.0, 70.0] and [w.battery for w in fleet.worlds] == [3.5, 3.0]
    assert [tuple(w.lattice.end) for w in fleet.worlds] == [(100.0, 50.0), (100.0, 0.0)]
    assert fleet.altitudes.tolist() == [60.0, 70.0] and fleet.battery_half.tolist() == [7, 6]
