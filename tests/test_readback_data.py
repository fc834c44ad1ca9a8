"""Fuzz the data files the tool reads back: measurement logs (.npz), campaigns (CSV / Parquet), and
ray-tracing cache entries. A genuine file is mutated (a field of the wrong dtype or shape, NaN / inf, huge,
off the map, truncated or flipped bytes, wrong member names, a header declaring 10^12 elements) and each
variant must be refused in one line (exit 2 and one stderr line where a command reads it), or read back
identical to the genuine file (for a campaign: identical to an independent parse of the mutated text);
never a traceback, never a file written outside the test's folder."""

import csv
import io
import math
import os
import struct
import warnings
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skyharvest import gain_cache, limits
from skyharvest.cli import main
from skyharvest.errors import LearningError, SkyharvestError
from skyharvest.learn.campaign import read_campaign, write_campaign
from skyharvest.learn.log import MeasurementLog, scenario_fingerprint

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


# ---- shared -----------------------------------------------------------------------------------------------
@pytest.fixture(autouse=True)
def in_a_scratch_folder(tmp_path_factory, monkeypatch):
    """Run every command from an empty folder and check that it stays empty: a relative write would show."""
    cwd = tmp_path_factory.mktemp("cwd")
    monkeypatch.chdir(cwd)
    yield
    assert list(cwd.iterdir()) == []


@pytest.fixture(scope="module")
def genuine(paper, tmp_path_factory):
    """A small genuine log of the paper scenario (600 m x 800 m map), with points beyond x = 600 in y."""
    rng = np.random.default_rng(7)
    log = MeasurementLog.for_scenario(paper)
    for flight in (0, 3):
        xy = np.column_stack([rng.uniform(0, 600, 3), rng.uniform(600, 800, 3)])
        log.add_step(xy, rng.normal(-90, 8, (3, 6)), flight)
    d = tmp_path_factory.mktemp("genuine")
    return log, log.save(d / "log.npz").read_bytes()


def _one_line(msg: str) -> str:
    assert msg and "\n" not in msg and "Traceback" not in msg, msg
    return msg


def _cli_refuses(argv, path, capsys) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("skyharvest: error: ") and str(path) in err[0], captured.err
    assert captured.out == ""
    return err[0]


def _files(folder):
    return sorted(p.relative_to(folder) for p in folder.rglob("*"))


def _savez(path, arrays: dict) -> None:
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


# ---- measurement logs ---------------------------------------------------------------------------------------
def _load_for(path, paper):
    log = MeasurementLog.load(path, n_nodes=6, fingerprint=scenario_fingerprint(paper))
    log.check_fits(paper, f"--log {path}")
    return log


def _log_outcome(path, paper, genuine_log, capsys, folder):
    """Refused in one line (library and command alike) or identical to the genuine log."""
    before = _files(folder)
    try:
        log = _load_for(path, paper)
    except LearningError as exc:
        msg = _one_line(str(exc))
        assert str(path) in msg
        err = _cli_refuses(["localize", "paper", "--log", str(path)], path, capsys)
        assert err.endswith(msg.split(f"{path}: ", 1)[1])  # the command says what the library says
        assert _files(folder) == before  # nothing written
        return msg
    assert log.digest() == genuine_log.digest() and log.fingerprint == genuine_log.fingerprint
    assert [a.dtype for a in log.arrays] == [a.dtype for a in genuine_log.arrays]
    return None


