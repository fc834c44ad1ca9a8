"""Read-back fuzz for the city files the tool reads: a JSON city file (read by `oracle` through a scenario's
`city.file`) and a GeoJSON file (read by `city --from-geojson`). Genuine files are mutated by a seeded
generator; every mutant must give exit 2 with one stderr line, or exit 0; a mutant that keeps the file's
meaning must give a result identical to the genuine file's; a mutant with a value no city can hold must be
refused. Never a traceback (an exception out of `main` fails the test), never a file written elsewhere."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import random
import re

import numpy as np
import pytest
from pyproj import Transformer

from skyharvest.city import load_city
from skyharvest.cli import main

CITY = {"name": "asym", "size": [120.0, 60.0], "buildings": [
    {"x_min": 20.0, "y_min": 10.0, "x_max": 50.0, "y_max": 22.0, "height": 18.0},
    {"x_min": 70.0, "y_min": 30.0, "x_max": 84.0, "y_max": 55.0, "height": 9.5}]}
SCENARIO = """[city]
file = "city.json"
[uav]
start = [0.0, 0.0]
end = [120.0, 60.0]
altitude = 30.0
step = 20.0
battery = 12.0
samples_per_step = 2
[channel]
tx_power_dbm = 20.0
noise_dbm = -80.0
los = { alpha = 2.27, beta_db = -30.0, sigma_db = 1.4 }
nlos = { alpha = 3.64, beta_db = -35.0, sigma_db = 2.2 }
[[nodes]]
position = [60.0, 5.0]
known = true
[[nodes]]
position = [100.0, 50.0]
"""
# Values no city can hold wherever they stand (a string is refused as a coordinate and as a height).
BAD = [float("nan"), float("inf"), -float("inf"), 10**400, 1e12, -1e12, None, True, "abc", [1.0], {"v": 1}]
ODD = [0, -5, 1e-300, 5e-3, 999.0, 1001.0, 60.0, -60.0, 1e7]  # may or may not make a valid city


def rect(x0, y0, x1, y1):
    return [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]


def _metric_features():
    """Asymmetric footprints on a 150 m x 70 m map: a rectangle, a triangle, a courtyard, a MultiPolygon."""
    return [
        {"type": "Feature", "id": "way/1", "properties": {"height": "12 m"},
         "geometry": {"type": "Polygon", "coordinates": [rect(5, 40, 35, 50)]}},
        {"type": "Feature", "id": "way/2", "properties": {"building:levels": 4},
         "geometry": {"type": "Polygon", "coordinates": [[[60, 5], [95, 5], [60, 25], [60, 5]]]}},
        {"type": "Feature", "id": "way/3", "properties": {"height": 20},
         "geometry": {"type": "Polygon", "coordinates": [rect(100, 30, 140, 60), rect(110, 40, 125, 52)]}},
        {"type": "Feature", "id": "way/4", "properties": {"height": "40 ft"},
         "geometry": {"type": "MultiPolygon", "coordinates": [[rect(10, 5, 20, 25)], [rect(25, 5, 30, 12)]]}},
    ]


def _lonlat(features):
    fwd = Transformer.from_crs("+proj=tmerc +lat_0=43.6 +lon_0=7.05 +ellps=WGS84", "EPSG:4326", always_xy=True)
    out = copy.deepcopy(features)

    def conv(c):
        if isinstance(c[0], (int, float)):
            return list(fwd.transform(float(c[0]), float(c[1])))
        return [conv(x) for x in c]

    for f in out:
        f["geometry"]["coordinates"] = conv(f["geometry"]["coordinates"])
    return out


def _numbers(obj, path=()):
    """Paths of every number in a JSON tree."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, path + (i,))
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path


def _set(obj, path, value):
    for p in path[:-1]:
        obj = obj[p]
    obj[path[-1]] = value


def _shuffle_keys(obj, rng):
    if isinstance(obj, dict):
        items = list(obj.items())
        rng.shuffle(items)
        return {k: _shuffle_keys(v, rng) for k, v in items}
    if isinstance(obj, list):
        return [_shuffle_keys(v, rng) for v in obj]
    return obj


def _rings_of(data):
    for f in data["features"]:
        g = f["geometry"]
        for poly in ([g["coordinates"]] if g["type"] == "Polygon" else g["coordinates"]):
            yield poly


def _same_meaning(data, rng, geojson: bool):
    """A mutant that keeps the meaning: keys shuffled, whole floats as integers, and (GeoJSON) rings
    reversed and started at another vertex."""
    data = copy.deepcopy(data)
    if geojson:
        for poly in _rings_of(data):
            for k, ring in enumerate(poly):
                body = ring[:-1][::-1] if rng.random() < 0.5 else ring[:-1]
                s = rng.randrange(len(body))
                body = body[s:] + body[:s]
                poly[k] = body + [body[0]]
    for path in list(_numbers(data)):
        v = data
        for p in path:
            v = v[p]
        if isinstance(v, float) and v.is_integer() and abs(v) < 1e6 and rng.random() < 0.5:
            _set(data, path, int(v))
    return _shuffle_keys(data, rng)


def _text_mutant(text: str, rng) -> bytes:
    """Damage that no reader can accept: truncation, a byte that is not UTF-8, absurd nesting, a number
    too long to parse."""
    kind = rng.choice(["truncate", "latin1", "nest", "long int"])
    if kind == "truncate":
        return text[:rng.randrange(1, len(text) - 1)].encode()
    if kind == "latin1":
        i = rng.randrange(len(text))
        return text[:i].encode() + b"\xe9" + text[i:].encode()
    if kind == "nest":
        return text.replace("[", "[" * 200, 1).replace("]", "]" * 200, 1).encode()
    i = re.search(r"(?<=[\[:,] )\d|(?<=\[)\d", text).start()  # a number, not a digit inside a string
    return (text[:i] + "9" * 5000 + text[i:]).encode()


