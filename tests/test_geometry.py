"""Line of sight (docs/model.md section 4): the grid-accelerated ``LosIndex`` against the slab oracle
``los_reference``, both against an independent brute force (dense point sampling), and hand-built
cases whose answer is known in closed form.

A segment is NLoS exactly when it meets the *interior* of some box; touching a wall, an edge or a roof
is LoS.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skyharvest.city import City, builtin_city, generate_city
from skyharvest.geometry import LosIndex, los_reference

EURECOM = "eurecom-urban-600x800"
UAV_ALTITUDE = 60.0


# ---------------------------------------------------------------------------------------------------
# Helpers: an independent brute force (points strictly inside a box) and random segment families.
# ---------------------------------------------------------------------------------------------------
def points_inside(boxes: np.ndarray, pts: np.ndarray, chunk: int = 65536) -> np.ndarray:
    """True where a point (..., 3) lies strictly inside some box (brute force over every box)."""
    flat = pts.reshape(-1, 3)
    out = np.zeros(len(flat), dtype=bool)
    for s in range(0, len(flat), chunk):
        p = flat[s : s + chunk, None, :]
        out[s : s + chunk] = (
            (p[..., 0] > boxes[None, :, 0]) & (p[..., 0] < boxes[None, :, 2])
            & (p[..., 1] > boxes[None, :, 1]) & (p[..., 1] < boxes[None, :, 3])
            & (p[..., 2] > 0.0) & (p[..., 2] < boxes[None, :, 4])
        ).any(axis=1)
    return out.reshape(pts.shape[:-1])


def longest_chord(boxes: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per segment, the longest length (metres) it runs through the interior of one single box."""
    out = np.zeros(len(a))
    lo = np.column_stack([boxes[:, 0], boxes[:, 1], np.zeros(len(boxes))])
    hi = boxes[:, [2, 3, 4]]
    for i, (p, q) in enumerate(zip(a, b)):
        d = q - p
        t0, t1 = np.zeros(len(boxes)), np.ones(len(boxes))
        for k in range(3):
            if d[k] == 0.0:
                ok = (lo[:, k] < p[k]) & (p[k] < hi[:, k])
                t1 = np.where(ok, t1, -1.0)
            else:
                ta, tb = (lo[:, k] - p[k]) / d[k], (hi[:, k] - p[k]) / d[k]
                t0 = np.maximum(t0, np.minimum(ta, tb))
                t1 = np.minimum(t1, np.maximum(ta, tb))
        out[i] = max(0.0, float((t1 - t0).max())) * float(np.linalg.norm(d))
    return out


def uav_to_ground(rng: np.random.Generator, size, n: int, max_node_height: float = 3.0):
    """UAV at 60 m anywhere over the map to a node on the ground (half) or at a small height (half)."""
    lx, ly = size
    a = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), np.full(n, UAV_ALTITUDE)])
    z = np.where(rng.random(n) < 0.5, 0.0, rng.uniform(0, max_node_height, n))
    b = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), z])
    return a, b


def mixed_segments(rng: np.random.Generator, city: City, n: int):
    """A mix meant to hit the hard spots: UAV-to-ground, free 3D, wall- and roof-aligned coordinates,
    axis-parallel and vertical segments, cell-boundary coordinates, short ones near the ground, and
    segments that leave the map."""
    lx, ly = city.size
    hmax = max(city.max_height, 1.0)
    boxes = city.boxes
    k = n // 6
    parts = [uav_to_ground(rng, city.size, n - 5 * k)]

    def free(m, margin=0.0):
        lo = np.array([-margin * lx, -margin * ly, 0.0])
        hi = np.array([(1 + margin) * lx, (1 + margin) * ly, 1.3 * hmax])
        return rng.uniform(lo, hi, (m, 3)), rng.uniform(lo, hi, (m, 3))

    parts.append(free(k))
    parts.append(free(k, margin=0.25))  # start and/or end outside the map
    # Coordinates taken from the walls and roofs themselves (ties with box faces).
    a, b = free(k)
    if len(boxes):
        xs, ys, zs = boxes[:, [0, 2]].ravel(), boxes[:, [1, 3]].ravel(), boxes[:, 4]
        for arr in (a, b):
            for col, vals in ((0, xs), (1, ys), (2, zs)):
                m = rng.random(k) < 0.4
                arr[m, col] = rng.choice(vals, m.sum())
    parts.append((a, b))
    # Axis-parallel, vertical, and snapped to a 5 m grid (cell boundaries for many cell sizes).
    a, b = free(k)
    a, b = np.round(a / 5.0) * 5.0, np.round(b / 5.0) * 5.0
    for col in range(3):
        m = rng.random(k) < 0.3
        b[m, col] = a[m, col]
    parts.append((a, b))
    # Short segments near the ground: endpoints often inside buildings or on their walls.
    a, _ = free(k)
    a[:, 2] = rng.uniform(0, hmax, k)
    b = a + rng.normal(0, 3.0, (k, 3))
    b[:, 2] = np.abs(b[:, 2])
    parts.append((a, b))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


