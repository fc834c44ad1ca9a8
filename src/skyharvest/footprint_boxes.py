"""Footprints to boxes (docs/model.md section 12, steps 4-5 of ``city_geojson``): a footprint's area from
its rings, and a polygon as a union of axis-aligned boxes cut in vertical slabs."""

from __future__ import annotations

import math

import numpy as np

from . import limits
from .errors import ScenarioError


def slab_boxes(poly, resolution: float) -> list[tuple[float, float, float, float]]:
    """A polygon as boxes: vertical slabs at every vertex x (at most ``resolution`` wide), each holding
    the polygon's cross-section at its middle x; neighbouring slabs with equal cross-sections merged."""
    import shapely

    edges = _slab_edges(poly, resolution)
    mids = 0.5 * (edges[:-1] + edges[1:])
    _, y0, _, y1 = poly.bounds
    lines = shapely.linestrings(np.stack([np.column_stack([mids, np.full_like(mids, y0 - 1.0)]),
                                          np.column_stack([mids, np.full_like(mids, y1 + 1.0)])], axis=1))
    cuts = shapely.intersection(poly, lines)
    slabs = []
    for cut in cuts:
        ys = []
        for part in getattr(cut, "geoms", [cut]):
            if part.geom_type == "LineString" and not part.is_empty:
                c = np.asarray(part.coords)[:, 1]
                ys.append((float(c.min()), float(c.max())))
        ys.sort()
        merged: list[list[float]] = []
        for lo, hi in ys:
            if merged and lo <= merged[-1][1] + limits.MIN_LENGTH_M:  # a crack under a centimetre is closed
                merged[-1][1] = max(merged[-1][1], hi)
            elif hi > lo:
                merged.append([lo, hi])
        slabs.append(tuple((lo, hi) for lo, hi in merged if hi - lo >= limits.MIN_LENGTH_M))
    boxes, start = [], 0
    for k in range(1, len(slabs) + 1):
        if k == len(slabs) or not _same_intervals(slabs[k], slabs[start]):
            boxes += [(float(edges[start]), lo, float(edges[k]), hi) for lo, hi in slabs[start]]
            start = k
    return boxes


def _slab_edges(poly, resolution: float) -> np.ndarray:
    """The slab edges: every vertex x (those closer than ``limits.MIN_LENGTH_M`` to the previous one merged,
    so no slab is a sliver the city file would refuse), then cuts at most ``resolution`` apart."""
    xs = np.unique(np.concatenate([np.asarray(poly.exterior.coords)[:, 0]]
                                  + [np.asarray(r.coords)[:, 0] for r in poly.interiors]))
    keep = [xs[0]]
    for x in xs[1:]:
        if x - keep[-1] >= limits.MIN_LENGTH_M:
            keep.append(x)
    if len(keep) > 1 and xs[-1] > keep[-1]:
        keep[-1] = xs[-1]  # the last edge is the footprint's east side
    edges = [np.array(keep[:1])]
    for a, b in zip(keep[:-1], keep[1:]):
        n = max(1, int(math.ceil((b - a) / resolution - 1e-9)))
        edges.append(np.linspace(a, b, n + 1)[1:])
    return np.concatenate(edges)


def slab_count(poly, resolution: float) -> int:
    """An upper bound of the slabs ``_slab_boxes`` cuts, computed before any cutting."""
    x0, _, x1, _ = poly.bounds
    vertices = len(poly.exterior.coords) + sum(len(r.coords) for r in poly.interiors)
    return vertices + int(min((x1 - x0) / resolution, 1e18))


def _same_intervals(a, b) -> bool:
    return len(a) == len(b) and all(abs(p - q) <= 1e-9 and abs(r - s) <= 1e-9 for (p, r), (q, s) in zip(a, b))


def polygon_parts(geom) -> list:
    return [g for g in getattr(geom, "geoms", [geom]) if g.geom_type == "Polygon" and not g.is_empty]


def footprint(polys, label: str):
    """The footprint's area: each polygon's exterior minus its holes, polygons united. A hole that is not
    inside its exterior is refused (make_valid would make it a building); a self-intersecting ring is
    repaired by make_valid: the second value is shapely's explanation then (None for a valid footprint)."""
    import shapely
    from shapely.geometry import Polygon

    def area_of(ring: np.ndarray):
        g = Polygon(ring)
        if g.is_valid:
            return g, None
        return shapely.union_all(polygon_parts(shapely.make_valid(g))), shapely.is_valid_reason(g)

    pieces, note = [], None
    for k, rings in enumerate(polys):
        whole = Polygon(rings[0], rings[1:])
        if whole.is_valid:  # OGC validity includes "every hole inside the shell": taken as it is
            pieces.append(whole)
            continue
        ext, why = area_of(rings[0])
        note = note or why
        holes = []
        for j, ring in enumerate(rings[1:], 1):
            hole, why = area_of(ring)
            note = note or why
            if hole.area > 0 and hole.difference(ext).area > 1e-6 * hole.area:
                raise ScenarioError(f"{label}: polygon {k}, ring {j}: a hole outside its exterior ring (ring 0); "
                                    "a hole must lie inside it (are the rings in the wrong order?)")
            holes.append(hole)
        pieces.append(ext.difference(shapely.union_all(holes)) if holes else ext)
        note = note or shapely.is_valid_reason(whole)  # e.g. holes that overlap each other
    geom = shapely.union_all(pieces)
    geom = shapely.union_all(polygon_parts(geom)) if geom.geom_type not in ("Polygon", "MultiPolygon") else geom
    if geom.is_empty or not geom.area > 0:
        raise ScenarioError(f"{label}: the footprint has no area")
    return geom, None if note is None else " ".join(str(note).split())[:80]
