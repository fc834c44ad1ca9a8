"""The ``crs`` member of a GeoJSON file: read and honoured, never ignored.

RFC 7946 GeoJSON is WGS 84 lon/lat and has no ``crs`` member, but files from older tools (the 2008 format,
and QGIS or GDAL on request) still carry one, most often Web Mercator (EPSG:3857) or a national grid.
Ignoring it would read metres as degrees, so the coordinates are transformed with pyproj (x = easting or
longitude first, as GeoJSON orders them) to WGS 84 lon/lat, then projected to the local frame like any
lon/lat file. Only named CRSs are read: EPSG codes and the OGC lon/lat CRSs in the spellings GeoJSON writers
use; a linked CRS (a URL or a file) is refused, never fetched.
"""

from __future__ import annotations

import re

import numpy as np

from .errors import ScenarioError

LONLAT = ("OGC:CRS84", "EPSG:4326")  # GeoJSON's own (WGS 84 lon/lat): no transformation
_NAME = re.compile(r"""^(?:
      urn:ogc:def:crs:(?P<a1>EPSG|OGC):[0-9.]*:(?P<c1>[A-Za-z0-9]+)
    | (?P<a2>EPSG|OGC):(?P<c2>[A-Za-z0-9]+)
    | https?://www\.opengis\.net/def/crs/(?P<a3>EPSG|OGC)/[0-9.]+/(?P<c3>[A-Za-z0-9]+)
    | (?P<c4>CRS84)
)$""", re.X | re.I)
_FORMS = "EPSG:<code>, urn:ogc:def:crs:EPSG::<code> or OGC:CRS84"


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def crs_member(data, where: str) -> str | None:
    """``AUTHORITY:CODE`` of the CRS a GeoJSON object's ``crs`` member names; None when there is none (or
    it is null: no CRS given, so GeoJSON's own applies)."""
    if not isinstance(data, dict) or data.get("crs") is None:
        return None
    member = data["crs"]
    name = member if isinstance(member, str) else None
    if isinstance(member, dict):
        kind, props = member.get("type"), member.get("properties")
        props = props if isinstance(props, dict) else {}
        if kind == "link":
            raise ScenarioError(f"{where}: crs: a linked CRS is not fetched: name it ({_FORMS}) or reproject the "
                                "file to WGS 84 lon/lat")
        if kind == "name" and isinstance(props.get("name"), str):
            name = props["name"]
        elif kind == "EPSG" and isinstance(props.get("code"), (int, str)) and not isinstance(props["code"], bool):
            name = f"EPSG:{props['code']}"
    if name is None:
        raise ScenarioError(f"{where}: crs: expected a named CRS such as "
                            '{"type": "name", "properties": {"name": "EPSG:3857"}} '
                            f"(got {_short(member)})")
    m = _NAME.match(name.strip())
    code = next((m[g] for g in ("c1", "c2", "c3", "c4") if m[g]), "") if m else ""
    auth = next((m[g] for g in ("a1", "a2", "a3") if m[g]), "OGC").upper() if m else ""
    if not m or (auth == "EPSG" and not (code.isdigit() and len(code) <= 6)):
        raise ScenarioError(f"{where}: crs: {_short(name)} is not a CRS name this tool reads ({_FORMS})")
    return f"{auth}:{code.upper()}"


def to_lonlat(name: str, xy: np.ndarray, where: str) -> tuple[np.ndarray, str]:
    """``xy`` (n, 2) in the CRS ``name`` as WGS 84 lon/lat, and the CRS's label for the report."""
    from pyproj import CRS, Transformer
    from pyproj.exceptions import CRSError

    try:
        src = CRS.from_authority(*name.split(":"))
    except CRSError:
        raise ScenarioError(f"{where}: crs: {name} is not a CRS known to pyproj") from None
    label = f"{name} ({src.name})"
    if not (src.is_geographic or src.is_projected):
        raise ScenarioError(f"{where}: crs: {label} is not a geographic or projected CRS (x, y on a map)")
    if name in LONLAT:
        return xy, label
    lon, lat = Transformer.from_crs(src, "EPSG:4326", always_xy=True).transform(xy[:, 0], xy[:, 1])
    out = np.column_stack([lon, lat])
    if not np.isfinite(out).all():
        raise ScenarioError(f"{where}: coordinates outside the domain of the file's crs {label}")
    return out, label
