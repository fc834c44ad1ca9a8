"""Real cities from GeoJSON (docs/model.md section 12), on small footprints built here: rectangles exact,
L-shapes and courtyards exact, rotated footprints within the reported area error (checked by sampling),
lon/lat projected as pyproj projects them, heights parsed as documented, bad features refused in one line,
and the paper city written as GeoJSON gives the paper optimum."""

import json
import math
import re

import numpy as np
import pytest
from pyproj import Geod, Transformer

from skyharvest.city import builtin_city, load_city
from skyharvest.city_geojson import city_from_geojson, local_projection, parse_length
from skyharvest.cli import main
from skyharvest.errors import ScenarioError

EURECOM = "eurecom-urban-600x800"


def feature(ring, props=None, ident=None, holes=()):
    f = {"type": "Feature", "properties": dict(props or {"height": 10.0}),
         "geometry": {"type": "Polygon", "coordinates": [[list(map(float, p)) for p in ring]]
                      + [[list(map(float, p)) for p in h] for h in holes]}}
    if ident is not None:
        f["id"] = ident
    return f


def collection(*features):
    return {"type": "FeatureCollection", "features": list(features)}


def rect(x0, y0, x1, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]


def covered(boxes, pts):
    """Whether each point lies in some box (closed), written out here."""
    b = np.asarray(boxes)
    return ((pts[:, None, 0] >= b[None, :, 0]) & (pts[:, None, 0] <= b[None, :, 2])
            & (pts[:, None, 1] >= b[None, :, 1]) & (pts[:, None, 1] <= b[None, :, 3])).any(axis=1)


def grid(x0, x1, y0, y1, step):
    xs = np.arange(x0 + step / 2, x1, step)
    ys = np.arange(y0 + step / 2, y1, step)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


# ---- geometry --------------------------------------------------------------------------------------
def test_rectangles_are_exact_and_the_default_map_is_their_bounding_box():
    city, rep = city_from_geojson(collection(feature(rect(5, 7.25, 25, 30)), feature(rect(40, 0, 61.5, 12.5))),
                                  crs="metric")
    np.testing.assert_array_equal(city.boxes, [[5, 7.25, 25, 30, 10], [40, 0, 61.5, 12.5, 10]])
    assert city.size == (61.5, 30.0)  # bounding box from the origin (metric: as given)
    assert (rep.exact, rep.approximated, rep.boxes, rep.area_error) == (2, 0, 2, 0.0)
    assert rep.footprint_area == pytest.approx(20 * 22.75 + 21.5 * 12.5)


def test_l_shape_and_courtyard_become_exact_unions_of_boxes():
    ell = [(0, 0), (30, 0), (30, 10), (10, 10), (10, 25), (0, 25), (0, 0)]
    court = feature(rect(40, 0, 70, 30), holes=[rect(50, 10, 60, 20)])
    city, rep = city_from_geojson(collection(feature(ell), court), crs="metric", size=(80, 40))
    assert rep.area_error == pytest.approx(0.0, abs=1e-9) and rep.approximated == 2
    assert rep.footprint_area == pytest.approx(30 * 10 + 10 * 15 + 30 * 30 - 10 * 10)
    assert len(city.boxes) == 2 + 4  # L: two slabs; courtyard: left, below, above, right
    pts = grid(0, 80, 0, 40, 0.5)  # cell centres: never on an edge
    x, y = pts[:, 0], pts[:, 1]
    in_l = ((x < 30) & (y < 10)) | ((x < 10) & (y < 25))
    in_court = (x > 40) & (x < 70) & (y < 30) & ~((x > 50) & (x < 60) & (y > 10) & (y < 20))
    np.testing.assert_array_equal(covered(city.boxes[:, :4], pts), in_l | in_court)


@pytest.mark.parametrize("resolution", [1.0, 0.25])
def test_rotated_footprint_within_the_reported_area_error(resolution):
    a = math.radians(30)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    corners = np.array([[0, 0], [20, 0], [20, 10], [0, 10], [0, 0]]) @ rot.T + [30, 5]
    city, rep = city_from_geojson(feature(corners), crs="metric", size=(60, 40), resolution=resolution)
    assert rep.approximated == 1 and rep.exact == 0
    assert np.all(city.boxes[:, 2] - city.boxes[:, 0] <= resolution + 1e-9)
    # the reported error, against an independent estimate: a 2 cm sampling of both shapes
    pts = grid(0, 60, 0, 40, 0.02)
    local = (pts - [30, 5]) @ rot  # back into the rectangle's own frame
    inside = (local[:, 0] > 0) & (local[:, 0] < 20) & (local[:, 1] > 0) & (local[:, 1] < 10)
    sym_diff = (covered(city.boxes[:, :4], pts) != inside).sum() * 0.02**2
    assert rep.area_error == pytest.approx(sym_diff, rel=0.05, abs=0.05)
    # a sloped edge misplaces at most a triangle of resolution/2 in x per slab: bound by the perimeter
    assert rep.area_error <= resolution / 2 * 60 / 2 * 1.01
    assert rep.footprint_area == pytest.approx(200.0)
    b = city.boxes
    assert ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])).sum() == pytest.approx(200.0, rel=1e-9)  # midpoint rule
    if resolution == 0.25:
        assert rep.relative_area_error < 0.015