@pytest.fixture(scope="module")
def eurecom() -> City:
    return builtin_city(EURECOM)


# ---------------------------------------------------------------------------------------------------
# 1. Against an independent brute force on the EURECOM city.
# ---------------------------------------------------------------------------------------------------
def test_sampled_interior_points_are_always_blocked(eurecom):
    rng = np.random.default_rng(101)
    a, b = uav_to_ground(rng, eurecom.size, 3000)
    exact = LosIndex(eurecom).los(a, b)
    ref = los_reference(eurecom.boxes, a, b)
    t = np.linspace(0.0, 1.0, 401)
    pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    hit = points_inside(eurecom.boxes, pts).any(axis=1)
    # Wherever a sample lies strictly inside a building, both exact methods must say NLoS.
    assert not np.any(hit & exact), f"{np.sum(hit & exact)} segments with an interior sample called LoS"
    assert not np.any(hit & ref)
    # Not vacuous: most random UAV-to-ground links in this dense city are blocked, and sampling finds
    # nearly all of them (it can only miss grazing ones).
    assert 0.5 < hit.mean() < 0.95
    assert np.sum(~exact & ~hit) < 0.02 * np.sum(~exact)


def test_exact_blockage_is_confirmed_by_fine_sampling(eurecom):
    rng = np.random.default_rng(202)
    a, b = uav_to_ground(rng, eurecom.size, 1500)
    exact = LosIndex(eurecom).los(a, b)
    chord = longest_chord(eurecom.boxes, a, b)
    # The per-box chord (a third computation) agrees with the verdicts.
    assert np.all(chord[exact] == 0.0)
    assert np.all(chord[~exact] > 0.0)
    hmax = eurecom.max_height
    checked = 0
    for i in np.flatnonzero(~exact & (chord > 1e-2)):
        # Sample the whole stretch of the segment below the tallest roof, with a spacing finer than the
        # chord, so that at least one sample falls strictly inside the box the segment goes through.
        p, q = a[i], b[i]
        t_lo = (hmax - p[2]) / (q[2] - p[2])
        length = (1.0 - t_lo) * np.linalg.norm(q - p)
        n = int(np.ceil(length / (chord[i] / 3.0))) + 2
        t = np.linspace(t_lo, 1.0, n)
        pts = p[None, :] + t[:, None] * (q - p)[None, :]
        assert points_inside(eurecom.boxes, pts).any(), f"segment {p} -> {q} called NLoS, chord {chord[i]:.3g} m"
        checked += 1
    assert checked > 0.1 * len(a)


# ---------------------------------------------------------------------------------------------------
# 2. LosIndex == los_reference exactly, on >= 50k segments per city, for many cell sizes.
# ---------------------------------------------------------------------------------------------------
def _overhang_city() -> City:
    """Overlapping boxes, some reaching past the map's edges (the grid must still hold them)."""
    rng = np.random.default_rng(7)
    lo = rng.uniform(-40, 220, (40, 2))
    w = rng.uniform(2, 60, (40, 2))
    return City("overhang", (200.0, 200.0), np.column_stack([lo, lo + w, rng.uniform(1, 35, 40)]))


CITIES = {
    "eurecom": lambda: builtin_city(EURECOM),
    "gen-600x800-s1": lambda: generate_city((600.0, 800.0), seed=1),
    "gen-300x250-s2": lambda: generate_city((300.0, 250.0), seed=2, lots=(3, 2), fill=0.8),
    "gen-150.5x420-s3": lambda: generate_city((150.5, 420.0), seed=3, block=(30.0, 50.0), street=10.0, lots=(1, 3)),
    "overhang": _overhang_city,
}
CELLS = [None, 0.5, 3.7, 25.0, 1e4]


@pytest.fixture(scope="module")
def reference_cases():
    """Per city: segments and their reference verdicts (computed once; the oracle is the slow part)."""
    cache = {}

    def get(name):
        if name not in cache:
            city = CITIES[name]()
            rng = np.random.default_rng(11 + list(CITIES).index(name))
            a, b = mixed_segments(rng, city, 50_000)
            cache[name] = (city, a, b, los_reference(city.boxes, a, b))
        return cache[name]

    return get


