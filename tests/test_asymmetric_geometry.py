"""Geometry on an asymmetric, non-square scene, and metres vs cells, against hand-computed values.

The scene: a 90 m x 50 m map, an off-centre building B1 = [50, 70] x [10, 25] (20 m) and a low one
B2 = [5, 12] x [30, 48] (8 m); lattice from (20, 10) to (80, 40) with step 10 m and S = 4 samples per step
(sample spacing and default radio-map cell 2.5 m). Nothing here is symmetric under x <-> y, the step is
not 1 and differs from the sample spacing, so an axis read the wrong way round, or a length in metres
taken as cells (or the reverse), changes at least one asserted number.

Each test names in a comment the one-line bugs it was checked to catch (planted in a scratch copy of src).
"""

import json
import math

import numpy as np
import pytest

from skyharvest.agents.map_obs import MapObservation, map_layers
from skyharvest.city import City
from skyharvest.city_mesh import city_mesh, ground_mesh
from skyharvest.geometry import LosIndex, los_reference
from skyharvest.learn.gain_table import GainTable
from skyharvest.raytracing import RadioMapGrid, margin_cells, transmitter_position
from skyharvest.scenario import scenario_from_dict

SIZE = (90.0, 50.0)
B1 = (50.0, 10.0, 70.0, 25.0, 20.0)
B2 = (5.0, 30.0, 12.0, 48.0, 8.0)
ALT = 30.0
NODES = ((30.0, 17.0), (80.0, 5.0), (15.0, 42.0))


def scene_dict(buildings=(B1, B2), raytracing=None, nodes=NODES, node_height=1.5, start=(20.0, 10.0),
               end=(80.0, 40.0)):
    ch = {"tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": node_height}
    if raytracing is None:
        ch.update(los={"alpha": 2.27, "beta_db": -30.0, "sigma_db": 1.0},
                  nlos={"alpha": 3.64, "beta_db": -35.0, "sigma_db": 2.0})
    else:
        ch.update(model="raytraced", los={"sigma_db": 1.0}, nlos={"sigma_db": 2.0}, raytracing=dict(raytracing))
    return {
        "city": {"file": "city.json"},
        "uav": {"start": list(start), "end": list(end), "altitude": ALT, "step": 10.0, "battery": 20.0,
                "samples_per_step": 4},
        "channel": ch,
        "nodes": [{"position": list(p), "known": i == 0} for i, p in enumerate(nodes)],
    }


def scene(tmp_path, **kw):
    (tmp_path / "city.json").write_text(json.dumps({"name": "asym", "size": list(SIZE), "buildings": [
        dict(zip(("x_min", "y_min", "x_max", "y_max", "height"), b)) for b in kw.pop("buildings", (B1, B2))]}))
    return scenario_from_dict(scene_dict(**kw), origin="asym", base=tmp_path)


def _city(*boxes, size=SIZE):
    return City("asym", size, np.array(boxes, dtype=float).reshape(-1, 5))


# ---- line of sight ----------------------------------------------------------------------------------
# Two more boxes past the map's edges: B3 beyond the south edge (y < 0), B4 beyond the east edge (x > 90).
B3 = (60.0, -8.0, 75.0, -2.0, 25.0)
B4 = (95.0, 20.0, 100.0, 30.0, 25.0)
# (node, UAV point, LoS) worked out by hand (see each comment); most flip if x and y are swapped.
HAND_LOS = [
    ((60.0, 5.0, 0.0), (60.0, 40.0, 30.0), False),   # B1: x = 60 in (50, 70); at y = 10, z = 30 * 5/35 = 4.3 < 20
    ((20.0, 17.0, 0.0), (85.0, 17.0, 30.0), False),  # B1: y = 17 in (10, 25); at x = 50, z = 30 * 30/65 = 13.8 < 20
    ((20.0, 17.0, 0.0), (85.0, 17.0, 60.0), True),   # at x = 50, z = 60 * 30/65 = 27.7 > 20, rising: over the roof
    ((45.0, 30.0, 0.0), (75.0, 5.0, 30.0), False),   # B1 for t in (0.2, 2/3) (x: (1/6, 5/6), y: (0.2, 0.8), z < 2/3)
    ((50.0, 5.0, 0.0), (50.0, 40.0, 30.0), True),    # runs in B1's wall plane x = 50: touching is LoS
    ((17.0, 55.0, 0.0), (17.0, 65.0, 30.0), True),   # where B1 would stand with x and y swapped
    ((40.0, 30.0, 0.0), (60.0, 50.0, 30.0), True),   # y >= 30 > 25 all along
    ((75.0, 20.0, 1.5), (45.0, 20.0, 30.0), False),  # B1, x decreasing: at x = 70, z = 1.5 + 28.5/6 = 6.25 < 20
    ((8.0, 20.0, 1.5), (8.0, 45.0, 5.0), False),     # through B2 (x = 8 in (5, 12), z <= 5 < 8)
    ((67.0, -12.0, 0.0), (67.0, 20.0, 30.0), False),  # over B1 (z >= 20.6 for y >= 10), into B3: z(-2) = 9.4 < 25
    ((105.0, 25.0, 0.0), (80.0, 25.0, 30.0), False),  # B4: y = 25 in (20, 30), z(95) = 12 < 25
    ((105.0, 35.0, 0.0), (80.0, 35.0, 30.0), True),   # beside B4 (y = 35 > 30)
]


