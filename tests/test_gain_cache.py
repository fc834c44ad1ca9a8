"""The ray-tracing cache: served on the second build, invalidated by any input, never trusting a bad file.

The tracer is replaced by a counting fake (deterministic maps from the node position), so these tests check
the cache logic alone in milliseconds; test_raytracing.py does one round trip through Sionna itself.
"""

import json
import os
import pickle

import numpy as np
import pytest

import skyharvest.raytracing as rtmod
from skyharvest import gain_cache
from skyharvest.cli import main
from skyharvest.scenario import scenario_from_dict


pytestmark = pytest.mark.usefixtures("private_cache")  # conftest.py: every test its own cache


@pytest.fixture
def traced(monkeypatch):
    """Replace Sionna by a fake: map = 1e-9 * (1 + x/100) everywhere; records every call's node count."""
    calls = []

    def fake(city, settings, grid, nodes_xyz):
        calls.append(len(nodes_xyz))
        return np.stack([np.full(grid.shape, 1e-9 * (1 + n[0] / 100.0)) for n in np.asarray(nodes_xyz)])

    monkeypatch.setattr(rtmod, "trace_radio_maps", fake)
    return calls


def base_dict(**rt):
    return {
        "city": {"generator": {"size": [100.0, 100.0], "block": [30.0, 30.0], "street": 20.0, "lots": [1, 1],
                               "seed": 2}},
        "uav": {"start": [0.0, 0.0], "end": [100.0, 100.0], "altitude": 60.0, "step": 50.0, "battery": 6.0,
                "samples_per_step": 5},
        "channel": {"model": "raytraced", "tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": 1.5,
                    "los": {"sigma_db": 1.0}, "nlos": {"sigma_db": 2.0}, "raytracing": dict(rt)},
        "nodes": [{"position": [10.0, 10.0], "known": True}, {"position": [90.0, 15.0]}],
    }


def build(d):
    return scenario_from_dict(d, origin="cache-test").world()


def cache_files():
    return sorted((gain_cache.cache_dir() / "raytraced").glob("*.npz"))


def test_second_build_is_served_from_the_cache(traced):
    a = build(base_dict())
    assert traced == [2] and len(cache_files()) == 2
    gain_cache.forget_memory()
    b = build(base_dict())
    assert traced == [2]  # no second trace
    np.testing.assert_array_equal(a.mean_gain_db, b.mean_gain_db)
    assert b.channel.last_build["from_cache"] == 2


def test_a_new_node_traces_only_that_node(traced):
    build(base_dict())
    d = base_dict()
    d["nodes"].append({"position": [50.0, 95.0]})
    build(d)
    assert traced == [2, 1]


@pytest.mark.parametrize("change", [
    lambda d: d["nodes"][1].update(position=[90.0, 15.01]),              # a node moved by 1 cm
    lambda d: d["city"]["generator"].update(seed=3),                      # other buildings
    lambda d: d["uav"].update(altitude=61.0),                             # other sample points (height)
    lambda d: d["uav"].update(samples_per_step=10),                       # other sample points (spacing)
    lambda d: d["uav"].update(start=[25.0, 0.0], end=[75.0, 100.0]),      # other sample points (lattice)
    lambda d: d["channel"].update(node_height=2.0),                       # node z
    lambda d: d["channel"]["raytracing"].update(frequency_ghz=5.0),
    lambda d: d["channel"]["raytracing"].update(max_depth=2),
    lambda d: d["channel"]["raytracing"].update(ground=False),
    lambda d: d["channel"]["raytracing"].update(diffraction=False),
    lambda d: d["channel"]["raytracing"].update(refraction=True),
    lambda d: d["channel"]["raytracing"].update(samples=123_456),
    lambda d: d["channel"]["raytracing"].update(seed=7),
    lambda d: d["channel"]["raytracing"].update(wall_thickness=0.3),
    lambda d: d["channel"]["raytracing"].update(materials={"buildings": "brick"}),
    lambda d: d["channel"]["raytracing"].update(cell_size=2.5),
])
def test_any_input_change_misses_the_cache(traced, change):
    build(base_dict())
    d = base_dict()
    change(d)
    assert d != base_dict()
    build(d)
    assert len(traced) == 2, "a changed input was served from the cache"