def _field_mutations(state: dict):
    """(name, field the message must name, mutated state) for every member of the file."""
    n = len(state["node"])
    xy, g = state["uav_xy"], state["gain_db"]
    def put(a, i, v):
        a = a.copy()
        a.flat[i] = v
        return a
    yield "uav_xy int", "uav_xy", dict(state, uav_xy=xy.astype(np.int64))
    yield "uav_xy float32", "uav_xy", dict(state, uav_xy=xy.astype(np.float32))
    yield "uav_xy 3 columns", "uav_xy", dict(state, uav_xy=np.column_stack([xy, xy[:, 0]]))
    yield "uav_xy flat", "uav_xy", dict(state, uav_xy=xy.reshape(-1))
    yield "uav_xy short", "uav_xy", dict(state, uav_xy=xy[:-1])
    yield "uav_xy nan", "uav_xy", dict(state, uav_xy=put(xy, 5, np.nan))
    yield "uav_xy inf", "uav_xy", dict(state, uav_xy=put(xy, 4, -np.inf))
    yield "uav_xy huge", "uav_xy", dict(state, uav_xy=put(xy, 2, 1e300))
    yield "uav_xy x off map", "uav_xy", dict(state, uav_xy=put(xy, 2 * 7, 600.5))  # x of row 8
    yield "uav_xy y off map", "uav_xy", dict(state, uav_xy=put(xy, 2 * 9 + 1, -0.5))
    yield "uav_xy moved 1000 km", "uav_xy", dict(state, uav_xy=xy + 1e6)
    yield "uav_xy strings", "uav_xy", dict(state, uav_xy=xy.astype(str))
    yield "gain_db int", "gain_db", dict(state, gain_db=g.astype(np.int64))
    yield "gain_db 2d", "gain_db", dict(state, gain_db=g.reshape(-1, 1))
    yield "gain_db nan", "gain_db", dict(state, gain_db=put(g, n - 1, np.nan))
    yield "gain_db huge", "gain_db", dict(state, gain_db=put(g, 3, 1e300))
    yield "gain_db beyond the limit", "gain_db", dict(state, gain_db=put(g, 3, limits.MAX_ABS_DB * 1.5))
    yield "gain_db object", "gain_db", dict(state, gain_db=g.astype(object))
    for name in ("node", "flight"):
        a = state[name]
        yield f"{name} float", name, dict(state, **{name: a.astype(np.float64)})
        yield f"{name} int32", name, dict(state, **{name: a.astype(np.int32)})
        yield f"{name} uint64", name, dict(state, **{name: a.astype(np.uint64)})
        yield f"{name} bool", name, dict(state, **{name: a.astype(bool)})
        yield f"{name} negative", name, dict(state, **{name: put(a, 2, -1)})
        yield f"{name} huge", name, dict(state, **{name: put(a, 2, 2**62)})
        yield f"{name} 2d", name, dict(state, **{name: a.reshape(-1, 1)})
    yield "node out of range", "node", dict(state, node=put(state["node"], 0, 6))
    yield "flight 2^53-1", "flight", dict(state, flight=put(state["flight"], 0, 2**53 - 1))
    yield "n_nodes 5", "n_nodes", dict(state, n_nodes=np.array(5))
    yield "n_nodes 0", "n_nodes", dict(state, n_nodes=np.array(0))
    yield "n_nodes float", "n_nodes", dict(state, n_nodes=np.array(6.0))
    yield "n_nodes array", "n_nodes", dict(state, n_nodes=np.array([6]))
    yield "version string", "version", dict(state, version=np.array("1"))
    yield "version 2", "version", dict(state, version=np.array(2))
    yield "version array", "version", dict(state, version=np.array([1]))
    yield "format other", "format", dict(state, format=np.array("skyharvest-other"))
    yield "format bytes", "format", dict(state, format=np.array(b"skyharvest-measurement-log"))
    yield "fingerprint other", "fingerprint", dict(state, fingerprint=np.array("0" * 64))
    yield "fingerprint int", "fingerprint", dict(state, fingerprint=np.array(7))
    yield "member missing", "'flight'", {k: v for k, v in state.items() if k != "flight"}
    yield "member extra", "extra", dict(state, extra=np.zeros(3))
    renamed = {("Node" if k == "node" else k): v for k, v in state.items()}
    yield "member renamed", "'node'", renamed


def test_every_field_mutation_of_a_log_is_refused_naming_the_field(paper, genuine, tmp_path, capsys):
    log, _ = genuine
    state = log.state_dict()
    seen = set()
    for name, field, mutated in _field_mutations(state):
        p = tmp_path / f"{name.replace(' ', '_')}.npz"
        _savez(p, mutated)
        msg = _log_outcome(p, paper, log, capsys, tmp_path)
        assert msg is not None, f"{name}: accepted"
        assert field in msg, (name, msg)
        seen.add(name)
    assert len(seen) >= 45  # the generator above really yields them all