def test_multipolygon_parts_and_clipping_to_the_map():
    multi = {"type": "Feature", "properties": {"height": 5},
             "geometry": {"type": "MultiPolygon", "coordinates": [[rect(0, 0, 10, 10)], [rect(20, 0, 30, 10)]]}}
    crossing = feature(rect(45, 5, 60, 15))
    outside = feature(rect(70, 70, 80, 80))
    city, rep = city_from_geojson(collection(multi, crossing, outside), crs="metric", size=(50, 50))
    np.testing.assert_array_equal(city.boxes, [[0, 0, 10, 10, 5], [20, 0, 30, 10, 5], [45, 5, 50, 15, 10]])
    assert (rep.clipped, rep.dropped, rep.features, rep.exact) == (1, 1, 3, 3)


# ---- lon/lat ---------------------------------------------------------------------------------------
def test_lonlat_footprints_are_projected_as_pyproj_projects_them():
    # two small buildings near Sophia Antipolis, about 400 m apart
    lon0, lat0 = 7.0465, 43.6145
    a = rect(lon0, lat0, lon0 + 0.0003, lat0 + 0.0002)
    b = rect(lon0 + 0.004, lat0 + 0.002, lon0 + 0.0043, lat0 + 0.00225)
    city, rep = city_from_geojson(collection(feature(a), feature(b)), crs="lonlat")
    lons = np.array([p[0] for p in a + b])
    lats = np.array([p[1] for p in a + b])
    # documented: transverse Mercator centred on the lon/lat bounding box, scale 1, WGS84
    lon_c, lat_c = float(0.5 * (lons.min() + lons.max())), float(0.5 * (lats.min() + lats.max()))
    proj = f"+proj=tmerc +lat_0={lat_c!r} +lon_0={lon_c!r} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
    assert rep.projection == proj == local_projection(lon_c, lat_c)
    x, y = Transformer.from_crs("EPSG:4326", proj, always_xy=True).transform(lons, lats)
    x, y = x - x.min(), y - y.min()  # origin: the south-west corner of the projected footprints
    assert city.size == pytest.approx((x.max(), y.max()), abs=1e-9)
    half = city.size[0] / 2
    for rows, boxes in ((slice(0, 5), city.boxes[city.boxes[:, 2] < half]),
                        (slice(5, 10), city.boxes[city.boxes[:, 0] > half])):
        lo = boxes[:, :2].min(axis=0)
        hi = boxes[:, 2:4].max(axis=0)
        assert lo == pytest.approx([x[rows].min(), y[rows].min()], abs=0.01)
        assert hi == pytest.approx([x[rows].max(), y[rows].max()], abs=0.01)
    # and the frame is metric: distances equal geodesic distances on the ellipsoid
    geod = Geod(ellps="WGS84")
    _, _, dist = geod.inv(a[0][0], a[0][1], b[2][0], b[2][1])
    assert math.hypot(x[7] - x[0], y[7] - y[0]) == pytest.approx(dist, rel=1e-5)
    assert rep.origin_lonlat == pytest.approx((lons.min(), lats.min()), abs=1e-5)
    assert rep.area_error / rep.footprint_area < 1e-3  # meridians barely converge over 400 m


def test_metric_data_given_as_lonlat_is_refused():
    with pytest.raises(ScenarioError, match="pass `crs='metric'`") as exc:
        city_from_geojson(feature(rect(500000, 4800000, 500010, 4800010)), crs="lonlat")
    assert "\n" not in str(exc.value)
    with pytest.raises(ScenarioError, match="span"):
        city_from_geojson(collection(feature(rect(7, 43, 7.001, 43.001)), feature(rect(9, 43, 9.001, 43.001))))