def test_library_versions_and_solver_code_enter_the_key(traced, monkeypatch):
    build(base_dict())
    monkeypatch.setattr(rtmod, "library_versions", lambda: {"sionna-rt": "9.9", "mitsuba": "3.9.1", "drjit": "1.5.0"})
    build(base_dict())
    monkeypatch.setattr(rtmod, "SOLVER_VERSION", rtmod.SOLVER_VERSION + 1)
    build(base_dict())
    assert traced == [2, 2, 2]


def test_post_processing_settings_reuse_the_traced_maps(traced):
    """floor_db acts after tracing: changing it must not re-trace (and the key says so)."""
    build(base_dict())
    build(base_dict(floor_db=-120.0))
    assert traced == [2]


def damage_deflate(raw: bytes, member: str) -> bytes:
    """The archive with the first byte of ``member``'s deflate stream set to 0xFF (reserved block type 3:
    zlib refuses it, "invalid block type")."""
    import io
    import struct
    import zipfile

    info = zipfile.ZipFile(io.BytesIO(raw)).getinfo(member)
    assert info.compress_type == zipfile.ZIP_DEFLATED
    n, e = struct.unpack("<HH", raw[info.header_offset + 26:info.header_offset + 30])
    start = info.header_offset + 30 + n + e
    return raw[:start] + b"\xff" + raw[start + 1:]


def _members(f):
    with np.load(f, allow_pickle=False) as z:
        return {k: np.array(z[k]) for k in z.files}


def _rewrite(f, compressed=False, **members):
    with open(f, "wb") as fh:
        (np.savez_compressed if compressed else np.savez)(fh, **members)


def _corrupt_all(how):
    for f in cache_files():
        m = _members(f)
        if how == "truncated":
            f.write_bytes(f.read_bytes()[:40])
        elif how == "garbage":
            f.write_bytes(b"not a zip file at all")
        elif how == "wrong key":  # checksum of the data still right: the key comparison must catch it
            key = json.loads(str(m["key"][()]))
            key["node"] = [0.0, 0.0, 0.0]
            _rewrite(f, **dict(m, key=np.array(gain_cache.canonical(key))))
        elif how == "nan":  # a consistent checksum: the finiteness check must catch it
            data = m["data"].copy()
            data[0, 0] = np.nan
            _rewrite(f, **dict(m, data=data, sha256=np.array(gain_cache.checksum(data))))
        elif how in ("x1000", "zeros"):  # right key, tampered values, the stored checksum left as it was
            _rewrite(f, **dict(m, data=m["data"] * 1000.0 if how == "x1000" else np.zeros_like(m["data"])))
        elif how == "no checksum":  # an entry of an older version
            _rewrite(f, key=m["key"], data=m["data"])
        elif how == "deflate":  # a damaged deflate stream inside a well-formed zip
            _rewrite(f, compressed=True, **m)
            f.write_bytes(damage_deflate(f.read_bytes(), "data.npy"))
        elif how == "pickle":  # an object array: loading it would unpickle (run code)
            _rewrite(f, **dict(m, data=np.array([{"evil": 1}], dtype=object)))
        elif how == "shape":
            _rewrite(f, **dict(m, data=m["data"][:-1], sha256=np.array(gain_cache.checksum(m["data"][:-1]))))
        elif how == "fifo":
            f.unlink()
            os.mkfifo(f)


CORRUPTIONS = ["truncated", "garbage", "wrong key", "nan", "x1000", "zeros", "no checksum", "deflate", "pickle",
               "shape", "fifo"]


@pytest.mark.parametrize("how", CORRUPTIONS)
def test_a_corrupt_cache_file_is_rebuilt_not_trusted(traced, how, monkeypatch):
    first = build(base_dict())
    _corrupt_all(how)
    gain_cache.forget_memory()
    unpickled = []
    monkeypatch.setattr(pickle, "loads", lambda *a, **k: unpickled.append(1))
    with pytest.warns(gain_cache.CacheWarning) as seen:
        again = build(base_dict())
    assert traced == [2, 2] and not unpickled
    assert all("\n" not in str(w.message) and "ray-tracing cache" in str(w.message) for w in seen)
    np.testing.assert_array_equal(again.mean_gain_db, first.mean_gain_db)
    gain_cache.forget_memory()
    build(base_dict())  # the rebuilt files are good again (a FIFO is replaced by a regular file)
    assert traced == [2, 2]