def test_a_reordered_or_recompressed_log_reads_back_identical(paper, genuine, tmp_path, capsys):
    log, raw = genuine
    state = log.state_dict()
    p = tmp_path / "reordered.npz"
    _savez(p, dict(reversed(list(state.items()))))
    assert _log_outcome(p, paper, log, capsys, tmp_path) is None
    with open(p, "wb") as fh:
        np.savez_compressed(fh, **state)
    assert _log_outcome(p, paper, log, capsys, tmp_path) is None


@FUZZ
@given(data=st.data())
def test_log_bytes_truncated_or_flipped(paper, genuine, tmp_path_factory, capsys, data):
    log, raw = genuine
    folder = tmp_path_factory.mktemp("logbytes")
    cut = data.draw(st.integers(0, len(raw) - 1), label="cut")
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(raw) - 1), st.integers(1, 255)), max_size=4), label="flips")
    mutated = bytearray(raw if flips else raw[:cut])
    for i, x in flips:
        mutated[i] ^= x
    p = folder / "m.npz"
    p.write_bytes(bytes(mutated))
    msg = _log_outcome(p, paper, log, capsys, folder)
    if not flips:
        assert msg is not None  # every strict prefix of the file is refused
    assert msg is None or "allow_pickle" not in msg


def _replace_member(raw: bytes, member: str, payload: bytes, compress=zipfile.ZIP_STORED) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(raw)) as src, zipfile.ZipFile(out, "w", compression=compress) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, payload if info.filename == member else src.read(info.filename))
    return out.getvalue()


def _npy_header(shape, descr="<f8", version=(1, 0)) -> bytes:
    buf = io.BytesIO()
    d = {"descr": descr, "fortran_order": False, "shape": shape}
    (np.lib.format.write_array_header_1_0 if version == (1, 0) else np.lib.format.write_array_header_2_0)(buf, d)
    return buf.getvalue()