@pytest.mark.parametrize("transposed", [False, True])
@pytest.mark.parametrize("cell", [None, 7.0])
def test_los_of_hand_segments_on_an_asymmetric_scene(cell, transposed):
    """The hand cases on the scene, and on its mirror image under x <-> y (same answers): a wide and a tall map."""
    # catches: geometry.py LosIndex `c = iy * ncx + ix` -> `ix * ncy + iy`, `iy0 = ... boxes[:, 0]`; los_reference
    # `lo = np.stack([boxes[:, 1], boxes[:, 0], ...])`, `hi = np.stack([boxes[:, 3], boxes[:, 2], ...])`; _hits_box
    # `(ay, dy, y0, y1)` -> `(ay, dy, x0, x1)`
    boxes = np.array([B1, B2, B3, B4])
    a = np.array([s[0] for s in HAND_LOS])
    b = np.array([s[1] for s in HAND_LOS])
    size = SIZE
    if transposed:
        boxes, a, b, size = boxes[:, [1, 0, 3, 2, 4]], a[:, [1, 0, 2]], b[:, [1, 0, 2]], SIZE[::-1]
    city = _city(*boxes, size=size)
    want = np.array([s[2] for s in HAND_LOS])
    np.testing.assert_array_equal(LosIndex(city, cell).los(a, b), want)
    np.testing.assert_array_equal(LosIndex(city, cell).los(b, a), want)
    np.testing.assert_array_equal(los_reference(city.boxes, a, b), want)


def _definite_los(boxes, a, b, shell=0.1, n=6001):
    """Brute force by dense sampling of each segment: +1 surely LoS (no sample inside any box grown by
    ``shell``), -1 surely NLoS (a sample inside a box shrunk by ``shell``), 0 undecided. Sound when the
    sample spacing is below ``shell``."""
    t = np.linspace(0.0, 1.0, n)
    out = np.zeros(len(a), dtype=int)
    lo = np.column_stack([boxes[:, :2], np.zeros(len(boxes))])
    hi = boxes[:, [2, 3, 4]]
    for i, (p, q) in enumerate(zip(a, b)):
        assert np.linalg.norm(q - p) / (n - 1) < shell
        pts = p + t[:, None] * (q - p)
        def hit(g):
            return ((pts[:, None, :] > lo[None] - g) & (pts[:, None, :] < hi[None] + g)).all(axis=2).any()
        out[i] = -1 if hit(-shell) else (1 if not hit(shell) else 0)
    return out


