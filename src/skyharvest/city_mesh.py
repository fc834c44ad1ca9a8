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

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from .city import City

# For an axis a, the two other axes (u, v) with (u, v, a) right-handed: e_u x e_v = e_a.
_OTHER_AXES = {0: (1, 2), 1: (2, 0), 2: (0, 1)}


def box_clusters(boxes: np.ndarray) -> list[np.ndarray]:
    """Indices of boxes grouped by touching or overlapping footprints (connected components)."""
    b = np.asarray(boxes, dtype=float).reshape(-1, 5)
    if len(b) == 0:
        return []
    touch = ((b[:, None, 0] <= b[None, :, 2]) & (b[None, :, 0] <= b[:, None, 2])
             & (b[:, None, 1] <= b[None, :, 3]) & (b[None, :, 1] <= b[:, None, 3]))
    n, label = connected_components(csr_matrix(touch), directed=False)
    return [np.flatnonzero(label == c) for c in range(n)]


def _cluster_quads(b: np.ndarray) -> np.ndarray:
    """(Q, 4, 3) boundary quads of the union of the boxes b, outward winding, ground faces left out."""
    grids = (np.unique(np.r_[b[:, 0], b[:, 2]]), np.unique(np.r_[b[:, 1], b[:, 3]]),
             np.unique(np.r_[0.0, b[:, 4]]))
    mids = [(g[:-1] + g[1:]) / 2 for g in grids]
    solid = np.zeros(tuple(len(m) for m in mids), dtype=bool)
    for x0, y0, x1, y1, h in b:
        solid |= (((mids[0] > x0) & (mids[0] < x1))[:, None, None] & ((mids[1] > y0) & (mids[1] < y1))[None, :, None]
                  & (mids[2] < h)[None, None, :])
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