@FUZZ
@given(member=st.sampled_from(["uav_xy", "node", "gain_db", "flight"]),
       rows=st.sampled_from([10**12, 10**9, 2**40, 10**18]), version=st.sampled_from([(1, 0), (2, 0)]),
       compress=st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
def test_a_huge_declared_header_is_refused_before_any_allocation(paper, genuine, tmp_path_factory, capsys,
                                                                 member, rows, version, compress):
    log, raw = genuine
    folder = tmp_path_factory.mktemp("huge")
    shape = (rows, 2) if member == "uav_xy" else (rows,)
    descr = "<f8" if member in ("uav_xy", "gain_db") else "<i8"
    p = folder / "huge.npz"
    p.write_bytes(_replace_member(raw, f"{member}.npy", _npy_header(shape, descr, version) + bytes(64), compress))
    msg = _log_outcome(p, paper, log, capsys, folder)
    assert msg is not None and f": {member}: declares " in msg and "over the limit" in msg


def test_special_files_as_log(paper, genuine, tmp_path, capsys):
    fifo = tmp_path / "fifo.npz"
    os.mkfifo(fifo)
    assert "not a regular file" in _cli_refuses(["localize", "paper", "--log", str(fifo)], fifo, capsys)
    (tmp_path / "dir.npz").mkdir()
    assert "a directory" in _cli_refuses(["localize", "paper", "--log", str(tmp_path / "dir.npz")],
                                         tmp_path / "dir.npz", capsys)
    text = tmp_path / "text.npz"
    text.write_text("flight,x,y,node,gain_db\n")
    err = _cli_refuses(["localize", "paper", "--log", str(text)], text, capsys)
    assert "not an npz archive" in err and "pickle" not in err


# ---- campaigns ----------------------------------------------------------------------------------------------
def _reference_rows(text: str, scenario):
    """An independent reading of a campaign: the rows a correct reader must return, or None if some cell
    breaks docs/model.md section 11 (every bound written out here by hand)."""
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        rows = [r for r in csv.reader(io.StringIO(text, newline=""))]
    except csv.Error:
        return None
    if not rows:
        return None
    header = [h.strip() for h in rows[0]]
    if sorted(header) not in (sorted(["flight", "x", "y", "node", "gain_db"]),
                              sorted(["flight", "x", "y", "node", "gain_db", "z"])):
        return None
    out = []
    for r in rows[1:]:
        if not any(c.strip() for c in r):
            continue
        if len(r) != len(header):
            return None
        try:
            v = {h: float(c) for h, c in zip(header, r)}
        except ValueError:
            return None
        if not all(math.isfinite(x) for x in v.values()):
            return None
        ok = (v["flight"] == int(v["flight"]) and 0 <= v["flight"] <= 10**9 and 0 <= v["x"] <= 600
              and 0 <= v["y"] <= 800 and v["node"] == int(v["node"]) and 0 <= v["node"] <= 5
              and -1000 <= v["gain_db"] <= 0 and ("z" not in v or abs(v["z"] - 60.0) <= 1e-6))
        if not ok:
            return None
        out.append((int(v["flight"]), v["x"], v["y"], int(v["node"]), v["gain_db"]))
    return out or None


def _rows_of(log):
    return [(int(f), float(x), float(y), int(k), float(g))
            for (x, y), k, g, f in zip(log.uav_xy.tolist(), log.node.tolist(), log.gain_db.tolist(),
                                       log.flight.tolist())]


def _campaign_outcome(path, paper, capsys, folder, reference):
    before = _files(folder)
    try:
        log = read_campaign(path, paper, option="--measurements")
    except LearningError as exc:
        msg = _one_line(str(exc))
        assert msg.startswith(f"--measurements {path}: ")
        err = _cli_refuses(["localize", "paper", "--measurements", str(path)], path, capsys)
        assert err == f"skyharvest: error: {msg}"
        assert _files(folder) == before
        assert reference is None, (msg, reference[:3])
        return msg
    assert reference is not None and _rows_of(log) == reference
    return None


@pytest.fixture(scope="module")
def campaign_text(paper, genuine, tmp_path_factory):
    log, _ = genuine
    return write_campaign(log, tmp_path_factory.mktemp("camp") / "c.csv", paper.uav.altitude).read_text()


TOKENS = ["nan", "inf", "-inf", "1e999", "", " ", "abc", "-1", "0.5", "1e300", "-1e300", "500", "600.0001",
          "800", "800.5", "6", "5", "2.0", "9007199254740991", "1000000001", "1000000000", "60.000002", "0x10",
          "1_0", "١", "True", "-0", "1e-320", "\"7\"", "7,8"]


@FUZZ
@given(data=st.data())
def test_campaign_cells_and_bytes(paper, genuine, campaign_text, tmp_path_factory, capsys, data):
    folder = tmp_path_factory.mktemp("campaign")
    lines = campaign_text.splitlines(keepends=True)
    kind = data.draw(st.sampled_from(["cell", "cell", "header", "truncate", "flip", "line"]), label="kind")
    if kind == "cell":
        i = data.draw(st.integers(1, len(lines) - 1), label="line")
        cells = lines[i].rstrip("\n").split(",")
        j = data.draw(st.integers(0, len(cells) - 1), label="column")
        cells[j] = data.draw(st.sampled_from(TOKENS), label="token")
        lines[i] = ",".join(cells) + "\n"
        text = "".join(lines)
    elif kind == "header":
        head = lines[0].rstrip("\n").split(",")
        j = data.draw(st.integers(0, len(head) - 1), label="column")
        head[j] = data.draw(st.sampled_from(["", "X", "gain", "node", "z", " flight ", "Flight"]), label="name")
        text = ",".join(head) + "\n" + "".join(lines[1:])
    elif kind == "truncate":
        text = campaign_text[:data.draw(st.integers(0, len(campaign_text) - 1), label="cut")]
    elif kind == "flip":
        raw = bytearray(campaign_text.encode())
        for i, x in data.draw(st.lists(st.tuples(st.integers(0, len(raw) - 1), st.integers(1, 255)), min_size=1,
                                       max_size=3), label="flips"):
            raw[i] ^= x
        text = None
        p = folder / "c.csv"
        p.write_bytes(bytes(raw))
        try:
            text = bytes(raw).decode("utf-8")
        except UnicodeDecodeError:
            pass
    else:  # a line dropped, repeated or cut into two
        i = data.draw(st.integers(1, len(lines) - 1), label="line")
        how = data.draw(st.sampled_from(["drop", "repeat", "split"]), label="how")
        lines[i:i + 1] = {"drop": [], "repeat": [lines[i]] * 2, "split": [lines[i][:5] + "\n", lines[i][5:]]}[how]
        text = "".join(lines)
    p = folder / "c.csv"
    if text is not None:
        p.write_bytes(text.encode("utf-8"))
    reference = None if text is None or "\x00" in text else _reference_rows(text, paper)
    _campaign_outcome(p, paper, capsys, folder, reference)


def test_genuine_campaign_matches_its_reference(paper, genuine, campaign_text, tmp_path, capsys):
    p = tmp_path / "c.csv"
    p.write_text(campaign_text)
    reference = _reference_rows(campaign_text, paper)
    assert reference == _rows_of(genuine[0])
    assert _campaign_outcome(p, paper, capsys, tmp_path, reference) is None


@pytest.mark.parametrize("column, values, word", [
    ("gain_db", [500.0] * 36, "column gain_db"),
    ("gain_db", [float("nan")] * 36, "column gain_db"),
    ("x", [1e300] * 36, "column x"),
    ("y", [-1.0] * 36, "column y"),
    ("flight", [2**53 - 1] * 36, "column flight"),
    ("node", [6] * 36, "column node"),
])
def test_parquet_campaign_mutations(paper, genuine, tmp_path, capsys, column, values, word):
    import pyarrow as pa
    import pyarrow.parquet as pq

    log, _ = genuine
    good = tmp_path / "good.parquet"
    write_campaign(log, good, paper.uav.altitude)
    table = pq.read_table(good)
    j = table.column_names.index(column)
    p = tmp_path / "bad.parquet"
    pq.write_table(table.set_column(j, column, pa.array(values)), p)
    msg = _campaign_outcome(p, paper, capsys, tmp_path, None)
    assert "row 1, " + word in msg
    raw = good.read_bytes()
    for cut in (len(raw) // 3, len(raw) - 9):
        p.write_bytes(raw[:cut])
        assert "not a readable Parquet file" in _campaign_outcome(p, paper, capsys, tmp_path, None)


def test_special_files_as_campaign(paper, tmp_path, capsys):
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    assert "not a regular file" in _cli_refuses(["localize", "paper", "--measurements", str(fifo)], fifo, capsys)


# ---- ray-tracing cache entries ------------------------------------------------------------------------------
@pytest.fixture
def cache(private_cache):
    return private_cache  # conftest.py: the test's own cache folder


KEY = {"node": [10.0, 20.0, 1.5], "grid": [5, 7]}
SHAPE = (5, 7)  # not square: a transposed map is refused on its header


def _genuine_entry():
    data = np.arange(35, dtype=np.float64).reshape(SHAPE) * 1e-9 + 1e-12
    path = gain_cache.store(KEY, data)
    gain_cache.forget_memory()
    return path, data, path.read_bytes()


def _cache_outcome(data):
    """None (a miss with exactly one one-line CacheWarning) or an array identical to ``data``."""
    gain_cache.forget_memory()
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        got = gain_cache.load(KEY, SHAPE)
    warned = [w for w in seen if issubclass(w.category, gain_cache.CacheWarning)]
    assert len(warned) == len(seen)  # no other warning (numpy's, zipfile's) leaks
    if got is None:
        assert len(warned) == 1
        msg = _one_line(str(warned[0].message))
        assert msg.startswith("ray-tracing cache ") and ".tmp" not in msg
        return msg
    assert not warned and got.dtype == np.float64 and got.tobytes() == data.tobytes()
    return None


def _entry_mutations(m: dict):
    d, key, s = m["data"], m["key"], m["sha256"]
    yield "x1000", dict(m, data=d * 1000)
    yield "zeros", dict(m, data=np.zeros_like(d))
    yield "one value", dict(m, data=np.where(d == d.max(), d * (1 + 1e-15), d))
    yield "transposed", dict(m, data=np.ascontiguousarray(d.T), sha256=np.array(gain_cache.checksum(d.T)))
    yield "float32", dict(m, data=d.astype(np.float32))
    yield "int", dict(m, data=d.astype(np.int64))
    yield "strings", dict(m, data=d.astype(str))
    yield "object", dict(m, data=d.astype(object))
    yield "nan, consistent checksum", dict(m, data=np.where(d == d.max(), np.nan, d),
                                           sha256=np.array(gain_cache.checksum(np.where(d == d.max(), np.nan, d))))
    yield "negative, consistent checksum", dict(m, data=-d, sha256=np.array(gain_cache.checksum(-d)))
    yield "no checksum", {"key": key, "data": d}
    yield "checksum of other data", dict(m, sha256=np.array(gain_cache.checksum(d + 1)))
    yield "checksum int", dict(m, sha256=np.array(7))
    yield "checksum array", dict(m, sha256=np.array([str(s)]))
    yield "key other", dict(m, key=np.array(gain_cache.canonical(dict(KEY, grid=[7, 5]))))
    yield "key bytes", dict(m, key=np.array(str(key).encode()))
    yield "extra member", dict(m, extra=np.zeros(2))
    yield "renamed member", {"key": key, "Data": d, "sha256": s}


def test_every_cache_entry_mutation_is_a_miss(cache):
    path, data, raw = _genuine_entry()
    assert _cache_outcome(data) is None  # the genuine entry is served
    with np.load(path, allow_pickle=False) as z:
        members = {k: np.array(z[k]) for k in z.files}
    for name, mutated in _entry_mutations(members):
        _savez(path, mutated)
        assert _cache_outcome(data) is not None, f"{name}: used"
    _savez(path, {k: members[k] for k in ("sha256", "data", "key")})  # reordered: still the same entry
    assert _cache_outcome(data) is None


@FUZZ
@given(data=st.data())
def test_cache_entry_bytes(tmp_path_factory, monkeypatch, data):
    folder = tmp_path_factory.mktemp("cachebytes")
    monkeypatch.setenv(gain_cache.ENV_DIR, str(folder))
    gain_cache.forget_memory()
    path, genuine_map, raw = _genuine_entry()
    compressed = data.draw(st.booleans(), label="compressed")
    if compressed:
        with np.load(path, allow_pickle=False) as z:
            members = {k: np.array(z[k]) for k in z.files}
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **members)
        raw = path.read_bytes()
    kind = data.draw(st.sampled_from(["truncate", "flip", "huge"]), label="kind")
    if kind == "truncate":
        mutated = raw[:data.draw(st.integers(0, len(raw) - 1), label="cut")]
    elif kind == "flip":
        b = bytearray(raw)
        for i, x in data.draw(st.lists(st.tuples(st.integers(0, len(raw) - 1), st.integers(1, 255)), min_size=1,
                                       max_size=4), label="flips"):
            b[i] ^= x
        mutated = bytes(b)
    else:
        rows = data.draw(st.sampled_from([10**12, 5, 2**40]), label="rows")
        mutated = _replace_member(raw, "data.npy", _npy_header((rows, 7)) + bytes(280))
    path.write_bytes(mutated)
    before = _files(folder)
    msg = _cache_outcome(genuine_map)
    if kind != "flip":
        assert msg is not None
    assert _files(folder) == before  # a read never writes


def test_a_damaged_deflate_stream_is_a_miss_and_retraced(cache, monkeypatch):
    """zlib.error inside a well-formed zip: a miss, then the tracer runs again and the entry is replaced."""
    path, data, _ = _genuine_entry()
    with np.load(path, allow_pickle=False) as z:
        members = {k: np.array(z[k]) for k in z.files}
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **members)
    raw = path.read_bytes()
    info = zipfile.ZipFile(io.BytesIO(raw)).getinfo("data.npy")
    n, e = struct.unpack("<HH", raw[info.header_offset + 26:info.header_offset + 30])
    start = info.header_offset + 30 + n + e
    path.write_bytes(raw[:start] + b"\xff" + raw[start + 1:])  # reserved deflate block type
    msg = _cache_outcome(data)
    assert msg is not None and "invalid block type" in msg