def _one_error_line(capsys) -> str:
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("skyharvest: error: "), cap.err
    return lines[0]


def _listing(folder):
    return sorted(p.name for p in folder.rglob("*"))


@pytest.fixture(scope="module")
def genuine_oracle(tmp_path_factory):
    folder = tmp_path_factory.mktemp("genuine")
    (folder / "city.json").write_text(json.dumps(CITY))
    (folder / "s.toml").write_text(SCENARIO)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["oracle", str(folder / "s.toml"), "--json"]) == 0
    return json.loads(buf.getvalue())


# ---- JSON city files, read by `oracle` -----------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(32))
def test_mutated_city_file_is_refused_in_one_line_or_read_as_the_genuine_one(seed, tmp_path, capsys,
                                                                            genuine_oracle):
    genuine = genuine_oracle
    rng = random.Random(seed)
    kind = ["same", "bad", "odd", "text"][seed % 4]
    data = copy.deepcopy(CITY)
    path = rng.choice(list(_numbers(data)))
    if kind == "same":
        raw = json.dumps(_same_meaning(data, rng, geojson=False), indent=rng.choice([None, 0, 3])).encode()
    elif kind in ("bad", "odd"):
        _set(data, path, rng.choice(BAD if kind == "bad" else ODD))
        raw = json.dumps(data).encode()
    else:
        raw = _text_mutant(json.dumps(CITY, indent=1), rng)
    (tmp_path / "city.json").write_bytes(raw)
    (tmp_path / "s.toml").write_text(SCENARIO)
    before = _listing(tmp_path)
    code = main(["oracle", str(tmp_path / "s.toml"), "--json"])
    assert _listing(tmp_path) == before  # nothing written
    if code == 2:
        line = _one_error_line(capsys)
        assert "city.file" in line or "city" in line
    else:
        assert code == 0
        out = json.loads(capsys.readouterr().out)
        if kind == "same":
            assert out == genuine
    if kind in ("bad", "text"):
        assert code == 2, (kind, path, raw[:200])
    if kind == "same":
        assert code == 0


# ---- GeoJSON, read by `city --from-geojson` -----------------------------------------------------------------
def _convert(src, out, capsys, crs):
    code = main(["city", "--from-geojson", str(src), "--crs", crs, "--size", "150", "70", str(out)])
    if code == 0:
        capsys.readouterr()
    return code


@pytest.fixture(scope="module")
def genuine_geojson(tmp_path_factory):
    folder = tmp_path_factory.mktemp("genuine-geojson")
    out = {}
    for crs, feats in (("metric", _metric_features()), ("lonlat", _lonlat(_metric_features()))):
        data = {"type": "FeatureCollection", "features": feats}
        (folder / f"{crs}.geojson").write_text(json.dumps(data))
        assert main(["city", "--from-geojson", str(folder / f"{crs}.geojson"), "--crs", crs, "--size", "150", "70",
                     str(folder / f"{crs}.json")]) == 0
        out[crs] = (data, load_city(folder / f"{crs}.json"))
    return out


@pytest.mark.parametrize("seed", range(36))
def test_mutated_geojson_is_refused_in_one_line_or_converted_as_the_genuine_one(seed, tmp_path, capsys,
                                                                              genuine_geojson):
    capsys.readouterr()
    crs = "metric" if seed % 2 == 0 else "lonlat"
    data, genuine = genuine_geojson[crs]
    rng = random.Random(1000 + seed)
    kind = ["same", "bad", "odd", "text", "hole", "crs"][seed // 2 % 6]
    data = copy.deepcopy(data)
    if kind == "same":
        data = _same_meaning(data, rng, geojson=True)
        if crs == "lonlat" and rng.random() < 0.5:  # GeoJSON's own CRS, named: the same frame
            data["crs"] = rng.choice(["OGC:CRS84", {"type": "name", "properties": {"name": "urn:ogc:def:crs:OGC:1.3:CRS84"}}])
    elif kind in ("bad", "odd"):
        _set(data, rng.choice(list(_numbers(data))), rng.choice(BAD if kind == "bad" else ODD))
    elif kind == "hole":  # a courtyard moved out of its building, or the rings swapped
        poly = data["features"][2]["geometry"]["coordinates"]
        if rng.random() < 0.5:
            poly[0], poly[1] = poly[1], poly[0]
        else:
            poly[1] = [[x + (30 if crs == "metric" else 4e-4), y] for x, y in poly[1]]
    elif kind == "crs":
        data["crs"] = rng.choice(["EPSG:99999", "/etc/passwd", {"type": "link", "properties": {"href": "http://x"}},
                                  {"type": "name", "properties": {"name": 3857}}, "EPSG:4978", ["EPSG:3857"]]
                                 + (["EPSG:3857"] if crs == "metric" else []))
    src = tmp_path / "in.geojson"
    src.write_bytes(_text_mutant(json.dumps(data), rng) if kind == "text" else json.dumps(data).encode())
    out = tmp_path / "sub" / "out.json"
    code = _convert(src, out, capsys, crs)
    if code == 2:
        _one_error_line(capsys)
        assert _listing(tmp_path) == ["in.geojson"]  # nothing written, not even the folder's file
    else:
        assert code == 0 and _listing(tmp_path) == ["in.geojson", "out.json", "sub"]
        city = load_city(out)  # the tool reads back what it wrote
        if kind == "same":
            assert city.size == genuine.size
            np.testing.assert_allclose(city.boxes, genuine.boxes, atol=1e-6)
    if kind in ("bad", "text", "hole", "crs"):
        assert code == 2, (kind, json.dumps(data)[:300])
    if kind == "same":
        assert code == 0
