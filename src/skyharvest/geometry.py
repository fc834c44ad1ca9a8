"""Exact line-of-sight between a UAV and ground nodes against the city's boxes (docs/model.md section 4).

A segment is blocked when it meets the *interior* of some box: touching a wall, edge or roof is LoS.
``los_reference`` is the plain numpy oracle (every segment against every box); ``LosIndex`` is the fast
path: a uniform 2D grid of cells listing the boxes over them, walked cell by cell along the segment's
shadow (Amanatides-Woo), skipping cells whose tallest box stays below the segment there. Both give the
same answer; the tests hold them to it.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from . import limits
from .city import City
from .errors import ScenarioError


def _as_segments(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.ascontiguousarray(np.atleast_2d(a), dtype=np.float64)
    b = np.ascontiguousarray(np.atleast_2d(b), dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    if a.shape[-1] != 3:
        raise ValueError("segment end points must be (..., 3) arrays of x, y, z")
    return np.ascontiguousarray(a), np.ascontiguousarray(b)


def los_reference(boxes: np.ndarray, a: np.ndarray, b: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """LoS flags of segments a[i] -> b[i] by the slab test against every box (vectorised, no index)."""
    a, b = _as_segments(a, b)
    shape = a.shape[:-1]
    a, b = a.reshape(-1, 3), b.reshape(-1, 3)
    out = np.ones(len(a), dtype=bool)
    if len(boxes) == 0:
        return out.reshape(shape)
    lo = np.stack([boxes[:, 0], boxes[:, 1], np.zeros(len(boxes))], axis=1)  # (B, 3)
    hi = np.stack([boxes[:, 2], boxes[:, 3], boxes[:, 4]], axis=1)
    for s in range(0, len(a), chunk):
        o = a[s : s + chunk, None, :]  # (n, 1, 3)
        d = b[s : s + chunk, None, :] - o
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ta = (lo[None] - o) / d
            tb = (hi[None] - o) / d
        flat = d == 0
        inside = (o > lo[None]) & (o < hi[None])
        t_lo = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(ta, tb))
        t_hi = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(ta, tb))
        enter = np.maximum(t_lo.max(axis=2), 0.0)
        leave = np.minimum(t_hi.min(axis=2), 1.0)
        out[s : s + chunk] = ~(enter < leave).any(axis=1)
    return out.reshape(shape)


@njit(cache=True, inline="always")
def _hits_box(ax, ay, az, dx, dy, dz, x0, y0, x1, y1, h):
    t_enter = 0.0
    t_leave = 1.0
    for o, d, lo, hi in ((ax, dx, x0, x1), (ay, dy, y0, y1), (az, dz, 0.0, h)):
        if d == 0.0:
            if not (lo < o < hi):
                return False
        else:
            ta = (lo - o) / d
            tb = (hi - o) / d
            if ta > tb:
                ta, tb = tb, ta
            if ta > t_enter:
                t_enter = ta
            if tb < t_leave:
                t_leave = tb
            if t_enter >= t_leave:
                return False
    return t_enter < t_leave


@njit(cache=True)
def _segment_blocked(ax, ay, az, bx, by, bz, boxes, cell_start, cell_items, cell_maxh, cs, ox, oy, ncx, ncy, hmax):
    dx = bx - ax
    dy = by - ay
    dz = bz - az
    # Only the stretch of the segment below the tallest roof can be blocked.
    t0 = 0.0
    t1 = 1.0
    if dz == 0.0:
        if az >= hmax:
            return False
    else:
        tz = (hmax - az) / dz
        if dz < 0.0:
            t0 = max(t0, tz)
        else:
            t1 = min(t1, tz)
        if t0 >= t1:
            return False
    px = ax + t0 * dx
    py = ay + t0 * dy
    ix = min(max(int(np.floor((px - ox) / cs)), 0), ncx - 1)
    iy = min(max(int(np.floor((py - oy) / cs)), 0), ncy - 1)
    inf = np.inf
    if dx > 0.0:
        sx = 1
        tmx = ((ix + 1) * cs + ox - ax) / dx
        tdx = cs / dx
    elif dx < 0.0:
        sx = -1
        tmx = (ix * cs + ox - ax) / dx
        tdx = -cs / dx
    else:
        sx = 0
        tmx = inf
        tdx = inf
    if dy > 0.0:
        sy = 1
        tmy = ((iy + 1) * cs + oy - ay) / dy
        tdy = cs / dy
    elif dy < 0.0:
        sy = -1
        tmy = (iy * cs + oy - ay) / dy
        tdy = -cs / dy
    else:
        sy = 0
        tmy = inf
        tdy = inf
    t_in = t0
    while True:
        t_out = min(tmx, tmy, t1)
        c = iy * ncx + ix
        zmin = min(az + t_in * dz, az + t_out * dz) - 1e-9
        if zmin < cell_maxh[c]:
            for k in range(cell_start[c], cell_start[c + 1]):
                j = cell_items[k]
                if _hits_box(ax, ay, az, dx, dy, dz, boxes[j, 0], boxes[j, 1], boxes[j, 2], boxes[j, 3], boxes[j, 4]):
                    return True
        if t_out >= t1:
            return False
        t_in = t_out
        if tmx < tmy:
            ix += sx
            tmx += tdx
            if ix < 0 or ix >= ncx:
                return False
        else:
            iy += sy
            tmy += tdy
            if iy < 0 or iy >= ncy:
                return False


@njit(cache=True, parallel=True)
def _los_kernel(a, b, boxes, cell_start, cell_items, cell_maxh, cs, ox, oy, ncx, ncy, hmax):
    n = a.shape[0]
    out = np.empty(n, dtype=np.bool_)
    for i in prange(n):
        out[i] = not _segment_blocked(
            a[i, 0], a[i, 1], a[i, 2], b[i, 0], b[i, 1], b[i, 2],
            boxes, cell_start, cell_items, cell_maxh, cs, ox, oy, ncx, ncy, hmax,
        )
    return out


class LosIndex:
    """Grid-accelerated exact LoS for one city; build once, query millions of segments."""

    def __init__(self, city: City, cell: float | None = None):
        self.city = city
        boxes = np.ascontiguousarray(city.boxes, dtype=np.float64)
        self.boxes = boxes
        lx, ly = city.size
        if cell is None:
            # About two boxes per cell on average, never finer than 5 m.
            cell = max(5.0, float(np.sqrt(lx * ly / max(len(boxes), 1) / 2.0)))
        self.cell = float(cell)
        # The grid spans the map and every box: boxes may reach past the map's edges, and a segment that
        # leaves the grid is taken as clear, so the grid must hold all of them.
        ox = min(0.0, float(boxes[:, 0].min())) if len(boxes) else 0.0
        oy = min(0.0, float(boxes[:, 1].min())) if len(boxes) else 0.0
        ex = max(float(lx), float(boxes[:, 2].max())) if len(boxes) else float(lx)
        ey = max(float(ly), float(boxes[:, 3].max())) if len(boxes) else float(ly)
        self.origin = (ox, oy)
        self.ncx = max(1, int(np.ceil((ex - ox) / cell)))
        self.ncy = max(1, int(np.ceil((ey - oy) / cell)))
        self.hmax = float(boxes[:, 4].max()) if len(boxes) else 0.0
        pad = 1e-6  # register boxes touching a cell edge in both cells
        ix0 = np.clip(np.floor((boxes[:, 0] - pad - ox) / cell).astype(int), 0, self.ncx - 1)
        ix1 = np.clip(np.floor((boxes[:, 2] + pad - ox) / cell).astype(int), 0, self.ncx - 1)
        iy0 = np.clip(np.floor((boxes[:, 1] - pad - oy) / cell).astype(int), 0, self.ncy - 1)
        iy1 = np.clip(np.floor((boxes[:, 3] + pad - oy) / cell).astype(int), 0, self.ncy - 1)
        entries = int(np.sum((ix1 - ix0 + 1).astype(np.int64) * (iy1 - iy0 + 1)))
        if entries > limits.MAX_LOS_ENTRIES or self.ncx * self.ncy > limits.MAX_LOS_ENTRIES:
            raise ScenarioError(f"city: {len(boxes)} buildings over a {ex - ox:g} x {ey - oy:g} m grid need "
                                f"{max(entries, self.ncx * self.ncy):,} line-of-sight index entries (at most "
                                f"{limits.MAX_LOS_ENTRIES:,}); use fewer or smaller buildings")
        cells, items = [], []
        for j in range(len(boxes)):
            gx, gy = np.meshgrid(np.arange(ix0[j], ix1[j] + 1), np.arange(iy0[j], iy1[j] + 1))
            c = (gy * self.ncx + gx).ravel()
            cells.append(c)
            items.append(np.full(len(c), j))
        ncell = self.ncx * self.ncy
        cells = np.concatenate(cells) if cells else np.zeros(0, int)
        items = np.concatenate(items) if items else np.zeros(0, int)
        order = np.argsort(cells, kind="stable")
        self.cell_items = items[order].astype(np.int64)
        counts = np.bincount(cells, minlength=ncell)
        self.cell_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        maxh = np.zeros(ncell)
        np.maximum.at(maxh, cells, boxes[items, 4] if len(items) else np.zeros(0))
        self.cell_maxh = maxh

    def los(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """LoS flag of each segment a[i] -> b[i] (broadcast), shape of the broadcast minus the last axis."""
        a, b = _as_segments(a, b)
        shape = a.shape[:-1]
        a2, b2 = a.reshape(-1, 3), b.reshape(-1, 3)
        if len(self.boxes) == 0 or len(a2) == 0:
            return np.ones(shape, dtype=bool)
        out = _los_kernel(a2, b2, self.boxes, self.cell_start, self.cell_items, self.cell_maxh,
                          self.cell, *self.origin, self.ncx, self.ncy, self.hmax)
        return out.reshape(shape)

    def los_matrix(self, uav: np.ndarray, nodes: np.ndarray) -> np.ndarray:
        """(U, K) LoS flags between every UAV point (U, 3) and every node (K, 3)."""
        uav = np.asarray(uav, dtype=np.float64)
        nodes = np.asarray(nodes, dtype=np.float64)
        return self.los(uav[:, None, :], nodes[None, :, :])