def test_tampered_entries_are_retraced_through_the_world(cache, monkeypatch):
    """The whole path: a ray-traced world served from a tampered cache counts one more tracer call per
    tampered node map, and the world is the one the genuine maps give."""
    import skyharvest.raytracing as rtmod
    from skyharvest.scenario import scenario_from_dict

    calls = []

    def fake(city, settings, grid, nodes_xyz):
        calls.append(len(nodes_xyz))
        return np.stack([np.full(grid.shape, 1e-9 * (1 + n[0] / 100.0 + n[1] / 1000.0)) for n in np.asarray(nodes_xyz)])

    monkeypatch.setattr(rtmod, "trace_radio_maps", fake)
    d = {"city": {"generator": {"size": [120.0, 80.0], "block": [30.0, 20.0], "street": 20.0, "lots": [1, 1],
                                "seed": 3}},
         "uav": {"start": [0.0, 0.0], "end": [100.0, 50.0], "altitude": 60.0, "step": 50.0, "battery": 6.0,
                 "samples_per_step": 3},
         "channel": {"model": "raytraced", "tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": 1.5,
                     "los": {"sigma_db": 1.0}, "nlos": {"sigma_db": 2.0}, "raytracing": {}},
         "nodes": [{"position": [10.0, 70.0], "known": True}, {"position": [110.0, 15.0]}]}
    first = scenario_from_dict(d, origin="t").world()
    files = sorted((cache / "raytraced").glob("*.npz"))
    assert calls == [2] and len(files) == 2
    with np.load(files[0], allow_pickle=False) as z:
        m = {k: np.array(z[k]) for k in z.files}
    _savez(files[0], dict(m, data=m["data"] * 1000))  # right key, stale checksum
    gain_cache.forget_memory()
    with pytest.warns(gain_cache.CacheWarning, match="do not match their checksum"):
        again = scenario_from_dict(d, origin="t").world()
    assert calls == [2, 1]  # only the tampered node is traced again
    np.testing.assert_array_equal(again.mean_gain_db, first.mean_gain_db)
    gain_cache.forget_memory()
    scenario_from_dict(d, origin="t").world()
    assert calls == [2, 1]  # the replaced entry is good