def test_world_los_table_matches_brute_force_on_the_asymmetric_lattice(tmp_path):
    # catches the same one-line axis bugs as above, through the world's (U, K) table; also world.py
    # `uav = np.column_stack([self.points_xy[:, ::-1], ...])`-style swaps of the sample points
    sc = scene(tmp_path)
    w = sc.world()
    uav = np.column_stack([w.points_xy, np.full(len(w.points_xy), ALT)])
    nodes = np.column_stack([np.array(NODES), np.full(3, 1.5)])
    a = np.repeat(nodes[None], len(uav), axis=0).reshape(-1, 3)
    b = np.repeat(uav[:, None], 3, axis=1).reshape(-1, 3)
    sure = _definite_los(np.array([B1, B2]), a, b).reshape(len(uav), 3)
    assert (sure == -1).sum() > 250 and (sure == 1).sum() > 750 and (sure == 0).sum() < 20  # 1116 links
    decided = sure != 0
    np.testing.assert_array_equal(w.los[decided], sure[decided] == 1)
    np.testing.assert_array_equal(LosIndex(sc.city, 3.0).los_matrix(uav, nodes)[decided], sure[decided] == 1)


@pytest.mark.parametrize("transposed", [False, True])
def test_los_of_random_diagonal_segments_with_boxes_past_the_edges(transposed):
    """Seeded diagonal segments over and around the map (the grid walk's crossings in x and y interleave)
    against the brute force, on the wide scene with B3 and B4 past its edges and on its mirror image."""
    # catches: geometry.py LosIndex `tmy = ((iy + 1) * cs + oy - ay) / dy` -> `... + ox - ay` (oy = -8 != ox = 0 here),
    # `self.ncy = max(1, int(np.ceil((ex - ox) / cell)))` (too few rows on the tall mirror image), `oy = min(0.0,
    # float(boxes[:, 0].min()))`, `ex = max(float(lx), ...)` -> `float(lx)`, `ey = max(float(ly), ...)` -> `float(lx)`
    # (all five pass the hand cases above: boxes past the grid are clipped into its edge cells)
    rng = np.random.default_rng(7)
    n = 400
    a = np.column_stack([rng.uniform(-10, 105, n), rng.uniform(-15, 60, n), np.zeros(n)])
    b = np.column_stack([rng.uniform(-10, 105, n), rng.uniform(-15, 60, n), np.full(n, ALT)])
    boxes = np.array([B1, B2, B3, B4])
    sure = _definite_los(boxes, a, b, n=12001)
    size = SIZE
    if transposed:
        boxes, a, b, size = boxes[:, [1, 0, 3, 2, 4]], a[:, [1, 0, 2]], b[:, [1, 0, 2]], SIZE[::-1]
    assert (sure == -1).sum() > 40 and (sure == 1).sum() > 200
    decided = sure != 0
    for cell in (None, 7.0, 3.0):
        got = LosIndex(_city(*boxes, size=size), cell).los(a, b)
        np.testing.assert_array_equal(got[decided], sure[decided] == 1, err_msg=f"cell {cell}")


# ---- lattice and sample points: metres vs cells ------------------------------------------------------
def test_lattice_positions_and_sample_points_in_metres(tmp_path):
    # catches: world.py `np.asarray(lat.start) + keys * lat.step` (sample spacing taken as the step),
    # `keys * (lat.step / S)` -> `keys / S`, `lat.ij[:, None, None, :] * S` -> `lat.ij[...]` (cells vs sub-cells),
    # Lattice `j0, j1 = -int(np.floor(sy / c ...` -> `sx / c`
    sc = scene(tmp_path)
    w = sc.world()
    lat = w.lattice
    assert lat.shape == (10, 6)  # x in {0, ..., 90}, y in {0, ..., 50}
    assert lat.positions[0].tolist() == [0.0, 0.0] and lat.positions[-1].tolist() == [90.0, 50.0]
    p = lat.index((60.0, 20.0))
    assert p == 6 * 6 + 2 and lat.positions[p].tolist() == [60.0, 20.0]
    assert lat.start_index == 2 * 6 + 1 and lat.end_index == 8 * 6 + 4
    # right (+x) from (60, 20): samples at 62.5, 65, 67.5, 70; up (+y): 22.5 ... 30
    np.testing.assert_allclose(w.points_xy[w.point_index[p, 1]], [[62.5, 20], [65, 20], [67.5, 20], [70, 20]])
    np.testing.assert_allclose(w.points_xy[w.point_index[p, 3]], [[60, 22.5], [60, 25], [60, 27.5], [60, 30]])
    np.testing.assert_allclose(w.points_xy[w.point_index[p, 0]], [[60, 20]] * 4)  # hover: the cell itself
    assert len(w.points_xy) == 37 * 6 + 10 * 15  # every 2.5 m along the 6 rows of y and the 10 columns of x