# ---- heights ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("value, metres", [(12, 12.0), (12.5, 12.5), ("12", 12.0), ("12 m", 12.0), ("12m", 12.0),
                                           (" 7.5 metres", 7.5), ("7.5 meters", 7.5), ("40 ft", 12.192),
                                           ("40ft", 12.192), ("40 feet", 12.192), ("10'", 3.048), (".5", 0.5),
                                           ("12'6\"", 3.81), ("12' 6\"", 3.81), ("1.2e1", 12.0), ("+9", 9.0)])
def test_heights_are_parsed_as_documented(value, metres):
    assert parse_length(value) == pytest.approx(metres)
    city, _ = city_from_geojson(feature(rect(0, 0, 1, 1), {"height": value}), crs="metric")
    assert city.boxes[0, 4] == pytest.approx(metres)


@pytest.mark.parametrize("value", ["tall", "12;15", "12,5", "12 km", "", None, True, [12], "1e999", "-3", "12 M",
                                   float("inf"), float("nan"), 10**400, "9" * 400])
def test_unparseable_lengths(value):
    assert parse_length(value) is None


def test_levels_keys_and_default_height():
    feats = collection(feature(rect(0, 0, 1, 1), {"building:levels": "4"}),
                       feature(rect(2, 0, 3, 1), {"height": "9 m", "building:levels": 10}),  # height first
                       feature(rect(4, 0, 5, 1), {"h": 7, "floors": 2}),
                       feature(rect(6, 0, 7, 1), {"name": "no height"}))
    city, rep = city_from_geojson(feats, crs="metric", default_height=4.0)
    assert city.boxes[:, 4].tolist() == [12.0, 9.0, 4.0, 4.0]
    assert rep.heights == {"height": 1, "levels": 1, "default": 2}
    city, rep = city_from_geojson(feats, crs="metric", height_key="h", levels_key="floors", default_height=4.0)
    assert city.boxes[:, 4].tolist() == [4.0, 4.0, 7.0, 4.0]