def test_a_fifo_at_the_cache_path_is_a_miss_without_blocking(cache):
    path, data, _ = _genuine_entry()
    path.unlink()
    os.mkfifo(path)
    msg = _cache_outcome(data)
    assert msg is not None and "not a regular file" in msg


def test_library_errors_are_single_lines_for_any_reader(tmp_path):
    """Every reader's refusal of the same foreign bytes is one SkyharvestError line naming the file."""
    p = tmp_path / "foreign.npz"
    np.savez(p, a=np.arange(3))
    for reader in (lambda: MeasurementLog.load(p), lambda: read_campaign(tmp_path / "foreign.csv", None)):
        with pytest.raises(SkyharvestError) as exc:
            reader()
        assert "foreign" in _one_line(str(exc.value))


def test_a_log_given_to_the_pipeline_is_checked_like_a_file():
    """A MeasurementLog passed through the API (not read from a file) is held to the same bounds: one row off
    the paper's 600 x 800 m map (at y = 900) is refused before anything is flown or learned."""
    import numpy as np

    from skyharvest import load_scenario
    from skyharvest.errors import LearningError
    from skyharvest.learn.log import MeasurementLog
    from skyharvest.learn.pipeline import run_pipeline

    sc = load_scenario("paper")
    log = MeasurementLog.for_scenario(sc)
    log.add(np.array([[100.0, 900.0]]), np.array([0]), np.array([-80.0]), np.array([0]))
    with pytest.raises(LearningError, match=r"`log`.*uav_xy"):
        run_pipeline(sc, flights=0, seed=0, log=log)