@pytest.mark.parametrize("name", list(CITIES))
def test_index_matches_reference_exactly(reference_cases, name):
    city, a, b, ref = reference_cases(name)
    assert len(a) >= 50_000
    assert 0.05 < 1 - ref.mean() < 0.95  # a real mix of LoS and NLoS
    for cell in CELLS:
        got = LosIndex(city, cell=cell).los(a, b)
        bad = np.flatnonzero(got != ref)
        assert len(bad) == 0, f"cell {cell}: {len(bad)} mismatches, e.g. {a[bad[0]]} -> {b[bad[0]]}"


def test_index_is_symmetric_and_broadcasts(eurecom):
    idx = LosIndex(eurecom)
    rng = np.random.default_rng(3)
    a, b = uav_to_ground(rng, eurecom.size, 20_000)
    assert np.array_equal(idx.los(a, b), idx.los(b, a))
    uav, nodes = a[:40], b[:30]
    m = idx.los_matrix(uav, nodes)
    assert m.shape == (40, 30)
    pair = idx.los(np.repeat(uav, 30, axis=0), np.tile(nodes, (40, 1))).reshape(40, 30)
    assert np.array_equal(m, pair)
    assert np.array_equal(m, los_reference(eurecom.boxes, uav[:, None, :], nodes[None, :, :]).reshape(40, 30))


# ---------------------------------------------------------------------------------------------------
# 3. Hand-built cases with closed-form answers.
# ---------------------------------------------------------------------------------------------------
BOX = [10.0, 30.0, 20.0, 40.0, 15.0]  # x in [10, 20], y in [30, 40], z in [0, 15]
ONE_BOX = City("one-box", (100.0, 100.0), np.array([BOX]))
HAND_CELLS = [None, 10.0, 5.0, 1.0, 1000.0]  # 10 and 5 put cell boundaries on the walls


def _check(city: City, segments, expected_los: bool):
    a = np.array([s[0] for s in segments], dtype=float)
    b = np.array([s[1] for s in segments], dtype=float)
    want = np.full(len(a), expected_los)
    assert np.array_equal(los_reference(city.boxes, a, b), want), los_reference(city.boxes, a, b)
    assert np.array_equal(los_reference(city.boxes, b, a), want)
    for cell in HAND_CELLS:
        idx = LosIndex(city, cell=cell)
        assert np.array_equal(idx.los(a, b), want), (cell, idx.los(a, b))
        assert np.array_equal(idx.los(b, a), want), (cell, idx.los(b, a))


TOUCHING = {
    "along the west wall": [(10, 0, 5), (10, 100, 5)],
    "along the south wall": [(0, 30, 7), (100, 30, 7)],
    "diagonal in the west wall plane": [(10, 0, 0), (10, 100, 30)],
    "through the south-west edge only": [(0, 40, 5), (20, 20, 5)],
    "along the vertical south-west edge": [(10, 30, 0), (10, 30, 60)],
    "across the roof": [(0, 35, 15), (100, 35, 15)],
    "along the roof's west edge": [(10, 0, 15), (10, 100, 15)],
    "grazing the roof's west edge from below-left": [(0, 35, 5), (20, 35, 25)],
    "grazing the roof's south-west corner": [(0, 20, 5), (20, 40, 25)],
    "a roof diagonal": [(10, 30, 15), (20, 40, 15)],
    "over the roof": [(0, 35, 16), (100, 35, 16)],
    "beside the box": [(0, 50, 5), (100, 50, 5)],
}
BLOCKED = {
    "straight through": [(0, 35, 5), (30, 35, 5)],
    "uav to a ground node behind it": [(50, 35, 60), (0, 35, 0)],
    "just below the roof": [(0, 35, 14.999), (100, 35, 14.999)],
    "just inside the west wall": [(10.001, 0, 5), (10.001, 100, 5)],
    "diagonal through a corner region": [(0, 41, 5), (21, 20, 5)],
    "ending inside": [(50, 35, 60), (15, 35, 10)],
    "both ends inside": [(11, 31, 1), (19, 39, 14)],
    "down onto the roof from the side, cutting the box": [(0, 35, 5), (15, 35, 15)],
}


@pytest.mark.parametrize("name", list(TOUCHING))
def test_touching_walls_edges_and_roof_is_los(name):
    _check(ONE_BOX, [TOUCHING[name]], True)