def test_no_cache_flag_env_and_api(traced, monkeypatch):
    sc = scenario_from_dict(base_dict(), origin="x")
    sc.world(cache=False)
    assert cache_files() == [] and traced == [2]
    monkeypatch.setenv(gain_cache.ENV_DISABLE, "1")
    sc.world()
    assert cache_files() == [] and traced == [2, 2]
    monkeypatch.setenv(gain_cache.ENV_DISABLE, "0")
    sc.world()
    assert len(cache_files()) == 2


def test_cli_no_cache(traced, tmp_path, capsys):
    toml = tmp_path / "rt.toml"
    d = base_dict()
    lines = ['[city.generator]', 'size = [100.0, 100.0]', 'block = [30.0, 30.0]', 'street = 20.0', 'lots = [1, 1]',
             'seed = 2', '[uav]', 'start = [0.0, 0.0]', 'end = [100.0, 100.0]', 'altitude = 60.0', 'step = 50.0',
             'battery = 6.0', 'samples_per_step = 5', '[channel]', 'model = "raytraced"', 'tx_power_dbm = 20.0',
             'noise_dbm = -80.0', 'node_height = 1.5', 'los = { sigma_db = 1.0 }', 'nlos = { sigma_db = 2.0 }']
    for n in d["nodes"]:
        lines += ["[[nodes]]", f"position = {n['position']}", f"known = {'true' if n.get('known') else 'false'}"]
    toml.write_text("\n".join(lines) + "\n")
    assert main(["oracle", str(toml), "--json", "--no-cache"]) == 0
    no_cache = json.loads(capsys.readouterr().out)
    assert cache_files() == [] and traced == [2]
    import os

    os.environ[gain_cache.ENV_DISABLE] = "0"  # --no-cache set it for this process
    assert main(["oracle", str(toml), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == no_cache
    assert len(cache_files()) == 2


def test_cache_folder_resolution(monkeypatch, tmp_path):
    monkeypatch.setenv(gain_cache.ENV_DIR, str(tmp_path / "here"))
    assert gain_cache.cache_dir() == tmp_path / "here"
    monkeypatch.delenv(gain_cache.ENV_DIR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert gain_cache.cache_dir() == tmp_path / "xdg" / "skyharvest"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert gain_cache.cache_dir() == tmp_path / "home" / ".cache" / "skyharvest"


def test_store_is_atomic_and_leaves_no_temporary_files(tmp_path):
    key = {"a": 1}
    gain_cache.store(key, np.ones((3, 4)))
    folder = gain_cache.cache_dir() / "raytraced"
    assert [p.name for p in folder.iterdir()] == [f"{gain_cache.digest(key)}.npz"]
    gain_cache.forget_memory()
    np.testing.assert_array_equal(gain_cache.load(key, (3, 4)), np.ones((3, 4)))
    assert gain_cache.load({"a": 2}, (3, 4)) is None


def test_an_unwritable_entry_is_a_warning_not_an_error(traced):
    """A directory squatting on an entry's path: the build still succeeds, warns once per entry, and the
    message names the entry, never the temporary file beside it."""
    key_paths = []
    first = build(base_dict())
    for f in cache_files():
        f.unlink()
        f.mkdir()
        key_paths.append(f)
    gain_cache.forget_memory()
    with pytest.warns(gain_cache.CacheWarning) as seen:
        again = build(base_dict())
    np.testing.assert_array_equal(again.mean_gain_db, first.mean_gain_db)
    msgs = [str(w.message) for w in seen]
    assert traced == [2, 2] and any("cannot write" in m for m in msgs)
    assert not any(".tmp" in m for m in msgs)
    assert all(p.is_dir() for p in key_paths) and not list(key_paths[0].parent.glob(".*.tmp"))


def test_recent_maps_are_kept_in_memory_within_the_budget():
    """The in-process memo holds every recent map up to its 256 MiB budget, not only the last one: after
    two small entries are stored and their files deleted, both are still served (from memory)."""
    a, b = np.full((3, 4), 1e-9), np.full((3, 4), 2e-9)
    pa, pb = gain_cache.store({"k": "a"}, a), gain_cache.store({"k": "b"}, b)
    pa.unlink()
    pb.unlink()
    np.testing.assert_array_equal(gain_cache.load({"k": "a"}, (3, 4)), a)
    np.testing.assert_array_equal(gain_cache.load({"k": "b"}, (3, 4)), b)
    assert gain_cache.load({"k": "c"}, (3, 4)) is None  # never stored: neither in memory nor on disk
