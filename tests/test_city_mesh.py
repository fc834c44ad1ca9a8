"""The ray tracer's city mesh: the boundary of the union of the boxes, outward, conforming (no Sionna needed).

References: unit-voxel counts of integer boxes (exact union volume and exposed area), and the
divergence theorem on the mesh (volume = integral of z n_z over the surface; the missing bottom faces lie at
z = 0 and contribute nothing).
"""

from collections import Counter

import numpy as np
import pytest

from skyharvest.city import City, builtin_city
from skyharvest.city_mesh import box_clusters, city_mesh, ground_mesh


def _city(boxes, size=(30.0, 30.0)):
    return City("t", size, np.array(boxes, dtype=float).reshape(-1, 5))


def _voxels(boxes, n=30, h=12):
    solid = np.zeros((n, n, h), dtype=bool)
    for x0, y0, x1, y1, z in np.asarray(boxes, dtype=int):
        solid[x0:x1, y0:y1, :z] = True
    return solid


def _exposed_area(solid):
    """Unit faces between solid and air, the z = 0 floor excluded (the mesh has no bottom)."""
    p = np.pad(solid, 1).astype(int)
    area = 0
    for ax in range(3):
        d = np.abs(np.diff(p, axis=ax))
        if ax == 2:
            d = d[:, :, 1:]  # the plane between padding and z-layer 0 is the ground
        area += d.sum()
    return area


def _mesh_stats(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    centroid_z = (a[:, 2] + b[:, 2] + c[:, 2]) / 3
    volume = (centroid_z * 0.5 * cross[:, 2]).sum()  # z n_z dA is exact for flat triangles (z linear)
    return area.sum(), volume


@pytest.mark.parametrize("seed", range(6))
def test_mesh_encloses_exactly_the_union(seed):
    rng = np.random.default_rng(seed)
    boxes = []
    for _ in range(8):  # overlapping, touching and nested boxes on integer coordinates
        x0, y0 = rng.integers(0, 24, 2)
        w, d = rng.integers(1, 7, 2)
        boxes.append([x0, y0, x0 + w, y0 + d, rng.integers(1, 12)])
    v, f = city_mesh(_city(boxes))
    solid = _voxels(boxes)
    area, volume = _mesh_stats(v, f)
    assert volume == pytest.approx(solid.sum(), abs=1e-9)  # > 0 also means outward winding
    assert area == pytest.approx(_exposed_area(solid), abs=1e-9)  # no inner or doubled walls


def test_every_triangle_faces_outwards():
    boxes = [[0, 0, 10, 10, 8], [5, 5, 15, 12, 4], [15, 0, 20, 5, 6], [2, 2, 4, 4, 11]]
    city = _city(boxes)
    v, f = city_mesh(city)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    centre = (a + b + c) / 3
    eps = 1e-3

    def solid(p):
        x, y, z = p[:, 0:1], p[:, 1:2], p[:, 2:3]
        bb = np.asarray(boxes, dtype=float)
        return ((x > bb[:, 0]) & (x < bb[:, 2]) & (y > bb[:, 1]) & (y < bb[:, 3]) & (z > 0) & (z < bb[:, 4])).any(1)

    assert solid(centre - eps * n).all()
    assert not solid(centre + eps * n).any()


def test_mesh_is_conforming_so_edges_are_wedges():
    """Every edge above the ground is used once in each direction (closed oriented surface, shared vertices):
    a roof edge where a lower building abuts is split where the walls meet, not left as a T-junction."""
    boxes = [[0, 0, 10, 10, 8], [10, 2, 16, 7, 5], [3, 3, 6, 6, 11]]
    v, f = city_mesh(_city(boxes))
    directed = Counter()
    for tri in f:
        for i in range(3):
            directed[(tri[i], tri[(i + 1) % 3])] += 1
    assert max(directed.values()) == 1
    for (a, b) in directed:
        if v[a, 2] == 0 and v[b, 2] == 0:
            continue  # the bottom rim, open onto the ground
        assert (b, a) in directed, (v[a], v[b])


def test_clusters_group_touching_boxes_only():
    boxes = [[0, 0, 2, 2, 1], [2, 0, 4, 2, 1], [10, 10, 12, 12, 1], [11, 11, 13, 13, 1], [20, 20, 21, 21, 1]]
    groups = sorted(sorted(g.tolist()) for g in box_clusters(np.array(boxes, dtype=float)))
    assert groups == [[0, 1], [2, 3], [4]]


def test_empty_city_and_ground_plane():
    v, f = city_mesh(_city([]))
    assert v.shape == (0, 3) and f.shape == (0, 3)
    gv, gf = ground_mesh(_city([], size=(100.0, 50.0)), margin=10.0)
    assert gv[:, 2].max() == 0 and gv[:, 0].min() == -10 and gv[:, 1].max() == 60
    n = np.cross(gv[gf[0, 1]] - gv[gf[0, 0]], gv[gf[0, 2]] - gv[gf[0, 0]])
    assert n[2] > 0  # faces up


def test_eurecom_mesh_volume_matches_a_fine_sampling():
    """The 186 buildings (484 overlapping pairs): mesh volume against Monte Carlo over the union."""
    city = builtin_city("eurecom-urban-600x800")
    v, f = city_mesh(city)
    _, volume = _mesh_stats(v, f)
    rng = np.random.default_rng(0)
    b = city.boxes
    n = 400_000
    p = rng.uniform([b[:, 0].min(), b[:, 1].min(), 0], [b[:, 2].max(), b[:, 3].max(), b[:, 4].max()], (n, 3))
    inside = np.zeros(n, dtype=bool)
    for x0, y0, x1, y1, h in b:
        inside |= (p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1) & (p[:, 2] < h)
    span = np.prod([b[:, 2].max() - b[:, 0].min(), b[:, 3].max() - b[:, 1].min(), b[:, 4].max()])
    frac = inside.mean()
    mc, sd = span * frac, span * np.sqrt(frac * (1 - frac) / n)
    assert abs(volume - mc) < 4 * sd
    naive = ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) * b[:, 4]).sum()
    assert naive > volume + 10 * sd  # overlaps are really there: summing boxes would count them twice