@pytest.mark.parametrize("name", list(BLOCKED))
def test_through_the_interior_is_nlos(name):
    _check(ONE_BOX, [BLOCKED[name]], False)


def test_vertical_segments():
    _check(ONE_BOX, [[(15, 35, 60), (15, 35, 0)], [(15, 35, 60), (15, 35, 14.999)], [(12, 38, 3), (12, 38, 4)]],
           False)
    _check(ONE_BOX, [[(5, 35, 60), (5, 35, 0)],  # beside the box
                     [(10, 35, 60), (10, 35, 0)],  # in the wall plane
                     [(20, 40, 60), (20, 40, 0)],  # down the north-east edge
                     [(15, 35, 60), (15, 35, 15)]],  # down onto the roof
           True)


def test_axis_parallel_segments_on_cell_boundaries():
    # With 5 m or 10 m cells, x = 10, 20 are cell boundaries *and* walls: LoS along them.
    _check(ONE_BOX, [[(20, 0, 5), (20, 100, 5)], [(10, 0, 14), (10, 100, 14)], [(0, 40, 1), (100, 40, 1)]], True)
    # x = 15 and y = 35 are cell boundaries with 5 m cells, and run through the middle of the box.
    _check(ONE_BOX, [[(15, 0, 5), (15, 100, 5)], [(0, 35, 5), (100, 35, 5)], [(15, 0, 0.5), (15, 100, 0.5)]],
           False)
    # A box spanning several cells, lines on inner cell boundaries (x = 20 with 10 m and 5 m cells).
    wide = City("wide", (100.0, 100.0), np.array([[5.0, 25.0, 25.0, 45.0, 15.0]]))
    _check(wide, [[(20, 0, 5), (20, 100, 5)], [(10, 0, 5), (10, 100, 5)], [(0, 30, 14), (100, 30, 14)]], False)
    _check(wide, [[(5, 0, 5), (5, 100, 5)], [(0, 45, 5), (100, 45, 5)], [(20, 0, 15), (20, 100, 15)]], True)


def test_node_at_the_foot_of_a_wall():
    # Node on the ground against the west wall: LoS from the west, NLoS from the east across the box.
    _check(ONE_BOX, [[(0, 35, 60), (10, 35, 0)], [(10, 0, 60), (10, 35, 0)], [(10, 35, 60), (10, 35, 0)]], True)
    # From (50, 35, 60): z = 1.5 (x - 10), inside the box for 10 < x < 20 (reaches the roof's edge at x = 20).
    _check(ONE_BOX, [[(50, 35, 60), (10, 35, 0)], [(50, 35, 60), (10, 30.5, 0)]], False)
    # Node at the foot of the south-west vertical edge, UAV over the far corner: the diagonal of the box.
    _check(ONE_BOX, [[(30, 50, 60), (10, 30, 0)]], False)
    _check(ONE_BOX, [[(0, 20, 60), (10, 30, 0)]], True)


def test_endpoint_exactly_on_the_roof():
    _check(ONE_BOX, [[(15, 35, 60), (15, 35, 15)], [(50, 35, 60), (15, 35, 15)], [(50, 80, 60), (20, 40, 15)],
                     [(15, 35, 15), (18, 38, 15)]], True)
    # Reaching the roof from below the roof line, through the box.
    _check(ONE_BOX, [[(0, 35, 5), (15, 35, 15)], [(15, 35, 0), (15, 35, 15)]], False)


def test_overlapping_boxes_are_their_union():
    city = City("overlap", (100.0, 100.0), np.array([BOX, [15.0, 30.0, 25.0, 40.0, 30.0]]))
    # x = 20 is box 1's east wall but runs through box 2: blocked; x = 15 is box 2's west wall, inside
    # box 1 below 15 m only; x = 25 is box 2's east wall.
    _check(city, [[(20, 0, 20), (20, 100, 20)], [(15, 0, 10), (15, 100, 10)], [(0, 35, 20), (100, 35, 20)],
                  [(12, 35, 60), (22, 35, 0)]], False)
    _check(city, [[(15, 0, 20), (15, 100, 20)], [(25, 0, 20), (25, 100, 20)], [(0, 35, 30), (100, 35, 30)],
                  [(0, 35, 15), (15, 35, 15)], [(15, 35, 15), (15, 35, 30)]], True)
    # Identical duplicates change nothing.
    dup = City("dup", (100.0, 100.0), np.array([BOX, BOX, BOX]))
    _check(dup, [TOUCHING["across the roof"], TOUCHING["through the south-west edge only"]], True)
    _check(dup, [BLOCKED["straight through"]], False)


