"""The city as a triangle mesh for ray tracing: the boundary surface of the union of its boxes.

The city is the union of solid boxes (docs/model.md section 3), and boxes overlap (the EURECOM city has 484
overlapping pairs). Writing every box's six faces would leave walls inside other buildings and
doubled coplanar walls, which a ray tracer reflects off. So each cluster of touching or overlapping
boxes is cut on the grid of its own x, y and z coordinates, cells are marked solid or air, and a face
is emitted wherever solid meets air. Every emitted face is one grid-cell face, so two faces meeting
at an edge share its two vertices: the mesh is conforming, and a ray tracer sees each roof edge and
building corner as a wedge (diffraction needs adjacent faces that share an edge). Bottom faces
(z = 0) are left out: they lie on the ground. Triangles wind counter-clockwise seen from outside
(outward normals).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from . import limits
from .city import City
from .errors import ScenarioError

# For an axis a, the two other axes (u, v) with (u, v, a) right-handed: e_u x e_v = e_a.
_OTHER_AXES = {0: (1, 2), 1: (2, 0), 2: (0, 1)}


_DENSE = 2_000  # up to this many boxes, touching pairs come from one dense comparison
_MAX_PAIRS = 50_000_000  # touching pairs of a city (a crafted pile of overlapping boxes is refused)


def _touching_pairs(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) of boxes whose closed footprints meet: a dense comparison for a small city, an
    R-tree (memory in pairs, not boxes squared) for a large one."""
    if len(b) <= _DENSE:
        touch = ((b[:, None, 0] <= b[None, :, 2]) & (b[None, :, 0] <= b[:, None, 2])
                 & (b[:, None, 1] <= b[None, :, 3]) & (b[None, :, 1] <= b[:, None, 3]))
        return np.nonzero(touch)
    import shapely

    geoms = shapely.box(b[:, 0], b[:, 1], b[:, 2], b[:, 3])
    tree = shapely.STRtree(geoms)
    ii, jj, total = [], [], 0
    for lo in range(0, len(b), 10_000):
        q, j = tree.query(geoms[lo:lo + 10_000], predicate="intersects")
        total += len(q)
        if total > _MAX_PAIRS:
            raise ScenarioError(f"city mesh: more than {_MAX_PAIRS} pairs of touching buildings")
        ii.append(q + lo)
        jj.append(j)
    return np.concatenate(ii), np.concatenate(jj)


def box_clusters(boxes: np.ndarray) -> list[np.ndarray]:
    """Indices of boxes grouped by touching or overlapping footprints (connected components)."""
    b = np.asarray(boxes, dtype=float).reshape(-1, 5)
    if len(b) == 0:
        return []
    i, j = _touching_pairs(b)
    graph = csr_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(len(b), len(b)))
    n, label = connected_components(graph, directed=False)
    order = np.argsort(label, kind="stable")
    return np.split(order, np.cumsum(np.bincount(label, minlength=n))[:-1])


def _cluster_quads(b: np.ndarray) -> np.ndarray:
    """(Q, 4, 3) boundary quads of the union of the boxes b, outward winding, ground faces left out."""
    grids = (np.unique(np.r_[b[:, 0], b[:, 2]]), np.unique(np.r_[b[:, 1], b[:, 3]]),
             np.unique(np.r_[0.0, b[:, 4]]))
    shape = tuple(len(g) - 1 for g in grids)
    cells = math.prod(shape)
    if cells > limits.MAX_MESH_CELLS:
        raise ScenarioError(f"city mesh: a cluster of {len(b)} touching buildings needs {cells} grid cells, over "
                            f"the limit of {limits.MAX_MESH_CELLS}")
    solid = np.zeros(shape, dtype=bool)
    # The grids hold every box coordinate exactly, so a box is the block of cells between its indices.
    idx = [np.searchsorted(grids[a], b[:, c]) for a, c in ((0, 0), (0, 2), (1, 1), (1, 3), (2, 4))]
    for ix0, ix1, iy0, iy1, iz in zip(*idx):
        solid[ix0:ix1, iy0:iy1, :iz] = True
    padded = np.pad(solid, 1).astype(np.int8)
    out = []
    for ax in range(3):
        # step[i] = solid[i] - solid[i - 1] along ax: +1 where air -> solid (normal -ax), -1 where solid -> air
        step = np.diff(padded, axis=ax)
        crop = [slice(1, -1)] * 3
        crop[ax] = slice(None)
        step = step[tuple(crop)]
        u, v = _OTHER_AXES[ax]
        for sign in (1, -1):
            idx = np.argwhere(step == sign)
            if ax == 2:
                idx = idx[idx[:, 2] > 0]  # the z = 0 plane is the ground
            if len(idx) == 0:
                continue
            lo = np.stack([grids[a][idx[:, a]] for a in range(3)], axis=1)
            hi_u, hi_v = grids[u][idx[:, u] + 1], grids[v][idx[:, v] + 1]
            q = np.repeat(lo[:, None, :], 4, axis=1)
            q[:, 1, u] = hi_u
            q[:, 2, u] = hi_u
            q[:, 2, v] = hi_v
            q[:, 3, v] = hi_v
            if sign == 1:  # outward normal is -ax: reverse the counter-clockwise (u, v) order
                q = q[:, ::-1]
            out.append(q)
    return np.concatenate(out) if out else np.zeros((0, 4, 3))


def city_mesh(city: City) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), triangles (T, 3) int64) of the city's building surface; empty for no buildings."""
    quads = [_cluster_quads(city.boxes[c]) for c in box_clusters(city.boxes)]
    q = np.concatenate(quads) if quads else np.zeros((0, 4, 3))
    if len(q) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    vertices, inverse = np.unique(q.reshape(-1, 3), axis=0, return_inverse=True)
    f = inverse.reshape(-1, 4).astype(np.int64)
    return vertices, np.concatenate([f[:, [0, 1, 2]], f[:, [0, 2, 3]]])


def ground_mesh(city: City, margin: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A square at z = 0 covering the map and ``margin`` metres around it (default: the map's larger side)."""
    lx, ly = city.size
    m = max(lx, ly) if margin is None else float(margin)
    b = city.boxes
    x0 = min(0.0, float(b[:, 0].min())) if len(b) else 0.0
    y0 = min(0.0, float(b[:, 1].min())) if len(b) else 0.0
    x1 = max(lx, float(b[:, 2].max())) if len(b) else lx
    y1 = max(ly, float(b[:, 3].max())) if len(b) else ly
    v = np.array([[x0 - m, y0 - m, 0.0], [x1 + m, y0 - m, 0.0], [x1 + m, y1 + m, 0.0], [x0 - m, y1 + m, 0.0]])
    return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