def _area_by_normal(v, f):
    """Total triangle area per outward axis direction ('+x', '-y', ...), computed from the triangles."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    out = Counter()
    for n in cross:
        ax = int(np.argmax(np.abs(n)))
        out[("+" if n[ax] > 0 else "-") + "xyz"[ax]] += 0.5 * float(np.linalg.norm(n))
    return out


def test_walls_of_a_non_square_box_face_their_own_axes():
    """A 10 m (x) by 4 m (y) by 7 m box at (2, 1) on a 40 x 15 map: walls facing x are 4 x 7, facing y 10 x 7;
    a mesher reading x for y gives 10 x 7 on the x walls and fails here."""
    v, f = city_mesh(_city([[2, 1, 12, 5, 7]], size=(40.0, 15.0)))
    areas = _area_by_normal(v, f)
    assert areas == pytest.approx({"+x": 28.0, "-x": 28.0, "+y": 70.0, "-y": 70.0, "+z": 40.0})
    assert v[:, 0].min() == 2 and v[:, 0].max() == 12 and v[:, 1].min() == 1 and v[:, 1].max() == 5
    gv, _ = ground_mesh(_city([[2, 1, 12, 5, 7]], size=(40.0, 15.0)), margin=3.0)
    assert (gv[:, 0].min(), gv[:, 0].max(), gv[:, 1].min(), gv[:, 1].max()) == (-3, 43, -3, 18)


def test_an_l_shaped_cluster_of_unequal_heights():
    # a 6 x 2 x 5 bar along x, and a 2 x 4 x 3 bar along y on its east end: the lower roof meets the wall
    boxes = [[0, 0, 6, 2, 5], [4, 2, 6, 6, 3]]
    v, f = city_mesh(_city(boxes, size=(8.0, 7.0)))
    areas = _area_by_normal(v, f)
    # +y: the bar's north wall west of the L (4 x 5), its part above the low roof (2 x 2), the low bar's end (2 x 3)
    assert areas == pytest.approx({"-y": 6 * 5, "+y": 4 * 5 + 2 * 2 + 2 * 3, "-x": 2 * 5 + 4 * 3,
                                   "+x": 2 * 5 + 4 * 3, "+z": 12 + 8})


def test_large_cities_cluster_through_the_r_tree_as_the_dense_comparison_does(monkeypatch):
    import skyharvest.city_mesh as cm

    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 2000, (3000, 2)) * [1.0, 0.4]  # a non-square map: 2000 x 800
    wd = rng.integers(1, 30, (3000, 2))
    boxes = np.column_stack([xy, xy + wd, rng.uniform(3, 30, 3000)])
    boxes[:5, :4] = [[0, 0, 10, 10], [10, 10, 20, 20], [30, 0, 40, 10], [40, 0, 50, 10], [60, 0, 70, 10]]  # corner,
    # edge and separate contacts (the closed footprints: a shared corner joins a cluster)
    via_tree = sorted(tuple(g.tolist()) for g in box_clusters(boxes))
    monkeypatch.setattr(cm, "_DENSE", 10**9)
    dense = sorted(tuple(g.tolist()) for g in box_clusters(boxes))
    assert via_tree == dense and len(dense) > 100
    assert any({0, 1} <= set(g) for g in dense) and any({2, 3} <= set(g) for g in dense)


def test_a_cluster_too_big_to_grid_is_refused_in_one_line(monkeypatch):
    from skyharvest import limits
    from skyharvest.errors import ScenarioError

    # ten overlapping boxes of distinct heights: grids of 20 x, 20 y and 11 z coordinates -> 19 * 19 * 10 cells
    boxes = [[i, i, 20 + i, 20 + i, 1 + i] for i in range(10)]
    monkeypatch.setattr(limits, "MAX_MESH_CELLS", 19 * 19 * 10 - 1)
    with pytest.raises(ScenarioError, match=r"^city mesh: a cluster of 10 touching buildings needs 3610 grid cells"):
        city_mesh(_city(boxes, size=(40.0, 40.0)))
    monkeypatch.setattr(limits, "MAX_MESH_CELLS", 19 * 19 * 10)
    city_mesh(_city(boxes, size=(40.0, 40.0)))