def test_empty_city_is_all_los():
    empty = City("empty", (100.0, 100.0), np.zeros((0, 5)))
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-10, 110, (1000, 3)), rng.uniform(-10, 110, (1000, 3))
    assert los_reference(empty.boxes, a, b).all()
    for cell in HAND_CELLS:
        idx = LosIndex(empty, cell=cell)
        assert idx.los(a, b).shape == (1000,) and idx.los(a, b).all()
        assert idx.los_matrix(a[:5], b[:7]).shape == (5, 7)


def test_degenerate_segments_are_points():
    _check(ONE_BOX, [[(15, 35, 5), (15, 35, 5)]], False)
    _check(ONE_BOX, [[(10, 35, 5), (10, 35, 5)], [(15, 35, 15), (15, 35, 15)], [(50, 50, 0), (50, 50, 0)]], True)


def test_boxes_past_the_map_edge_block_segments_leaving_the_map():
    # Regression: the grid once covered only the map, so a box beyond its edge was missed by a segment
    # that left the map before reaching it.
    city = City("outside", (100.0, 100.0), np.array([[-50.0, 60.0, -20.0, 90.0, 10.0], [110, -30, 130, -10, 5]]))
    _check(city, [[(10, 5, 1), (-100, 150, 1)], [(90, 50, 1), (150, -50, 1)]], False)
    _check(city, [[(10, 5, 11), (-100, 150, 11)], [(90, 50, 6), (150, -50, 6)]], True)


# ---------------------------------------------------------------------------------------------------
# 4. Property: agreement on arbitrary segments in small random cities.
# ---------------------------------------------------------------------------------------------------
coord = st.one_of(
    st.integers(-3, 23).map(float),  # on walls, roofs and cell boundaries
    st.floats(-3.0, 23.0, allow_nan=False, allow_infinity=False, allow_subnormal=False),
)
height = st.one_of(st.integers(0, 12).map(float), st.floats(0.0, 12.0, allow_subnormal=False))


@st.composite
def small_city(draw):
    n = draw(st.integers(0, 5))
    rows = []
    for _ in range(n):
        x0, x1 = sorted(draw(st.lists(st.integers(-2, 22), min_size=2, max_size=2, unique=True)))
        y0, y1 = sorted(draw(st.lists(st.integers(-2, 22), min_size=2, max_size=2, unique=True)))
        rows.append([x0, y0, x1, y1, draw(st.integers(1, 10))])
    return City("small", (20.0, 20.0), np.array(rows, dtype=float).reshape(-1, 5))


point = st.tuples(coord, coord, height)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(city=small_city(), segs=st.lists(st.tuples(point, point), min_size=1, max_size=20),
       cell=st.sampled_from([None, 0.5, 1.0, 2.5, 4.0, 7.0, 100.0]))
def test_property_index_agrees_with_reference(city, segs, cell):
    a = np.array([s[0] for s in segs], dtype=float)
    b = np.array([s[1] for s in segs], dtype=float)
    ref = los_reference(city.boxes, a, b)
    got = LosIndex(city, cell=cell).los(a, b)
    assert np.array_equal(got, ref), [(tuple(a[i]), tuple(b[i]), bool(ref[i])) for i in np.flatnonzero(got != ref)]
    # Interior points of the segment seen by the brute force are never called LoS.
    t = np.linspace(0.0, 1.0, 33)
    pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    assert not np.any(points_inside(city.boxes, pts).any(axis=1) & got)


def test_a_box_reaching_a_hair_into_the_next_cell_blocks_segments_there():
    """A box whose west wall lies a tenth of a micrometre left of a grid line (x = 10 with 5 m cells) also
    fills that sliver of the cell to the west: a segment running north through the sliver, at
    x = 10 - 5e-8 (strictly inside the box), meets the interior and is NLoS, for the index as for the oracle."""
    x0 = 10.0 - 1e-7
    city = City("sliver", (40.0, 40.0), np.array([[x0, 10.0, 20.0, 20.0, 30.0]]))
    a = np.array([[10.0 - 5e-8, 0.0, 5.0], [9.0, 0.0, 5.0]])
    b = np.array([[10.0 - 5e-8, 30.0, 5.0], [9.0, 30.0, 5.0]])
    expected = np.array([False, True])  # through the box's interior; 1 m west of it
    assert np.array_equal(los_reference(city.boxes, a, b), expected)
    assert np.array_equal(LosIndex(city, cell=5.0).los(a, b), expected)