BAD = [
    (collection(feature(rect(0, 0, 1, 1), {"name": "x"}, ident="way/42")),
     ["features[0] (id way/42)", "no height", "'height'", "'building:levels'"]),
    (collection(feature(rect(0, 0, 1, 1)), feature(rect(0, 0, 1, 1), {"height": "tall"})),
     ["features[1]", "height", "'tall'"]),
    (collection(feature(rect(0, 0, 1, 1), {"height": 0})), ["features[0]", "positive"]),
    (collection(feature(rect(0, 0, 1, 1), {"building:levels": "two"})), ["building:levels", "'two'"]),
    (collection({"type": "Feature", "properties": {"height": 3}, "geometry": {"type": "Point", "coordinates": [1, 2]}}),
     ["features[0]", "Point", "Polygon or MultiPolygon"]),
    (collection({"type": "Feature", "properties": {"height": 3}, "geometry": None}), ["features[0]", "no geometry"]),
    (collection({"type": "Feature", "properties": {"height": 3},
                 "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, "a"], [1, 1]]]}}), ["[x, y] numbers"]),
    (collection(feature([(0, 0), (1, 1), (0, 0)])), ["3 distinct points"]),
    (collection(), ["no features"]),
    ({"type": "Topology"}, ["FeatureCollection"]),
    ([1, 2], ["JSON object"]),
]


@pytest.mark.parametrize("data, words", BAD)
def test_bad_features_are_refused_in_one_line(data, words):
    with pytest.raises(ScenarioError) as exc:
        city_from_geojson(data, crs="metric")
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_nothing_inside_the_map_is_refused():
    with pytest.raises(ScenarioError, match="no footprint lies inside the map"):
        city_from_geojson(feature(rect(70, 70, 80, 80)), crs="metric", size=(50, 50))


# ---- command line ----------------------------------------------------------------------------------
def _error(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("skyharvest: error: ")
    return err[0]


def test_cli_converts_and_reports(tmp_path, capsys):
    src = tmp_path / "b.geojson"
    src.write_text(json.dumps(collection(feature(rect(0, 0, 30, 10)), feature([(40, 0), (60, 20), (40, 20), (40, 0)]))))
    out = tmp_path / "c.json"
    assert main(["city", "--from-geojson", str(src), "--crs", "metric", "--size", "100", "50", str(out)]) == 0
    text = capsys.readouterr().out
    assert "from 2 footprints (1 exact rectangles, 1 approximated)" in text and "area error" in text
    city = load_city(out)
    assert city.size == (100.0, 50.0) and city.name == "b" and city.boxes[0].tolist() == [0, 0, 30, 10, 10]
    assert "metric" in city.meta["description"]
    assert "already exists" in _error(["city", "--from-geojson", str(src), "--crs", "metric", str(out)], capsys)
    assert "generator option" in _error(["city", "--from-geojson", str(src), "--seed", "3", str(tmp_path / "x.json")],
                                        capsys)
    assert "needs --from-geojson" in _error(["city", "--crs", "metric", str(tmp_path / "y.json")], capsys)
    assert "not found" in _error(["city", "--from-geojson", str(tmp_path / "none.geojson"), str(tmp_path / "z.json")],
                                 capsys)
    bad = tmp_path / "bad.geojson"
    bad.write_text(json.dumps(collection(feature(rect(0, 0, 1, 1), {"name": "x"}, ident="way/7"))))
    assert "way/7" in _error(["city", "--from-geojson", str(bad), "--crs", "metric", str(tmp_path / "w.json")], capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.geojson", "bad.geojson", "c.json"]  # nothing else


def test_paper_city_as_geojson_gives_the_paper_optimum(tmp_path, capsys):
    """Target of issue 10: the builtin city's 186 boxes as a rectangles-only GeoJSON (metric), converted and
    used in the paper scenario, give the conformance optimum 130.8009."""
    city = builtin_city(EURECOM)
    feats = [feature(rect(x0, y0, x1, y1), {"height": h}, ident=f"b{i}") for i, (x0, y0, x1, y1, h) in
             enumerate(city.boxes.tolist())]
    (tmp_path / "eurecom.geojson").write_text(json.dumps(collection(*feats)))
    assert main(["city", "--from-geojson", str(tmp_path / "eurecom.geojson"), "--crs", "metric", "--size", "600",
                 "800", str(tmp_path / "city.json")]) == 0
    capsys.readouterr()
    np.testing.assert_array_equal(load_city(tmp_path / "city.json").boxes, city.boxes)
    from importlib import resources

    toml = (resources.files("skyharvest") / "data" / "scenarios" / "paper.toml").read_text()
    toml = toml.replace(f'builtin = "{EURECOM}"', 'file = "city.json"')
    (tmp_path / "paper-geojson.toml").write_text(toml)
    assert main(["oracle", str(tmp_path / "paper-geojson.toml"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["optimal_expected_data"] == pytest.approx(130.8009, rel=1e-3)


def test_an_osm_style_export_becomes_a_usable_scenario(tmp_path, capsys):
    """lon/lat footprints with OSM tags (string heights, levels, a courtyard, a rotated block), converted
    by the command line and flown: the optimum of the scenario built on it is computed."""
    fwd = Transformer.from_crs("+proj=tmerc +lat_0=48.85 +lon_0=2.35 +ellps=WGS84", "EPSG:4326", always_xy=True)

    def lonlat(ring):
        return [list(fwd.transform(x, y)) for x, y in ring]

    a = math.radians(20)
    rotated = [(120 + 30 * math.cos(a) * u - 15 * math.sin(a) * v, 20 + 30 * math.sin(a) * u + 15 * math.cos(a) * v)
               for u, v in ((0, 0), (1, 0), (1, 1), (0, 1), (0, 0))]
    feats = [
        {"type": "Feature", "id": "way/1", "properties": {"building": "yes", "height": "18 m"},
         "geometry": {"type": "Polygon", "coordinates": [lonlat(rect(20, 20, 60, 60)), lonlat(rect(30, 30, 50, 50))]}},
        {"type": "Feature", "id": "way/2", "properties": {"building": "apartments", "building:levels": "5"},
         "geometry": {"type": "MultiPolygon", "coordinates": [[lonlat(rect(20, 80, 50, 100))],
                                                              [lonlat(rect(60, 80, 70, 120))]]}},
        {"type": "Feature", "id": "way/3", "properties": {"height": 9}, "geometry": {
            "type": "Polygon", "coordinates": [lonlat(rotated)]}},
    ]
    (tmp_path / "osm.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    assert main(["city", "--from-geojson", str(tmp_path / "osm.geojson"), "--size", "200", "150",
                 str(tmp_path / "city.json")]) == 0
    out = capsys.readouterr().out
    assert "from 3 footprints" in out and "+proj=tmerc" in out and "heights from 2 height, 1 levels" in out
    city = load_city(tmp_path / "city.json")
    assert sorted(set(city.boxes[:, 4].tolist())) == [9.0, 15.0, 18.0]
    # the frame starts at the footprints' south-west corner, metric (20, 20): the courtyard centre is open
    xs = city.boxes[city.boxes[:, 4] == 18.0]
    assert city.boxes[:, :2].min(axis=0) == pytest.approx([0, 0], abs=0.01)  # slabs of slightly turned walls
    assert covered(xs[:, :4], np.array([[5.0, 20.0], [35.0, 20.0]])).all()  # the courtyard's ring ...
    assert not covered(xs[:, :4], np.array([[20.0, 20.0]])).any()  # ... around an open centre
    scenario = """
[city]
file = "city.json"
[uav]
start = [0.0, 0.0]
end = [150.0, 150.0]
altitude = 40.0
step = 50.0
battery = 10.0
samples_per_step = 4
[channel]
tx_power_dbm = 20.0
noise_dbm = -80.0
los = { alpha = 2.27, beta_db = -30.0, sigma_db = 1.4 }
nlos = { alpha = 3.64, beta_db = -35.0, sigma_db = 2.2 }
[[nodes]]
position = [45.0, 5.0]
known = true
[[nodes]]
position = [190.0, 140.0]
"""
    (tmp_path / "osm.toml").write_text(scenario)
    assert main(["oracle", str(tmp_path / "osm.toml"), "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["optimal_expected_data"] > 0 and plan["trajectory"][-1] == [150.0, 150.0]


# ---- untrusted input: heights, counts, sides -------------------------------------------------------------
@pytest.mark.parametrize("props, words", [
    ({"height": "1e999"}, ["features[0]", "height", "'1e999'"]),  # was written as Infinity
    ({"height": 10**400}, ["features[0]", "height"]),  # was an OverflowError
    ({"height": 1000.5}, ["features[0]", "height", "1000.5 m is not a building height"]),
    ({"height": "3300 ft"}, ["height", "1005.84 m is not a building height"]),
    ({"height": 0.005}, ["height", "between 0.01 and 1000 m"]),
    ({"building:levels": 1e308}, ["features[0]", "building:levels", "1e+308 levels"]),  # was Infinity
    ({"building:levels": 334}, ["building:levels", "334 levels x 3 m"]),
    ({"building:levels": "1e999"}, ["building:levels", "positive number of levels"]),
    ({"height": "12,5"}, ["height", "'12,5'"]),  # a decimal comma is not guessed
])
def test_absurd_heights_and_levels_are_refused_naming_the_feature(props, words):
    with pytest.raises(ScenarioError) as exc:
        city_from_geojson(feature(rect(0, 0, 3, 2), props), crs="metric")
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_heights_at_the_limits_are_kept():
    feats = collection(feature(rect(0, 0, 3, 2), {"height": 1000}), feature(rect(4, 0, 6, 2), {"building:levels": 333}),
                       feature(rect(7, 0, 9, 2), {"height": "0.01 m"}))
    city, _ = city_from_geojson(feats, crs="metric")
    assert city.boxes[:, 4].tolist() == [1000.0, 999.0, 0.01]


@pytest.mark.parametrize("kw, words", [(dict(resolution=1e-300), "`resolution`"), (dict(default_height=5000.0),
                                        "`default_height`"), (dict(size=(1e6, 50.0)), "`size`"),
                                       (dict(size=(float("nan"), 50.0)), "`size`")])
def test_absurd_options_are_refused_naming_the_parameter(kw, words):
    with pytest.raises(ScenarioError, match=words):
        city_from_geojson(feature(rect(0, 0, 3, 2)), crs="metric", **kw)


def test_counts_coordinates_and_the_default_map_are_bounded(monkeypatch):
    from skyharvest import limits

    with pytest.raises(ScenarioError, match="coordinates beyond the limit of 1e[+]07 m"):
        city_from_geojson(feature(rect(0, 0, 3e7, 2)), crs="metric", size=(10, 10))
    with pytest.raises(ScenarioError, match=r"map would be 200000 x 2 m"):
        city_from_geojson(feature(rect(0, 0, 2e5, 2)), crs="metric")
    with pytest.raises(ScenarioError, match="a ring must be a list of"):  # 10^400 was an OverflowError
        city_from_geojson({"type": "Polygon", "coordinates": [[[0, 0], [10**400, 0], [1, 1], [0, 0]]]}, crs="metric")
    tri = feature([(0, 0), (100, 0), (0, 60), (0, 0)])
    city, _ = city_from_geojson(tri, crs="metric", resolution=1.0)
    assert len(city.boxes) == 100  # one slab per metre of x
    monkeypatch.setattr(limits, "MAX_BUILDINGS", 50)
    with pytest.raises(ScenarioError, match=r"features\[0\]: cutting it into slabs of `resolution` 1 m"):
        city_from_geojson(tri, crs="metric", resolution=1.0)
    city_from_geojson(tri, crs="metric", resolution=2.5)  # 40 slabs: within
    with pytest.raises(ScenarioError, match="51 features, over the limit of 50"):
        city_from_geojson(collection(*[feature(rect(i, 0, i + 0.5, 1)) for i in range(51)]), crs="metric")


def test_no_box_is_a_sliver_the_city_file_would_refuse():
    # vertices 4 mm apart in x, and a footprint clipped 3 mm inside the map's edge
    feats = collection(feature([(0, 0), (10, 0), (10.004, 5), (0, 5), (0, 0)]),
                       feature(rect(20, 0, 30.003, 4)))
    city, rep = city_from_geojson(feats, crs="metric", size=(30.0, 10.0))
    b = city.boxes
    assert (b[:, 2] - b[:, 0]).min() >= 0.01 and (b[:, 3] - b[:, 1]).min() >= 0.01
    assert rep.clipped == 1 and rep.area_error < 0.05
    # vertices 4 mm apart inside a footprint: merged, not a 4 mm crack through the building
    wedge = feature([(0, 0), (10, 0), (10.004, 0), (20, 0), (20, 5), (0, 8), (0, 0)])
    city, _ = city_from_geojson(wedge, crs="metric")
    assert covered(city.boxes[:, :4], np.array([[10.002, 2.0], [9.99, 2.0], [10.02, 2.0]])).all()


# ---- rings: holes, order, orientation, repairs -------------------------------------------------------
def test_a_hole_outside_its_exterior_is_refused_not_made_a_building():
    with pytest.raises(ScenarioError, match=r"features\[0\]: polygon 0, ring 1: a hole outside its exterior"):
        city_from_geojson(feature(rect(0, 0, 30, 10), holes=[rect(40, 0, 50, 10)]), crs="metric", size=(60, 20))
    with pytest.raises(ScenarioError, match="ring 1: a hole outside"):  # rings in the wrong order
        city_from_geojson(feature(rect(10, 2, 20, 6), holes=[rect(0, 0, 30, 10)]), crs="metric")
    with pytest.raises(ScenarioError, match="ring 1: a hole outside"):  # half in, half out
        city_from_geojson(feature(rect(0, 0, 30, 10), holes=[rect(25, 2, 35, 6)]), crs="metric", size=(60, 20))


def test_ring_orientation_and_start_do_not_matter():
    ell = [(0, 0), (30, 0), (30, 10), (10, 10), (10, 25), (0, 25), (0, 0)]
    hole = rect(40, 5, 50, 12)
    ref, _ = city_from_geojson(collection(feature(ell), feature(rect(35, 0, 70, 20), holes=[hole])), crs="metric")
    turned = ell[:-1][::-1][2:] + ell[:-1][::-1][:3]
    city, _ = city_from_geojson(collection(feature(turned), feature(rect(35, 0, 70, 20)[::-1], holes=[hole[::-1]])),
                                crs="metric")
    np.testing.assert_allclose(city.boxes, ref.boxes, atol=1e-12)
    area = ((ref.boxes[:, 2] - ref.boxes[:, 0]) * (ref.boxes[:, 3] - ref.boxes[:, 1])).sum()
    assert area == pytest.approx(30 * 10 + 10 * 15 + 35 * 20 - 10 * 7)  # the hole is open, counted once


def test_a_self_intersecting_ring_is_repaired_and_counted():
    bowtie = [(0, 0), (20, 10), (20, 0), (0, 10), (0, 0)]  # two triangles meeting at (10, 5)
    city, rep = city_from_geojson(collection(feature(rect(30, 0, 34, 3)), feature(bowtie)), crs="metric")
    assert rep.repaired == 1 and rep.repair_note[0] == "features[1]" and "Self-intersection" in rep.repair_note[1]
    assert rep.footprint_area == pytest.approx(12 + 2 * 50)
    assert "1 footprints with invalid rings repaired" in city.meta["description"]
    pts = np.array([[2.0, 5.0], [10.0, 1.0], [18.0, 5.0], [10.0, 9.0]])  # in, out, in, out
    assert covered(city.boxes[:, :4], pts).tolist() == [True, False, True, False]


# ---- the crs member ------------------------------------------------------------------------------------
def _asymmetric_lonlat():
    """Two footprints near Sophia Antipolis, 100 m east x 40 m north and 25 m x 60 m, as lon/lat."""
    fwd = Transformer.from_crs("+proj=tmerc +lat_0=43.6 +lon_0=7.05 +ellps=WGS84", "EPSG:4326", always_xy=True)
    rings = [rect(0, 0, 100, 40), rect(150, 70, 175, 130)]
    return [[list(fwd.transform(x, y)) for x, y in r] for r in rings]


def _in_crs(rings_lonlat, epsg):
    to = Transformer.from_crs("EPSG:4326", epsg, always_xy=True)
    return [[list(to.transform(lon, lat)) for lon, lat in r] for r in rings_lonlat]


@pytest.mark.parametrize("member", ["EPSG:3857", {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::3857"}},
                                    {"type": "EPSG", "properties": {"code": 3857}},
                                    "http://www.opengis.net/def/crs/EPSG/0/3857"])
def test_a_web_mercator_crs_member_is_honoured(member):
    lonlat = _asymmetric_lonlat()
    ref, _ = city_from_geojson(collection(*[feature(r) for r in lonlat]))
    data = collection(*[feature(r) for r in _in_crs(lonlat, "EPSG:3857")])
    data["crs"] = member
    city, rep = city_from_geojson(data)
    assert rep.source_crs == "EPSG:3857 (WGS 84 / Pseudo-Mercator)"
    np.testing.assert_allclose(city.boxes, ref.boxes, atol=1e-6)
    assert city.size == pytest.approx(ref.size, abs=1e-6)
    # metres on the ground, not Web Mercator units (which are 1/cos(43.6 deg) = 1.38 times larger here)
    for first, sides in ((True, [100, 40]), (False, [25, 60])):
        b = city.boxes[(city.boxes[:, 0] < 120) == first]
        np.testing.assert_allclose(b[:, 2:4].max(axis=0) - b[:, :2].min(axis=0), sides, atol=0.01)
    assert "EPSG:3857" in city.meta["description"]


def test_a_national_grid_and_the_lonlat_crs_members():
    lonlat = _asymmetric_lonlat()
    ref, _ = city_from_geojson(collection(*[feature(r) for r in lonlat]))
    data = collection(*[feature(r) for r in _in_crs(lonlat, "EPSG:2154")])  # Lambert-93, France
    data["crs"] = {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::2154"}}
    np.testing.assert_allclose(city_from_geojson(data)[0].boxes, ref.boxes, atol=1e-3)
    for member in ("urn:ogc:def:crs:OGC:1.3:CRS84", "EPSG:4326", None):
        data = collection(*[feature(r) for r in lonlat])
        data["crs"] = member
        np.testing.assert_array_equal(city_from_geojson(data)[0].boxes, ref.boxes)


@pytest.mark.parametrize("member, crs, words", [
    ("EPSG:3857", "metric", "the file's crs member names EPSG:3857, but `crs='metric'`"),
    ({"type": "link", "properties": {"href": "http://example.org/crs"}}, "lonlat", "a linked CRS is not fetched"),
    ("/etc/passwd", "lonlat", "'/etc/passwd' is not a CRS name this tool reads"),
    ("+proj=merc", "lonlat", "is not a CRS name"),
    ("EPSG:99999", "lonlat", "EPSG:99999 is not a CRS known to pyproj"),
    ("EPSG:4978", "lonlat", "not a geographic or projected CRS"),
    ("EPSG:" + "9" * 40, "lonlat", "is not a CRS name"),
    (["EPSG:3857"], "lonlat", "expected a named CRS"),
])
def test_crs_members_that_cannot_be_honoured_are_refused(member, crs, words):
    data = collection(feature(rect(0, 0, 3, 2)))
    data["crs"] = member
    with pytest.raises(ScenarioError, match=f"^GeoJSON: .*{re.escape(words)}") as exc:
        city_from_geojson(data, crs=crs)
    assert "\n" not in str(exc.value)


def test_a_crs_member_below_the_top_is_refused():
    f = feature(rect(0, 0, 3, 2))
    f["crs"] = "EPSG:3857"
    with pytest.raises(ScenarioError, match=r"features\[0\]: crs: a crs member is only read at the top"):
        city_from_geojson(collection(f), crs="metric")
    g = feature(rect(0, 0, 3, 2))
    g["geometry"]["crs"] = "EPSG:3857"
    with pytest.raises(ScenarioError, match=r"features\[0\]: crs: a crs member is only read at the top"):
        city_from_geojson(collection(g))


def test_a_bare_feature_or_geometry_carries_its_crs_member_at_its_top():
    lonlat = _asymmetric_lonlat()
    ref, _ = city_from_geojson(feature(lonlat[0]))
    merc = _in_crs(lonlat, "EPSG:3857")[0]
    bare = {"type": "Polygon", "coordinates": [merc], "crs": "EPSG:3857"}
    city, _ = city_from_geojson(bare, default_height=10.0)
    np.testing.assert_allclose(city.boxes, ref.boxes, atol=1e-6)
    one = {**feature(merc), "crs": "EPSG:3857"}
    np.testing.assert_allclose(city_from_geojson(one)[0].boxes, ref.boxes, atol=1e-6)


# ---- files: special, oversized, deep -------------------------------------------------------------------
def test_special_deep_and_undecodable_geojson_files_are_refused_in_one_line(tmp_path, capsys):
    import os

    os.mkfifo(tmp_path / "fifo.geojson")
    (tmp_path / "deep.geojson").write_text('{"type": "FeatureCollection", "features": ' + "[" * 100 + "]" * 100 + "}")
    (tmp_path / "latin1.geojson").write_bytes(b'{"type": "FeatureCollection", "name": "caf\xe9", "features": []}')
    for name, words in (("fifo", "not a regular file"), ("deep", "nested deeper than 64"), ("latin1", "not UTF-8")):
        line = _error(["city", "--from-geojson", str(tmp_path / f"{name}.geojson"), str(tmp_path / "out.json")], capsys)
        assert f"{name}.geojson" in line and words in line, line
    assert not (tmp_path / "out.json").exists()


def test_overlapping_holes_are_one_open_area_and_counted_as_repaired():
    f = feature(rect(0, 0, 40, 20), holes=[rect(5, 5, 20, 15), rect(15, 5, 30, 15)])  # the holes share 5 x 10
    city, rep = city_from_geojson(f, crs="metric")
    assert rep.repaired == 1 and rep.footprint_area == pytest.approx(40 * 20 - 25 * 10)
    pts = np.array([[17.5, 10.0], [10.0, 10.0], [27.0, 10.0], [35.0, 10.0], [17.5, 2.0]])
    assert covered(city.boxes[:, :4], pts).tolist() == [False, False, False, True, True]


def test_a_crack_under_a_centimetre_is_closed():
    """footprint_boxes.slab_boxes: a slit 5 mm wide cut into a footprint from its east side (a "C" whose
    arms are 5 mm apart) closes: every slab holds one interval across it, the city has no crack there;
    a slit 5 cm wide stays open."""
    def c_shape(gap):
        lo, hi = 5.0 - gap / 2, 5.0 + gap / 2
        return feature([(0, 0), (10, 0), (10, lo), (1, lo), (1, hi), (10, hi), (10, 10), (0, 10), (0, 0)])

    city, _ = city_from_geojson(c_shape(0.005), crs="metric", size=(20.0, 20.0))
    assert covered(city.boxes[:, :4], np.array([[x, 5.0] for x in (2.0, 5.0, 9.5)])).all()
    assert (city.boxes[:, 3] - city.boxes[:, 1]).max() == pytest.approx(10.0)  # one box spans the closed crack
    city, _ = city_from_geojson(c_shape(0.05), crs="metric", size=(20.0, 20.0))
    assert not covered(city.boxes[:, :4], np.array([[x, 5.0] for x in (2.0, 5.0, 9.5)])).any()


def test_a_long_crs_name_is_quoted_whole_up_to_60_characters_then_cut():
    """geojson_crs: the refused name is echoed as its repr when that is at most 60 characters, else as its
    first 57 characters and "..." (the error stays one short line)."""
    def refusal(name):
        data = collection(feature(rect(0, 0, 3, 2)))
        data["crs"] = name
        with pytest.raises(ScenarioError) as exc:
            city_from_geojson(data, crs="lonlat")
        return str(exc.value)

    whole = "+proj=" + "x" * 52  # repr: 60 characters
    assert f"crs: '{whole}' is not a CRS name" in refusal(whole)
    long = whole + "y"  # repr: 61 characters
    assert f"crs: {repr(long)[:57]}... is not a CRS name" in refusal(long)


@pytest.mark.parametrize("levels", [[4], True, {"n": 4}, " " * 45 + "4"])
def test_levels_that_are_not_a_short_number_are_refused_naming_the_key(levels):
    """A level count is a number or a short text holding one: a list, a boolean, an object, or a text over 40
    characters (however it pads a number) is refused in one line naming the feature and the key."""
    # catches: city_geojson.py _parse_levels `isinstance(value, str) and len(value) <= 40` -> `or` (a traceback
    # for the non-strings, the padded text taken as 4 levels)
    with pytest.raises(ScenarioError) as exc:
        city_from_geojson(feature(rect(0, 0, 3, 2), {"building:levels": levels}), crs="metric")
    assert str(exc.value).startswith("GeoJSON: features[0]: building:levels: must be a positive number of levels")
