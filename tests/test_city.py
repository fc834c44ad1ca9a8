"""The city (docs/model.md section 3): JSON files, the builtin EURECOM city, the Manhattan generator and its
truncated-Rayleigh heights."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from skyharvest.city import (
    BUILTIN_CITIES,
    builtin_city,
    city_from_dict,
    generate_city,
    load_city,
    save_city,
    truncated_rayleigh,
)
from skyharvest.errors import ScenarioError, SkyharvestError

EURECOM = "eurecom-urban-600x800"


def _building(**kw):
    b = {"x_min": 10.0, "y_min": 20.0, "x_max": 30.0, "y_max": 50.0, "height": 12.0}
    b.update(kw)
    return b


def _city_dict(**kw):
    d = {"name": "test", "size": [100.0, 120.0], "buildings": [_building(), _building(x_min=40, x_max=60)]}
    d.update(kw)
    return d


# ---------------------------------------------------------------------------------------------------
# Loading and saving.
# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [lambda: builtin_city(EURECOM), lambda: generate_city((250.0, 330.0), seed=4),
                                  lambda: city_from_dict(_city_dict(buildings=[]))])
def test_save_then_load_roundtrip(tmp_path, make):
    city = make()
    path = save_city(city, tmp_path / "sub" / "city.json")
    assert path.exists()
    back = load_city(path)
    assert back.name == city.name
    assert back.size == city.size
    assert back.boxes.shape == city.boxes.shape
    assert np.array_equal(back.boxes, city.boxes)  # bit-exact: JSON floats round-trip
    assert back.meta == city.meta
    assert json.loads(path.read_text())["buildings"] == city.to_dict()["buildings"]


def test_integers_are_accepted_as_numbers(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"name": "ints", "size": [100, 80],
                             "buildings": [{"x_min": 0, "y_min": 0, "x_max": 10, "y_max": 5, "height": 3}]}))
    city = load_city(p)
    assert city.size == (100.0, 80.0)
    assert np.array_equal(city.boxes, [[0.0, 0.0, 10.0, 5.0, 3.0]])
    assert city.boxes.dtype == np.float64


def test_save_is_atomic_and_refuses_to_overwrite(tmp_path):
    a = generate_city((200.0, 200.0), seed=1)
    b = generate_city((200.0, 200.0), seed=2)
    path = tmp_path / "city.json"
    save_city(a, path)
    before = path.read_bytes()
    with pytest.raises(SkyharvestError, match="already exists"):
        save_city(b, path)
    assert path.read_bytes() == before  # untouched
    assert np.array_equal(load_city(path).boxes, a.boxes)
    save_city(b, path, overwrite=True)
    assert np.array_equal(load_city(path).boxes, b.boxes)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["city.json"]  # no temporary left behind


def test_a_failed_save_leaves_no_file_and_no_partial_write(tmp_path, monkeypatch):
    path = tmp_path / "city.json"
    old = generate_city((200.0, 200.0), seed=1)
    new = generate_city((200.0, 200.0), seed=2)

    def half_write(self, text, *args, **kwargs):  # the disk fills up half way through
        with open(self, "w") as fh:
            fh.write(text[: len(text) // 2])
        raise OSError("No space left on device")

    monkeypatch.setattr(Path, "write_text", half_write)
    with pytest.raises((OSError, SkyharvestError), match="city.json"):  # the target named, not a temporary
        save_city(new, path)
    assert list(tmp_path.iterdir()) == []  # neither the target nor a temporary
    monkeypatch.undo()
    save_city(old, path)
    before = path.read_bytes()
    monkeypatch.setattr(Path, "write_text", half_write)
    with pytest.raises((OSError, SkyharvestError)):
        save_city(new, path, overwrite=True)
    monkeypatch.undo()
    assert path.read_bytes() == before  # the old file is intact, not half replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["city.json"]


# ---------------------------------------------------------------------------------------------------
# Every city-file error is one ScenarioError line naming the key.
# ---------------------------------------------------------------------------------------------------
BAD_CITIES = {
    # id: (file text, substrings the message must contain)
    "not JSON": ("{name: 'x'", ["not readable JSON"]),
    "empty file": ("", ["not readable JSON"]),
    "trailing garbage": (json.dumps(_city_dict()) + " }", ["not readable JSON"]),
    "not an object": (json.dumps([1, 2]), ["JSON object"]),
    "missing name": (json.dumps({k: v for k, v in _city_dict().items() if k != "name"}), ["missing key", "'name'"]),
    "missing size": (json.dumps({k: v for k, v in _city_dict().items() if k != "size"}), ["missing key", "'size'"]),
    "missing buildings": (json.dumps({"name": "x", "size": [1, 1]}), ["missing key", "'buildings'"]),
    "unknown key": (json.dumps(_city_dict(colour="red")), ["unknown key", "'colour'"]),
    "name not a string": (json.dumps(_city_dict(name=3)), ["name"]),
    "size a string": (json.dumps(_city_dict(size="600x800")), ["size"]),
    "size one number": (json.dumps(_city_dict(size=[600])), ["size"]),
    "size three numbers": (json.dumps(_city_dict(size=[600, 800, 10])), ["size"]),
    "size zero": (json.dumps(_city_dict(size=[0, 800])), ["size"]),
    "size negative": (json.dumps(_city_dict(size=[600, -1])), ["size"]),
    "size bool": (json.dumps(_city_dict(size=[True, 800])), ["size"]),
    "size string number": (json.dumps(_city_dict(size=["600", 800])), ["size"]),
    "size infinite": ('{"name": "x", "size": [Infinity, 800], "buildings": []}', ["size"]),
    "size NaN": ('{"name": "x", "size": [NaN, 800], "buildings": []}', ["size"]),
    "size huge integer": ('{"name": "x", "size": [1' + "0" * 400 + ', 800], "buildings": []}', ["size"]),
    "integer too long to parse": ('{"name": "x", "size": [1' + "0" * 5000 + ', 800], "buildings": []}',
                                  ["not readable JSON"]),
    "buildings not a list": (json.dumps(_city_dict(buildings={"a": 1})), ["buildings"]),
    "building not an object": (json.dumps(_city_dict(buildings=[[0, 0, 1, 1, 1]])), ["buildings[0]"]),
    "building missing height": (json.dumps(_city_dict(buildings=[{k: v for k, v in _building().items()
                                                                  if k != "height"}])),
                                ["buildings[0]", "missing key", "'height'"]),
    "building unknown key": (json.dumps(_city_dict(buildings=[_building(roof="flat")])),
                             ["buildings[0]", "unknown key", "'roof'"]),
    "building string number": (json.dumps(_city_dict(buildings=[_building(x_min="10")])), ["buildings[0].x_min"]),
    "building bool height": (json.dumps(_city_dict(buildings=[_building(height=True)])), ["buildings[0].height"]),
    "building null": (json.dumps(_city_dict(buildings=[_building(y_max=None)])), ["buildings[0].y_max"]),
    "building NaN": ('{"name": "x", "size": [9, 9], "buildings": [{"x_min": NaN, "y_min": 0, "x_max": 1, '
                     '"y_max": 1, "height": 1}]}', ["buildings[0].x_min"]),
    "building huge integer": ('{"name": "x", "size": [9, 9], "buildings": [{"x_min": 0, "y_min": 0, "x_max": 1, '
                              '"y_max": 1, "height": 1' + "0" * 400 + '}]}', ["buildings[0].height"]),
    "x_min == x_max": (json.dumps(_city_dict(buildings=[_building(x_min=30.0)])), ["buildings[0]", "x_max", "x_min"]),
    "x_min > x_max": (json.dumps(_city_dict(buildings=[_building(x_min=31.0)])), ["buildings[0]", "x_max", "x_min"]),
    "y_min >= y_max": (json.dumps(_city_dict(buildings=[_building(y_min=60.0)])), ["buildings[0]", "y_max", "y_min"]),
    "height zero": (json.dumps(_city_dict(buildings=[_building(height=0)])), ["buildings[0].height"]),
    "height negative": (json.dumps(_city_dict(buildings=[_building(height=-2.5)])), ["buildings[0].height"]),
    "second building bad": (json.dumps(_city_dict(buildings=[_building(), _building(height=-1)])),
                            ["buildings[1].height"]),
}


@pytest.mark.parametrize("case", list(BAD_CITIES))
def test_bad_city_file_is_one_scenario_error_line(tmp_path, case):
    text, needles = BAD_CITIES[case]
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_city(path)
    msg = str(info.value)
    assert "\n" not in msg, msg
    assert str(path) in msg  # says which file
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"


def test_bad_city_dict_names_the_key():
    with pytest.raises(ScenarioError, match=r"^here: buildings\[0\]\.height: "):
        city_from_dict(_city_dict(buildings=[_building(height=0)]), origin="here")
    with pytest.raises(ScenarioError, match="JSON object"):
        city_from_dict("not a dict")


def test_missing_or_unreadable_city_file(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        load_city(tmp_path / "nope.json")
    with pytest.raises(ScenarioError, match=r": unreadable \(a directory\)$"):
        load_city(tmp_path)  # a directory
    bad = tmp_path / "latin1.json"
    bad.write_bytes(b'{"name": "caf\xe9"}')
    with pytest.raises(ScenarioError, match=r"unreadable \(not UTF-8 text"):
        load_city(bad)


def test_good_file_with_description_and_source(tmp_path):
    p = tmp_path / "ok.json"
    p.write_text(json.dumps(_city_dict(description="d", source="s")))
    city = load_city(p)
    assert city.meta == {"description": "d", "source": "s"}
    assert len(city.boxes) == 2


# ---------------------------------------------------------------------------------------------------
# The builtin city.
# ---------------------------------------------------------------------------------------------------
def test_builtin_eurecom_city():
    city = builtin_city(EURECOM)
    assert EURECOM in BUILTIN_CITIES
    assert city.name == EURECOM
    assert city.size == (600.0, 800.0)
    assert city.boxes.shape == (186, 5)
    h = city.boxes[:, 4]
    assert h.min() >= 5.0 and h.max() <= 41.0
    assert h.min() == pytest.approx(5.0, abs=0.5) and h.max() > 40.0  # spans the stated 5-41 m
    assert city.max_height == h.max()
    b = city.boxes
    assert np.all(b[:, 0] < b[:, 2]) and np.all(b[:, 1] < b[:, 3])
    assert np.all(b[:, :2] >= 0) and np.all(b[:, 2] <= 600) and np.all(b[:, 3] <= 800)
    assert not city.boxes.flags.writeable


def test_builtin_city_is_the_published_file_and_has_its_licence():
    import hashlib
    from importlib import resources

    folder = resources.files("skyharvest") / "data" / "cities"
    assert (folder / f"{EURECOM}.LICENSE.txt").is_file()
    # SHA-256 of the city file published with the paper's scenario; its boxes, summed here as a second check
    data = (folder / f"{EURECOM}.json").read_bytes()
    assert hashlib.sha256(data).hexdigest() == "e25e5f4c9f8f71a003216ba89ad09e7bb48e7edaed61a0fcdb3ec85fb093e482"
    b = builtin_city(EURECOM).boxes
    footprint = ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])).sum()
    assert footprint == pytest.approx(634555.3006230001, rel=1e-12)  # every box's footprint, overlaps counted


def test_unknown_builtin_city():
    with pytest.raises(ScenarioError, match="unknown city 'atlantis'"):
        builtin_city("atlantis")


# ---------------------------------------------------------------------------------------------------
# The generator.
# ---------------------------------------------------------------------------------------------------
def _blocks(length: float, block: float, street: float) -> list[tuple[float, float]]:
    """Block intervals along one axis: a street at 0, then block, street, block, ... cut at the edge."""
    out, x = [], street
    while x < length - 1e-9:
        out.append((x, min(x + block, length)))
        x += block + street
    return out


GEN_CASES = [
    dict(size=(600.0, 800.0), seed=0),
    dict(size=(1000.0, 450.0), seed=3, block=(60.0, 90.0), street=15.0, lots=(3, 2), fill=0.7),
    dict(size=(155.0, 333.0), seed=9, block=(40.0, 40.0), street=10.0, lots=(1, 4), height_range=(8.0, 12.0)),
    dict(size=(300.0, 300.0), seed=5, street=0.0, lots=(2, 3), height_scale=40.0, height_range=(20.0, 30.0)),
]


@pytest.mark.parametrize("kw", GEN_CASES)
def test_generator_reproducible_by_seed(kw):
    a, b = generate_city(**kw), generate_city(**kw)
    assert np.array_equal(a.boxes, b.boxes) and a.name == b.name
    other = generate_city(**{**kw, "seed": kw["seed"] + 1})
    assert other.name != a.name
    assert not (a.boxes.shape == other.boxes.shape and np.array_equal(a.boxes, other.boxes))


@pytest.mark.parametrize("kw", GEN_CASES)
def test_generated_buildings_lie_in_blocks_inside_the_map(kw):
    city = generate_city(**kw)
    lx, ly = kw["size"]
    block, street = kw.get("block", (80.0, 100.0)), kw.get("street", 20.0)
    lots = kw.get("lots", (2, 2))
    b = city.boxes
    assert city.size == (lx, ly)
    assert len(b) > 0
    assert np.all(b[:, 0] >= 0) and np.all(b[:, 1] >= 0) and np.all(b[:, 2] <= lx) and np.all(b[:, 3] <= ly)
    assert np.all(b[:, 0] < b[:, 2]) and np.all(b[:, 1] < b[:, 3])
    bx, by = _blocks(lx, block[0], street), _blocks(ly, block[1], street)
    tol = 1e-9
    for x0, y0, x1, y1, _ in b:
        in_x = any(lo - tol <= x0 and x1 <= hi + tol for lo, hi in bx)
        in_y = any(lo - tol <= y0 and y1 <= hi + tol for lo, hi in by)
        assert in_x and in_y, f"building {[x0, y0, x1, y1]} is not inside one block"
    # Lots tile their block: with fill = 1 every block is covered exactly, by blocks x lots buildings.
    if kw.get("fill", 1.0) == 1.0:
        assert len(b) == len(bx) * len(by) * lots[0] * lots[1]
        area = ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])).sum()
        blocks_area = sum(h - l for l, h in bx) * sum(h - l for l, h in by)
        assert area == pytest.approx(blocks_area, rel=1e-12)
    else:
        assert len(b) < len(bx) * len(by) * lots[0] * lots[1]
    # Streets are free: the centre line of the first street, and the map's corner, are outside buildings.
    if street > 0:
        ys = np.linspace(0, ly, 50)
        assert not city.inside_building(np.column_stack([np.full(50, street / 2), ys])).any()
        assert not city.inside_building(np.column_stack([ys * lx / ly, np.full(50, street / 2)])).any()


@pytest.mark.parametrize("kw", GEN_CASES)
def test_generated_heights_within_range(kw):
    lo, hi = kw.get("height_range", (5.0, 40.0))
    h = generate_city(**kw).boxes[:, 4]
    assert np.all(h >= lo) and np.all(h <= hi)
    assert h.std() > 0  # drawn, not constant


def test_generator_fill_fraction():
    full = generate_city((2000.0, 2000.0), seed=1)
    half = generate_city((2000.0, 2000.0), seed=1, fill=0.5)
    assert 0.4 < len(half.boxes) / len(full.boxes) < 0.6
    assert len(generate_city((500.0, 500.0), seed=1, fill=0.0).boxes) == 0


def test_generated_heights_follow_the_truncated_rayleigh_law():
    city = generate_city((4000.0, 4000.0), seed=11)  # about 4,800 buildings
    h = city.boxes[:, 4]
    assert len(h) > 3000
    assert stats.kstest(h, lambda x: _trunc_rayleigh_cdf(x, 15.0, 5.0, 40.0)).pvalue > 1e-3


# ---------------------------------------------------------------------------------------------------
# Truncated Rayleigh sampling against its closed-form CDF.
# ---------------------------------------------------------------------------------------------------
def _trunc_rayleigh_cdf(x, scale, lo, hi):
    r = lambda v: 1.0 - np.exp(-(np.asarray(v, dtype=float) ** 2) / (2.0 * scale**2))  # noqa: E731
    return np.clip((r(x) - r(lo)) / (r(hi) - r(lo)), 0.0, 1.0)


@pytest.mark.parametrize("scale, lo, hi", [(15.0, 5.0, 40.0), (3.0, 5.0, 10.0), (50.0, 0.0, 20.0), (10.0, 0.0, 1e3)])
def test_truncated_rayleigh_matches_its_cdf(scale, lo, hi):
    rng = np.random.default_rng(2024)
    n = 20_000
    x = truncated_rayleigh(rng, scale, lo, hi, n)
    assert x.shape == (n,)
    assert np.all(x >= lo) and np.all(x <= hi)
    res = stats.kstest(x, lambda v: _trunc_rayleigh_cdf(v, scale, lo, hi))
    # With n = 20k, p > 0.1 % means D < ~0.0138: a correct sampler passes, a biased one fails (see below).
    assert res.pvalue > 1e-3, res


def test_truncated_rayleigh_ks_test_has_power():
    # The same KS check rejects the untruncated law and a 5 % wrong scale: the threshold means something.
    rng = np.random.default_rng(2024)
    x = truncated_rayleigh(rng, 15.0, 5.0, 40.0, 20_000)
    assert stats.kstest(x, stats.rayleigh(scale=15.0).cdf).pvalue < 1e-6
    assert stats.kstest(x, lambda v: _trunc_rayleigh_cdf(v, 15.75, 5.0, 40.0)).pvalue < 1e-6


def test_truncated_rayleigh_is_reproducible_and_degenerate_range():
    a = truncated_rayleigh(np.random.default_rng(5), 15.0, 5.0, 40.0, 100)
    b = truncated_rayleigh(np.random.default_rng(5), 15.0, 5.0, 40.0, 100)
    assert np.array_equal(a, b)
    assert np.all(truncated_rayleigh(np.random.default_rng(5), 15.0, 7.0, 7.0, 10) == 7.0)


# ---------------------------------------------------------------------------------------------------
# Point queries used to validate nodes.
# ---------------------------------------------------------------------------------------------------
def test_inside_building_is_the_open_interior_below_the_roof():
    city = city_from_dict(_city_dict(buildings=[_building()]))  # [10, 30] x [20, 50] x [0, 12]
    pts = np.array([[20, 30], [10, 30], [30, 50], [20, 20], [9.99, 30], [10.01, 20.01]])
    assert city.inside_building(pts).tolist() == [True, False, False, False, False, True]
    assert city.inside_building(np.array([20.0, 30.0]), z=11.9).tolist() == [True]
    assert city.inside_building(np.array([20.0, 30.0]), z=12.0).tolist() == [False]
    assert city.inside_map(np.array([[0, 0], [100, 120], [100.1, 5], [-1, 5]])).tolist() == [True, True, False, False]


# ---------------------------------------------------------------------------------------------------
# Limits: a city that validates can be gridded, meshed and written back.
# ---------------------------------------------------------------------------------------------------
def _load(tmp_path, data) -> str:
    path = tmp_path / "c.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ScenarioError) as info:
        load_city(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"city file {path}: "), msg
    return msg


@pytest.mark.parametrize("key, value, words", [
    ("x_max", 1e12, ["buildings[0].x_max", "coordinate limit of 1e+07 m"]),
    ("x_min", -1e12, ["buildings[0].x_min", "coordinate limit"]),
    # the map is 100 x 120 (not square): x may reach 200, y 240; the bounds are per axis
    ("x_max", 201.0, ["buildings[0].x_max", "too far outside the map", "x = -100 .. 200 m"]),
    ("y_max", 241.0, ["buildings[0].y_max", "y = -120 .. 240 m"]),
    ("x_min", -101.0, ["buildings[0].x_min", "x = -100 .. 200 m"]),
    ("x_max", 10.005, ["buildings[0].x_max", "at least 0.01 m"]),
    ("height", 1000.5, ["buildings[0].height", "between 0.01 and 1000 m"]),
    ("height", 0.005, ["buildings[0].height"]),
])
def test_buildings_beyond_the_limits_are_refused(tmp_path, key, value, words):
    msg = _load(tmp_path, _city_dict(buildings=[_building(**{key: value})]))
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("key, value", [("x_max", 200.0), ("y_max", 240.0), ("x_min", -100.0), ("y_min", -120.0),
                                        ("x_max", 10.01), ("height", 1000.0), ("height", 0.01)])
def test_buildings_at_the_limits_are_accepted(tmp_path, key, value):
    path = tmp_path / "c.json"
    path.write_text(json.dumps(_city_dict(buildings=[_building(**{key: value})])))
    assert load_city(path).boxes[0, ("x_min", "y_min", "x_max", "y_max", "height").index(key)] == value


@pytest.mark.parametrize("size, ok", [([100_000.0, 5.0], True), ([100_000.5, 5.0], False), ([5.0, 1e9], False),
                                      ([0.01, 3.0], True), ([0.005, 3.0], False)])
def test_city_sides_are_bounded(tmp_path, size, ok):
    data = _city_dict(size=size, buildings=[])
    if ok:
        path = tmp_path / "c.json"
        path.write_text(json.dumps(data))
        assert load_city(path).size == tuple(size)
    else:
        assert "size: each side must be between 0.01 and 100000 m" in _load(tmp_path, data)


def test_too_many_buildings_and_non_string_metadata(tmp_path, monkeypatch):
    from skyharvest import limits

    monkeypatch.setattr(limits, "MAX_BUILDINGS", 2)
    city_from_dict(_city_dict())  # two: at the limit
    assert "3 buildings, over the limit of 2" in _load(tmp_path, _city_dict(buildings=[_building()] * 3))
    monkeypatch.undo()
    assert "description: must be a string" in _load(tmp_path, _city_dict(description={"a": [1]}))


def test_special_oversized_and_deep_city_files_are_refused_without_blocking(tmp_path, monkeypatch):
    import os

    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    with pytest.raises(ScenarioError, match=r"fifo.json: unreadable \(not a regular file"):
        load_city(fifo)  # a blocking open would hang here
    deep = tmp_path / "deep.json"
    deep.write_text('{"name": "x", "size": [1, 1], "buildings": ' + "[" * 70 + "]" * 70 + "}")
    with pytest.raises(ScenarioError, match="nested deeper than 64 levels"):
        load_city(deep)
    from skyharvest import limits

    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps(_city_dict()))
    monkeypatch.setattr(limits, "MAX_TEXT_FILE_BYTES", ok.stat().st_size - 1)
    with pytest.raises(ScenarioError, match="over the limit of"):
        load_city(ok)


@pytest.mark.parametrize("kw, name", [
    (dict(size=(1e9, 800.0)), "size"),  # the grid loop would run for hours
    (dict(block=(1e-300, 100.0)), "block"),  # x0 + block == x0: the loop would never end
    (dict(block=(80.0, 0.015), lots=(2, 2)), "block"),  # lots of 7.5 mm
    (dict(lots=(10**9, 2)), "lots"),
    (dict(lots=(2.0, 2)), "lots"),
    (dict(street=float("nan")), "street"),
    (dict(street=-1.0), "street"),
    (dict(fill=1.5), "fill"),
    (dict(height_scale=1e300), "height_scale"),
    (dict(height_range=(30.0, 10.0)), "height_range"),
    (dict(height_range=(5.0, 2000.0)), "height_range"),
    (dict(seed=-1), "seed"),
    (dict(size=(100_000.0, 100_000.0)), "size"),  # ~3e6 lots, over MAX_BUILDINGS
])
def test_generator_refuses_arguments_that_would_hang_naming_the_parameter(kw, name):
    import time

    t = time.perf_counter()
    with pytest.raises(ScenarioError) as info:
        generate_city(**kw)
    assert time.perf_counter() - t < 1.0
    msg = str(info.value)
    assert msg.startswith(f"`{name}`") and "\n" not in msg, msg


def test_generator_leaves_out_a_sliver_block_and_its_city_file_reads_back(tmp_path):
    # 620.005 m: the far block would be 5 mm wide, its two lots 2.5 mm; the 620 m city has no such block.
    sliver, plain = generate_city((620.005, 330.0), seed=2), generate_city((620.0, 330.0), seed=2)
    np.testing.assert_array_equal(sliver.boxes, plain.boxes)
    save_city(sliver, tmp_path / "s.json")
    np.testing.assert_array_equal(load_city(tmp_path / "s.json").boxes, sliver.boxes)


def test_the_largest_generated_city_within_the_limits_is_built():
    city = generate_city((2000.0, 1500.0), block=(10.0, 8.0), street=2.0, lots=(2, 2))
    nx, ny = len(_blocks(2000.0, 10.0, 2.0)), len(_blocks(1500.0, 8.0, 2.0))
    assert len(city.boxes) == nx * ny * 4 == 167 * 150 * 4  # x: blocks start at 2, 14, ..., 1994 (cut to 6 m)


@pytest.mark.parametrize("kw", GEN_CASES + [dict(size=(620.005, 330.0), seed=2), dict(size=(19.0, 50.0), street=20.0)])
def test_the_buildings_bound_is_an_upper_bound_and_tight_within_one_block_per_axis(kw):
    from skyharvest.city import generated_buildings_bound

    full = {**kw, "fill": 1.0}
    n = len(generate_city(**full).boxes)
    block, street, lots = kw.get("block", (80.0, 100.0)), kw.get("street", 20.0), kw.get("lots", (2, 2))
    bound = generated_buildings_bound(kw["size"], block, street, lots)
    bx, by = len(_blocks(kw["size"][0], block[0], street)), len(_blocks(kw["size"][1], block[1], street))
    assert n <= bound <= (bx + 1) * (by + 1) * lots[0] * lots[1]


@pytest.mark.parametrize("scale, lo, hi", [(0.5, 5.0, 40.0), (1.0, 30.0, 31.0), (0.01, 5.0, 5.5)])
def test_truncated_rayleigh_far_in_the_tail_is_not_all_at_the_top(scale, lo, hi):
    # Given x > lo, x^2 - lo^2 is exponential with mean 2 scale^2 (hand-derived from the density), so the
    # conditional CDF is (1 - exp(-(x^2 - lo^2) / 2s^2)) / (1 - exp(-(hi^2 - lo^2) / 2s^2)), no rounding to 1.
    x = truncated_rayleigh(np.random.default_rng(8), scale, lo, hi, 20_000)
    assert np.all(x >= lo) and np.all(x <= hi)

    def cdf(v):
        return -np.expm1(-(np.asarray(v) ** 2 - lo**2) / (2 * scale**2)) / -np.expm1(-(hi**2 - lo**2) / (2 * scale**2))

    assert stats.kstest(x, cdf).pvalue > 1e-3
    assert np.median(x) < lo + 2 * scale**2 / lo  # near the bottom (the old sampler gave hi for every draw)
    city = generate_city((300.0, 300.0), height_scale=scale, height_range=(lo, hi))
    assert city.boxes[:, 4].max() < hi
