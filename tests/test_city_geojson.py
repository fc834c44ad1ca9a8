"""Real cities from GeoJSON (docs/model.md section 12), on small footprints built here: rectangles exact,
L-shapes and courtyards exact, rotated footprints within the reported area error (checked by sampling),
lon/lat projected as pyproj projects them, heights parsed as documented, bad features refused in one line,
and the paper city written as GeoJSON gives the paper optimum."""

import json
import math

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
                                           (" 7.5 metres", 7.5), ("40 ft", 12.192), ("10'", 3.048), (".5", 0.5)])
def test_heights_are_parsed_as_documented(value, metres):
    assert parse_length(value) == pytest.approx(metres)
    city, _ = city_from_geojson(feature(rect(0, 0, 1, 1), {"height": value}), crs="metric")
    assert city.boxes[0, 4] == pytest.approx(metres)


@pytest.mark.parametrize("value", ["tall", "12;15", "12,5", "12 km", "", None, True, [12]])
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