# ---- city mesh --------------------------------------------------------------------------------------
def _faces_by_plane(v, f):
    """{(axis, +1/-1, plane coordinate): total area} of the mesh's triangles, from their outward normals."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    out: dict = {}
    for tri, n in zip(a, cross):
        ax = int(np.argmax(np.abs(n)))
        assert np.count_nonzero(n) == 1  # axis-aligned
        key = (ax, int(np.sign(n[ax])), float(tri[ax]))
        out[key] = out.get(key, 0.0) + 0.5 * float(np.abs(n[ax]))
    return out


def test_mesh_vertices_are_the_box_corners_and_faces_lie_on_their_planes():
    # catches: city_mesh.py `_OTHER_AXES = {0: (1, 2), 1: (0, 2), ...}` (wrong winding), `grids = (np.unique(
    # np.r_[b[:, 1], b[:, 3]]), ...` (x and y grids swapped), `q[:, 2, v] = hi_v` dropped, `if sign == -1:`
    v, f = city_mesh(_city(B1, B2))
    corners = {(x, y, z) for x0, y0, x1, y1, h in (B1, B2) for x in (x0, x1) for y in (y0, y1) for z in (0.0, h)}
    assert {tuple(map(float, p)) for p in v} == corners and len(v) == 16
    assert len(f) == 20  # 5 faces (no bottom) of 2 triangles per box
    assert _faces_by_plane(v, f) == pytest.approx({
        (0, 1, 70.0): 15 * 20, (0, -1, 50.0): 15 * 20, (1, 1, 25.0): 20 * 20, (1, -1, 10.0): 20 * 20,
        (2, 1, 20.0): 20 * 15,
        (0, 1, 12.0): 18 * 8, (0, -1, 5.0): 18 * 8, (1, 1, 48.0): 7 * 8, (1, -1, 30.0): 7 * 8, (2, 1, 8.0): 7 * 18})


def test_mesh_of_an_l_shaped_union_by_hand():
    # catches: city_mesh.py `& ((mids[1] > y0) & ...` -> `(mids[1] > x0)` (the union cut on the wrong grid); two boxes overlapping on [62, 70] x [18, 25]: no face inside, walls split at the overlap
    v, f = city_mesh(_city((50.0, 10.0, 70.0, 25.0, 20.0), (62.0, 18.0, 85.0, 30.0, 20.0)))
    assert _faces_by_plane(v, f) == pytest.approx({
        (0, 1, 70.0): 8 * 20, (0, 1, 85.0): 12 * 20, (0, -1, 50.0): 15 * 20, (0, -1, 62.0): 5 * 20,
        (1, 1, 25.0): 12 * 20, (1, 1, 30.0): 23 * 20, (1, -1, 10.0): 20 * 20, (1, -1, 18.0): 15 * 20,
        (2, 1, 20.0): 20 * 15 + 23 * 12 - 8 * 7})


def test_ground_plane_covers_the_map_and_boxes_past_its_edge():
    # catches: city_mesh.py ground_mesh `m = min(lx, ly)`, `y1 = max(lx, ...)`, `y0 = min(0.0, float(b[:, 0].min()))`
    v, f = ground_mesh(_city(B1, (80.0, -5.0, 95.0, 10.0, 5.0)))
    np.testing.assert_array_equal(v, [[-90, -95, 0], [185, -95, 0], [185, 140, 0], [-90, 140, 0]])
    assert np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2].min() > 0  # faces up


# ---- map observation ----------------------------------------------------------------------------------
def _cover(cx, cy, side=10.0):
    """Hand formula: footprint fraction and mean roof height (x area) of the cell centred at (cx, cy)
    (side ``side``, clipped to the map); B1 and B2 never share a cell here, so overlaps just add."""
    x0, x1 = max(cx - side / 2, 0.0), min(cx + side / 2, SIZE[0])
    y0, y1 = max(cy - side / 2, 0.0), min(cy + side / 2, SIZE[1])
    area, cov, hgt = (x1 - x0) * (y1 - y0), 0.0, 0.0
    for bx0, by0, bx1, by1, h in (B1, B2):
        o = max(0.0, min(x1, bx1) - max(x0, bx0)) * max(0.0, min(y1, by1) - max(y0, by0))
        cov, hgt = cov + o / area, hgt + o * h / area
    return cov, hgt


def test_map_layers_on_the_asymmetric_lattice_by_hand(tmp_path):
    # catches: map_obs.py `building_summary(city, lat.positions, lat.step)` -> `..., 1.0)` or `lat.step / 2`
    # (cells in metres), `out["heights"] = mean_h` (no / altitude), `x0, x1 = max(cx - side / 2, 0.0), min(cx +
    # side / 2, ly)` (wrong axis clip), `.reshape(nx, ny)` -> `.reshape(ny, nx).T`
    sc = scene(tmp_path)
    w = sc.world()
    maps, pad = map_layers(w, sc.city, ("buildings", "heights", "start", "end"))
    assert maps.shape == (4, 10, 6) and pad.tolist() == [1, 1, 0, 0]
    for i in range(10):
        for j in range(6):
            cov, hgt = _cover(10.0 * i, 10.0 * j)
            assert maps[0, i, j] == pytest.approx(cov, abs=1e-6), (i, j)
            assert maps[1, i, j] == pytest.approx(hgt / ALT, abs=1e-6), (i, j)
    # a few cells worked out fully by hand
    assert maps[0, 6, 2] == 1.0 and maps[1, 6, 2] == pytest.approx(20 / 30)  # (60, 20): inside B1
    assert maps[0, 5, 1] == pytest.approx(0.25)   # (50, 10): [50, 55] x [10, 15] of 100 m^2
    assert maps[0, 1, 4] == pytest.approx(0.7)    # (10, 40): [5, 12] x [35, 45]
    assert maps[0, 1, 5] == pytest.approx(21 / 50)  # (10, 50): cell clipped to [5, 15] x [45, 50]
    assert maps[2, 2, 1] == 1 and maps[2].sum() == 1 and maps[3, 8, 4] == 1 and maps[3].sum() == 1


def test_map_observation_decodes_cells_and_centres_the_local_map(tmp_path):
    # catches: map_obs.py `ij = np.rint((xy - self.origin) / self.step)` -> `np.rint(xy - self.origin)`,
    # `np.clip(ij[..., 0], 0, self.nx - 1) * self.ny + ...` -> `* self.nx`, `xy = obs[..., :2] * self.size[::-1]`,
    # local_maps returning each crop transposed (`.transpose(0, 2, 1)`)
    sc = scene(tmp_path)
    w = sc.world()
    mo = MapObservation(w, sc.city, ("buildings", "start"), local_size=3, global_scaling=3)
    xs, ys = np.meshgrid(np.arange(10) * 10.0, np.arange(6) * 10.0, indexing="ij")
    obs = np.column_stack([xs.ravel() / 90.0, ys.ravel() / 50.0, np.full(60, 0.5)])
    enc = mo(obs)
    np.testing.assert_array_equal(enc[:, 0], np.arange(60))  # p = i * 6 + j, i along x
    p = 6 * 6 + 2  # (60, 20)
    assert mo.cell(np.array([60.0 / 90, 20.0 / 50, 1.0])) == p
    np.testing.assert_allclose(mo.local[p, 0], [[0.25, 0.5, 0.0], [0.5, 1.0, 0.0], [0.25, 0.5, 0.0]], atol=1e-6)
    np.testing.assert_allclose(mo.local[0, 0], [[1, 1, 1], [1, 0, 0], [1, 0, 0]], atol=1e-6)  # (0, 0): pad 1


# ---- ray-traced grid and transmitter: metres vs cells -------------------------------------------------
def test_radio_map_grid_in_metres_with_cell_2_5_m(tmp_path):
    # catches: scenario_spec.py `uav.step / uav.samples_per_step` -> `uav.step`; raytracing.py margin_cells
    # `3.0 * smoothing_m / cell` -> `3.0 * smoothing_m` (metres as cells), RadioMapGrid.covering
    # `origin = (float(anchor[0] + cell * lo[0]), float(anchor[1] + cell * lo[0]))`, `... + lo[1]` without `cell *`,
    # fractional_index `(p[:, 1] - self.origin[1]) / self.cell` -> `... - self.origin[0]`
    sc = scene(tmp_path, raytracing={"ground": False})  # default smoothing 5 m, default cell step / S
    ch = sc.channel
    assert ch.cell_size == 2.5 and ch.anchor == (20.0, 10.0)
    assert margin_cells(5.0, 2.5) == 7 and margin_cells(2.0, 2.5) == 4  # ceil(6) + 1, ceil(2.4) + 1
    lat_points = np.array([[0.0, 0.0, ALT], [90.0, 50.0, ALT], [37.5, 12.5, ALT]])
    g = ch.grid_for(lat_points)
    # x: (0 - 20) / 2.5 = -8 -> -8 - 7 = -15 -> 20 - 37.5; (90 - 20) / 2.5 = 28 -> 35: 51 cells
    # y: (0 - 10) / 2.5 = -4 -> -11 -> 10 - 27.5; (50 - 10) / 2.5 = 16 -> 23: 35 cells
    assert g.origin == (-17.5, -17.5) and g.cell == 2.5 and g.shape == (51, 35) and g.altitude == ALT
    np.testing.assert_allclose(g.fractional_index(np.array([[37.5, 12.5], [0.0, 50.0], [1.25, 0.0]])),
                               [[22, 7, 7.5], [12, 27, 7]])
    # an origin that differs in x and y: x (5 - 20) / 2.5 = -6 -> -8, y (12.5 - 10) / 2.5 = 1 -> -1; 30 - -8, 18 - -1
    g3 = RadioMapGrid.covering(np.array([[5.0, 12.5], [90.0, 50.0]]), (20.0, 10.0), 2.5, ALT, 2)
    assert g3.origin == (0.0, 7.5) and g3.shape == (39, 20)
    np.testing.assert_allclose(g3.fractional_index(np.array([[37.5, 12.5], [5.0, 50.0]])), [[15, 2], [2, 17]])
    g2 = RadioMapGrid.covering(np.array([[0.0, 0.0], [90.0, 50.0]]), (20.0, 10.0), 2.5, ALT, 1)
    assert g2.origin == (-2.5, -2.5) and g2.shape == (39, 23)  # -9 ... 29, -5 ... 17


def test_transmitter_is_nudged_out_of_the_wall_it_stands_on():
    # catches: raytracing.py transmitter_position `for axis, lo, hi in ((0, x0, x1), (1, x0, x1))`,
    # `p[axis] = hi - WALL_NUDGE_M`, `if p[2] >= h or not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1)` -> `... p[1] <= x1`
    city = _city(B1)
    np.testing.assert_allclose(transmitter_position(city, [70.0, 17.0, 1.5]), [70.01, 17.0, 1.5])  # east wall
    np.testing.assert_allclose(transmitter_position(city, [60.0, 10.0, 1.5]), [60.0, 9.99, 1.5])   # south wall
    np.testing.assert_allclose(transmitter_position(city, [50.0, 25.0, 1.5]), [49.99, 25.01, 1.5])  # NW corner
    np.testing.assert_allclose(transmitter_position(city, [60.0, 25.0, 20.0]), [60.0, 25.0, 20.0])  # on the roof
    np.testing.assert_allclose(transmitter_position(city, [25.0, 60.0, 1.5]), [25.0, 60.0, 1.5])  # B1 swapped
    np.testing.assert_allclose(transmitter_position(city, [50.0, 40.0, 1.5]), [50.0, 40.0, 1.5])  # past y_max = 25


def test_gain_table_reads_ground_distance_in_metres():
    # catches: learn/gain_table.py `_locate` `np.asarray(ground) / self.step` -> `np.asarray(ground)` (metres as
    # grid steps), `x - i` -> `x - i - 1`, `max_ground = self.values.shape[1] - 1` (cells, not metres)
    step = 2.5
    g = np.arange(9) * step  # 0 ... 20 m
    table = GainTable(step, np.stack([-2.0 * g, 100.0 - g]), height=28.5, log_distance=np.log10(np.hypot(g, 28.5)))
    assert table.max_ground == 20.0
    nlos, los = table.both(np.array([0.0, 7.5, 8.75, 20.0, 30.0]))
    np.testing.assert_allclose(nlos, [0.0, -15.0, -17.5, -40.0, -40.0])  # linear, clamped beyond 20 m
    np.testing.assert_allclose(los, [100.0, 92.5, 91.25, 80.0, 80.0])
    np.testing.assert_allclose(table(np.array([7.5, 7.5]), np.array([True, False])), [92.5, -15.0])
    _, _, logd = table.with_log_distance(np.array([5.0]))
    assert logd[0] == pytest.approx(math.log10(math.hypot(5.0, 28.5)))


# ---- ray tracing through Sionna: where the wall reflection lands ----------------------------------------


def _lit(px, py):
    """Whether the UAV point (px, py, 30) receives the node's reflection off B1's west wall (x = 50, y in
    [10, 25], z in [0, 20]), node at (30, 17, 1.5): image method, image at (70, 17, 1.5)."""
    with np.errstate(divide="ignore"):
        t = 20.0 / (70.0 - px)  # where the image -> UAV segment crosses x = 50
    return (px < 50.0) & (1.5 + 28.5 * t < 20.0) & (np.abs(17.0 + t * (py - 17.0) - 17.5) < 7.5)


def test_a_wall_reflection_lands_where_the_image_method_says(tmp_path, private_cache):
    """One specular bounce only (no ground, no diffraction, depth 1, no smoothing): a radio-map cell holds
    power exactly where the node's image across B1's west wall sees it through the wall's face. Cells
    wholly inside that region (hand-computed) must hold reflected power; cells well away from it none
    (the gain is then the LoS ray alone, or the floor)."""
    # catches: raytracing.py `out[k] = gain[0].T` -> `gain[0].T[::-1]` (a map read mirrored in x), `center =
    # mi.Point3f(grid.origin[1] + ..., grid.origin[0] + ...)` (refused by the cell centre check), the transmitter
    # placed at (y, x), link_gains_db `map_coordinates(m, idx[::-1], ...)`, `idx = grid.fractional_index(uav_xyz[:,
    # 1::-1])`, build_scene dropping the buildings, `los_ray` added where NLoS (`np.where(los, ...)` -> `los_ray`)
    # lattice x in {5, ..., 85}, y in {0, ..., 50}: the radio map's origin (2.5, -2.5) differs in x and y
    sc = scene(tmp_path, buildings=(B1,), nodes=((30.0, 17.0),), start=(25.0, 10.0), end=(85.0, 40.0),
               raytracing={"ground": False, "diffraction": False, "max_depth": 1, "smoothing_m": 0.0,
                           "samples": 1_000_000, "floor_db": -170.0})
    w = sc.world()
    xy = w.points_xy
    d = np.linalg.norm(np.column_stack([xy, np.full(len(xy), ALT)]) - [30.0, 17.0, 1.5], axis=1)
    los_ray = (299_792_458.0 / 2.4e9 / (4 * math.pi * d)) ** 2
    got = 10 ** (w.mean_gain_db[:, 0] / 10)
    h = 1.25  # half a cell
    corners = [_lit(xy[:, 0] + sx * h, xy[:, 1] + sy * h) for sx in (-1, 1) for sy in (-1, 1)]
    lit = np.all(corners, axis=0)  # the region is convex: four lit corners, lit cell
    off = np.linspace(-h - 1.0, h + 1.0, 9)
    dark = ~np.any([_lit(xy[:, 0] + u, xy[:, 1] + v) for u in off for v in off], axis=0)
    assert lit.sum() > 20 and dark.sum() > 200
    los = w.los[:, 0]
    assert los[lit].all()
    excess = (got - np.where(los, los_ray, 0.0)) / los_ray
    assert excess[lit].min() > 0.01  # reflected power, relative to free space at that point
    dl, dn = dark & los, dark & ~los
    assert dl.sum() > 100 and dn.sum() > 20
    np.testing.assert_allclose(w.mean_gain_db[dl, 0], 10 * np.log10(los_ray[dl]), atol=1e-6)
    np.testing.assert_array_equal(w.mean_gain_db[dn, 0], -170.0)
