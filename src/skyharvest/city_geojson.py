"""Real cities in: building footprints from GeoJSON (an OpenStreetMap export, say) as a city of boxes.

The conversion (docs/model.md section 12), in the order it runs:

1. Footprints are the Polygon / MultiPolygon features (holes allowed); any other geometry is refused.
2. ``crs="lonlat"`` (GeoJSON's own, RFC 7946): lon/lat are projected with pyproj to a transverse Mercator
   centred on the footprints' lon/lat bounding box (scale 1 on the central meridian, WGS84 ellipsoid), then
   shifted so the origin is the south-west corner of the projected footprints' bounding box: x grows east,
   y north, in metres. ``crs="metric"``: coordinates are metres in the city's frame, taken as they are.
3. The map is [0, W] x [0, H]: ``size``, or by default the footprints' bounding box from the origin.
   Footprints are clipped to it; a footprint wholly outside is dropped (both counted in the report).
4. A footprint part that is an axis-aligned rectangle becomes one box, exactly. Any other part (rotated,
   L-shaped, with courtyards) becomes a union of boxes: it is cut into vertical slabs at every vertex x,
   each at most ``resolution`` wide; in each slab the building is its cross-section at the slab's middle
   x (one box per interval); neighbouring slabs with the same intervals are merged. Rectilinear footprints
   come out exact; a sloped edge costs at most ``resolution`` / 2 in x of misplaced wall. The area of the
   symmetric difference between the boxes and the footprint is the reported area error.
5. Heights: the ``height_key`` property (a number, or a string "12", "12 m", "12m", "12.5 metres", "40 ft",
   "40'", or feet and inches "12'6\""), else the ``levels_key`` property x 3 m per level, else
   ``default_height`` if given, else the feature is refused. A decimal comma ("12,5") is refused, not guessed
   (OSM writes a decimal point; a comma may be a thousands separator). Heights are bounded:
   ``limits.MIN_LENGTH_M`` <= h <= ``limits.MAX_BUILDING_HEIGHT_M``; an infinite or absurd value is refused.

Untrusted input: the file is read through ``_io`` (no FIFOs, size and nesting bounded); a top-level ``crs``
member is honoured (``geojson_crs``: coordinates transformed to lon/lat first; with ``crs="metric"`` it is a
contradiction and refused); a hole that is not inside its exterior ring is refused (repairing it would turn
the hole into a building); other invalid rings (self-intersections) are repaired by ``make_valid`` and
counted. Counts, sides and coordinates are bounded by ``limits``, and the city is checked by the city-file
validator before it is returned, so the tool never writes a city file it would refuse.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import limits
from ._io import read_text
from .city import City, _is_number, city_from_dict
from .errors import ScenarioError, SkyharvestError
from .footprint_boxes import footprint, polygon_parts, slab_boxes, slab_count
from .geojson_crs import crs_member, to_lonlat

LEVEL_HEIGHT = 3.0  # metres per building level (building:levels)
FOOT = 0.3048
MAX_SPAN_DEG = 1.0  # a city file is a local frame: lon/lat data spanning more is refused
_LENGTH = re.compile(r"^\s*([+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)\s*(m|metres|meters|ft|feet|')?\s*$")
_FEET_INCHES = re.compile(r"^\s*(\d+(?:\.\d*)?)\s*'\s*(\d+(?:\.\d*)?)\s*(?:\"|'')\s*$")
_RECT_TOL = 1e-9  # relative: a part whose area equals its envelope's is an axis-aligned rectangle


@dataclass
class GeojsonReport:
    """What the conversion did, for the user to judge the city it wrote."""

    features: int = 0  # footprints read
    boxes: int = 0
    exact: int = 0  # footprint parts that were axis-aligned rectangles (one exact box each)
    approximated: int = 0  # parts decomposed into slabs
    footprint_area: float = 0.0  # m^2, of the footprints inside the map
    area_error: float = 0.0  # m^2, symmetric difference between the boxes and the footprints
    worst: tuple[str, float] | None = None  # the feature with the largest relative area error
    heights: dict = field(default_factory=lambda: {"height": 0, "levels": 0, "default": 0})
    clipped: int = 0  # footprints cut at the map border
    dropped: int = 0  # footprints wholly outside the map
    projection: str | None = None  # the PROJ definition used (lon/lat input)
    origin_lonlat: tuple[float, float] | None = None  # lon/lat of the frame's origin (lon/lat input)
    source_crs: str | None = None  # the file's crs member, when it had one (transformed to lon/lat first)
    repaired: int = 0  # footprints with invalid rings (self-intersections) repaired by make_valid
    repair_note: tuple[str, str] | None = None  # the first repaired feature and shapely's explanation

    @property
    def relative_area_error(self) -> float:
        return self.area_error / self.footprint_area if self.footprint_area > 0 else 0.0

    def to_json(self) -> dict:
        return {"features": self.features, "boxes": self.boxes, "exact": self.exact,
                "approximated": self.approximated, "footprint_area_m2": self.footprint_area,
                "area_error_m2": self.area_error, "relative_area_error": self.relative_area_error,
                "worst": None if self.worst is None else {"feature": self.worst[0], "relative_area_error": self.worst[1]},
                "heights": dict(self.heights), "clipped": self.clipped, "dropped": self.dropped,
                "projection": self.projection,
                "origin_lonlat": None if self.origin_lonlat is None else list(self.origin_lonlat),
                "source_crs": self.source_crs, "repaired": self.repaired,
                "repair_note": None if self.repair_note is None else list(self.repair_note)}


def local_projection(lon0: float, lat0: float) -> str:
    """The PROJ definition of the local frame centred on (lon0, lat0) (before the shift to the origin)."""
    return f"+proj=tmerc +lat_0={float(lat0)!r} +lon_0={float(lon0)!r} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"


def parse_length(value) -> float | None:
    """A height in metres from a number or an OSM-style string ("12", "12 m", "40 ft", "40'"); None if not."""
    if _is_number(value):
        return float(value)
    if not isinstance(value, str) or len(value) > 40:
        return None
    m = _FEET_INCHES.match(value)
    if m:
        v = float(m.group(1)) * FOOT + float(m.group(2)) * FOOT / 12
    elif m := _LENGTH.match(value):
        v = float(m.group(1)) * (FOOT if m.group(2) in ("ft", "feet", "'") else 1.0)
    else:
        return None
    return v if math.isfinite(v) else None  # "1e999" is a float overflow, not a height


def _parse_levels(value) -> float | None:
    if _is_number(value):
        return float(value)
    if isinstance(value, str) and len(value) <= 40:
        try:
            v = float(value.strip())
        except ValueError:
            return None
        return v if math.isfinite(v) else None
    return None


def _missing(value) -> bool:
    return value is None or (isinstance(value, str) and not value.strip())


def _short(value) -> str:
    text = json.dumps(value) if not isinstance(value, str) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


# ---- reading the features -------------------------------------------------------------------------
def _features(data, where: str) -> list[dict]:
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: a GeoJSON file must hold a JSON object")
    kind = data.get("type")
    if kind == "FeatureCollection":
        feats = data.get("features")
        if not isinstance(feats, list):
            raise ScenarioError(f"{where}: features: must be a list")
        return feats
    if kind == "Feature":
        return [data]
    if kind in ("Polygon", "MultiPolygon"):
        return [{"type": "Feature", "geometry": data, "properties": {}}]
    raise ScenarioError(f"{where}: type {_short(kind)}: expected a FeatureCollection, a Feature or a Polygon")


def _label(i: int, feat) -> str:
    ident = None
    if isinstance(feat, dict):
        props = feat.get("properties") if isinstance(feat.get("properties"), dict) else {}
        ident = feat.get("id", props.get("@id", props.get("id")))
    if ident is None:
        return f"features[{i}]"
    plain = isinstance(ident, str) and ident.isprintable() and len(ident) <= 40
    return f"features[{i}] (id {ident if plain else _short(ident)})"


def _rings(geom, label: str) -> list[list[np.ndarray]]:
    """Polygons as lists of rings ((n, 2) arrays), the exterior first."""
    if not isinstance(geom, dict):
        raise ScenarioError(f"{label}: has no geometry")
    kind, coords = geom.get("type"), geom.get("coordinates")
    if kind not in ("Polygon", "MultiPolygon"):
        raise ScenarioError(f"{label}: geometry {_short(kind)} is not a footprint (expected Polygon or MultiPolygon)")
    polys = [coords] if kind == "Polygon" else coords  # lists (JSON), or tuples from Python callers
    if not isinstance(polys, (list, tuple)) or not polys:
        raise ScenarioError(f"{label}: coordinates: must be a non-empty list")
    out = []
    for poly in polys:
        if not isinstance(poly, (list, tuple)) or not poly:
            raise ScenarioError(f"{label}: coordinates: each polygon must be a list of rings")
        rings = []
        for ring in poly:
            ok = isinstance(ring, (list, tuple)) and all(
                isinstance(p, (list, tuple)) and len(p) >= 2
                and all(_is_number(v) for v in p[:2])
                for p in ring)
            if not ok:
                raise ScenarioError(f"{label}: coordinates: a ring must be a list of [x, y] numbers")
            arr = np.array([p[:2] for p in ring], dtype=float).reshape(-1, 2)
            if len(np.unique(arr, axis=0)) < 3:
                raise ScenarioError(f"{label}: coordinates: a ring needs at least 3 distinct points")
            rings.append(arr)
        out.append(rings)
    return out


def _height(props: dict, label: str, height_key: str, levels_key: str, default: float | None) -> tuple[float, str]:
    lo, hi = limits.MIN_LENGTH_M, limits.MAX_BUILDING_HEIGHT_M
    h = props.get(height_key)
    if not _missing(h):
        v = parse_length(h)
        if v is None or not v > 0:
            raise ScenarioError(f"{label}: {height_key}: must be a positive length in metres like 12 or \"12 m\" "
                                f"(got {_short(h)})")
        if not lo <= v <= hi:
            raise ScenarioError(f"{label}: {height_key}: {v:g} m is not a building height (between {lo:g} and "
                                f"{hi:g} m) (got {_short(h)})")
        return v, "height"
    lv = props.get(levels_key)
    if not _missing(lv):
        v = _parse_levels(lv)
        if v is None or not v > 0:
            raise ScenarioError(f"{label}: {levels_key}: must be a positive number of levels (got {_short(lv)})")
        if not lo <= v * LEVEL_HEIGHT <= hi:
            raise ScenarioError(f"{label}: {levels_key}: {v:g} levels x {LEVEL_HEIGHT:g} m is not a building height "
                                f"(between {lo:g} and {hi:g} m) (got {_short(lv)})")
        return v * LEVEL_HEIGHT, "levels"
    if default is not None:
        return float(default), "default"
    raise ScenarioError(f"{label}: no height: neither {height_key!r} nor {levels_key!r} is set "
                        "(add one, or pass `default_height`)")


def city_from_geojson(source, crs: str = "lonlat", size: tuple[float, float] | None = None,
                      height_key: str = "height", levels_key: str = "building:levels", resolution: float = 1.0,
                      default_height: float | None = None, name: str | None = None) -> tuple[City, GeojsonReport]:
    """A ``City`` from GeoJSON building footprints (a path or the parsed object), and what it took."""
    import shapely
    from shapely.geometry import box

    if isinstance(source, (str, Path)):
        path = Path(source)
        data, where, default_name = _read(path), f"GeoJSON {path}", path.stem
    else:
        data, where, default_name = source, "GeoJSON", "geojson-city"
    _check_options(crs, size, resolution, default_height)
    feats = _features(data, where)
    if not feats:
        raise ScenarioError(f"{where}: no features")
    if len(feats) > limits.MAX_BUILDINGS:
        raise ScenarioError(f"{where}: {len(feats)} features, over the limit of {limits.MAX_BUILDINGS} buildings")
    source_crs = crs_member(data, where)
    if source_crs is not None and crs == "metric":
        raise ScenarioError(f"{where}: the file's crs member names {source_crs}, but `crs='metric'` takes the "
                            "coordinates as metres as they are: leave `crs` at lonlat to have them transformed")
    report = GeojsonReport(features=len(feats))
    parsed = []  # (label, polygons as ring lists, height)
    for i, feat in enumerate(feats):
        label = f"{where}: {_label(i, feat)}"
        if not isinstance(feat, dict) or feat.get("type") not in ("Feature", None):
            raise ScenarioError(f"{label}: must be a GeoJSON Feature")
        geom = feat.get("geometry")
        if (feat is not data and feat.get("crs") is not None) or (
                isinstance(geom, dict) and geom is not data and geom.get("crs") is not None):
            raise ScenarioError(f"{label}: crs: a crs member is only read at the top of the file")
        props = feat.get("properties") or {}
        if not isinstance(props, dict):
            raise ScenarioError(f"{label}: properties: must be an object")
        rings = _rings(feat.get("geometry"), label)
        h, source_of_h = _height(props, label, height_key, levels_key, default_height)
        report.heights[source_of_h] += 1
        parsed.append((label, rings, h))

    if crs == "lonlat":
        parsed = _project(parsed, report, where, source_crs)
    allxy = np.concatenate([r for _, polys, _ in parsed for rings in polys for r in rings])
    if not np.abs(allxy).max() <= limits.MAX_COORDINATE_M:
        raise ScenarioError(f"{where}: coordinates beyond the limit of {limits.MAX_COORDINATE_M:g} m "
                            f"(largest {np.abs(allxy).max():g})")
    if size is None:
        w, hgt = float(allxy[:, 0].max()), float(allxy[:, 1].max())
        if not (w > 0 and hgt > 0):
            raise ScenarioError(f"{where}: the footprints lie at x <= 0 or y <= 0: pass `size` or shift them")
        if not (limits.MIN_LENGTH_M <= min(w, hgt) and max(w, hgt) <= limits.MAX_CITY_EXTENT_M):
            raise ScenarioError(f"{where}: the footprints' map would be {w:g} x {hgt:g} m; each side must be "
                                f"between {limits.MIN_LENGTH_M:g} and {limits.MAX_CITY_EXTENT_M:g} m (pass `size`)")
        size = (w, hgt)
    size = (float(size[0]), float(size[1]))
    frame = box(0.0, 0.0, *size)

    rows, worst = [], None
    for label, polys, h in parsed:
        geom, note = footprint(polys, label)
        if note is not None:
            report.repaired += 1
            report.repair_note = report.repair_note or (label.removeprefix(f"{where}: "), note)
        inside = geom.intersection(frame)
        parts = polygon_parts(inside)
        if not parts or not inside.area > 0:
            report.dropped += 1
            continue
        if inside.area < geom.area * (1 - 1e-12):
            report.clipped += 1
        boxes = []
        for part in parts:
            x0, y0, x1, y1 = part.bounds
            if not part.interiors and abs(part.area - (x1 - x0) * (y1 - y0)) <= _RECT_TOL * part.area:
                boxes.append((x0, y0, x1, y1))
                report.exact += 1
            else:
                if len(rows) + len(boxes) + slab_count(part, float(resolution)) > limits.MAX_BUILDINGS:
                    raise ScenarioError(f"{label}: cutting it into slabs of `resolution` {resolution:g} m would make "
                                        f"the city more than {limits.MAX_BUILDINGS} boxes")
                boxes += slab_boxes(part, float(resolution))
                report.approximated += 1
        side = limits.MIN_LENGTH_M  # a sliver left by clipping is dropped (it counts in the area error)
        boxes = [b for b in boxes if b[2] - b[0] >= side and b[3] - b[1] >= side]
        union = shapely.union_all([box(*b) for b in boxes])
        err = float(union.symmetric_difference(inside).area)
        report.footprint_area += float(inside.area)
        report.area_error += err
        rel = err / float(inside.area)
        if worst is None or rel > worst[1]:
            worst = (label.removeprefix(f"{where}: "), rel)
        rows += [[*b, h] for b in boxes]
        if len(rows) > limits.MAX_BUILDINGS:
            raise ScenarioError(f"{label}: the city has more than {limits.MAX_BUILDINGS} boxes")
    if not rows:
        raise ScenarioError(f"{where}: no footprint lies inside the map [0, {size[0]:g}] x [0, {size[1]:g}]")
    report.boxes, report.worst = len(rows), worst
    desc = (f"{report.features} footprints from {where.removeprefix('GeoJSON ')}, "
            + (f"{report.source_crs} coordinates (the file's crs member) transformed to lon/lat, "
               if report.source_crs else "")
            + (f"lon/lat projected by {report.projection} and shifted to the origin at lon/lat "
               f"{report.origin_lonlat[0]:.7f}, {report.origin_lonlat[1]:.7f}" if report.projection else
               "metric coordinates as given")
            + f"; non-rectangular footprints as vertical slabs of at most {resolution:g} m"
            + (f"; {report.repaired} footprints with invalid rings repaired (first {report.repair_note[0]}: "
               f"{report.repair_note[1]})" if report.repaired else ""))
    city = City(name or default_name, size, np.array(rows, dtype=float), {"description": desc, "source": where})
    # The city-file validator has the last word: a city it would refuse on reading is refused here.
    city_from_dict(city.to_dict(), origin=f"{where}: the converted city")
    return city, report


def _read(path: Path):
    if not os.path.lexists(path):
        raise ScenarioError(f"GeoJSON {path}: not found")
    try:
        text = read_text(path, "GeoJSON file", nested=True)
    except SkyharvestError as exc:
        raise ScenarioError(f"GeoJSON {str(exc).replace('GeoJSON file', 'file', 1)}") from None
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise ScenarioError(f"GeoJSON {path}: not readable JSON ({' '.join(str(exc).split())[:120]})") from None


def _check_options(crs, size, resolution, default_height) -> None:
    short, ext = limits.MIN_LENGTH_M, limits.MAX_CITY_EXTENT_M
    if crs not in ("lonlat", "metric"):
        raise ScenarioError(f"`crs`: must be lonlat or metric (got {crs!r:.40})")
    if not (_is_number(resolution) and short <= resolution <= ext):
        raise ScenarioError(f"`resolution`: must be between {short:g} and {ext:g} m (got {resolution!r:.40})")
    if default_height is not None and not (_is_number(default_height)
                                           and short <= default_height <= limits.MAX_BUILDING_HEIGHT_M):
        raise ScenarioError(f"`default_height`: must be between {short:g} and {limits.MAX_BUILDING_HEIGHT_M:g} m "
                            f"(got {default_height!r:.40})")
    if size is not None and not (len(size) == 2 and all(_is_number(s) and short <= s <= ext for s in size)):
        raise ScenarioError(f"`size`: must be two sides between {short:g} and {ext:g} m (got {list(size)})")


def _project(parsed, report: GeojsonReport, where: str, source_crs: str | None = None):
    """lon/lat (or the file's crs, via lon/lat) -> the local transverse Mercator frame, origin at the
    projected footprints' SW corner."""
    from pyproj import Transformer

    allxy = np.concatenate([r for _, polys, _ in parsed for rings in polys for r in rings])
    if source_crs is not None:
        lonlat, report.source_crs = to_lonlat(source_crs, allxy, where)
        it = iter(np.split(lonlat, np.cumsum([len(r) for _, polys, _ in parsed for rings in polys for r in rings])))
        parsed = [(label, [[next(it) for _ in rings] for rings in polys], h) for label, polys, h in parsed]
        allxy = lonlat
    lon, lat = allxy[:, 0], allxy[:, 1]
    if not ((np.abs(lon) <= 180).all() and (np.abs(lat) <= 90).all()):
        raise ScenarioError(f"{where}: coordinates outside lon/lat range (|lon| <= 180, |lat| <= 90): "
                            "for metric coordinates pass `crs='metric'`")
    span = max(lon.max() - lon.min(), lat.max() - lat.min())
    if span > MAX_SPAN_DEG:
        raise ScenarioError(f"{where}: the footprints span {span:.2f} degrees; a city is a local frame of at "
                            f"most {MAX_SPAN_DEG:g} degree")
    lon0, lat0 = 0.5 * (lon.min() + lon.max()), 0.5 * (lat.min() + lat.max())
    proj = local_projection(float(lon0), float(lat0))
    fwd = Transformer.from_crs("EPSG:4326", proj, always_xy=True)
    x, y = fwd.transform(lon, lat)
    ox, oy = float(np.min(x)), float(np.min(y))
    inv = Transformer.from_crs(proj, "EPSG:4326", always_xy=True)
    report.projection = proj
    report.origin_lonlat = tuple(float(v) for v in inv.transform(ox, oy))
    out = []
    for label, polys, h in parsed:
        new = []
        for rings in polys:
            new.append([np.column_stack(fwd.transform(r[:, 0], r[:, 1])) - [ox, oy] for r in rings])
        out.append((label, new, h))
    return out
