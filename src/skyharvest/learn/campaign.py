"""Measurement campaigns as plain tables: CSV (or Parquet) in and out of a ``MeasurementLog``.

A campaign file has one row per measurement, with the columns ``flight,x,y,node,gain_db`` and an optional
``z`` (docs/model.md section 11): the flight id (whole number 0..limits.MAX_FLIGHT_ID, the bound every log
obeys, so an export always imports), the UAV position in metres in the scenario's frame (any point of the
map, not only lattice points), the node's 0-based index in the scenario's ``[[nodes]]`` order, the
measured gain in dB (received minus sent power: -limits.MAX_ABS_DB .. limits.MAX_GAIN_DB = 0 dB, since a
path-loss channel never gains power), and the UAV altitude, which must be the scenario's. The format is
chosen by the extension: ``.csv``, or ``.parquet`` / ``.pq`` (needs pyarrow).

Reading checks every cell and refuses the file at its first bad cell, in file order, with one line naming
the row (and, for CSV, the line) and the column. Writing is atomic and exact: floats are written in
their shortest round-trip form, so export -> import gives back the same arrays, bit for bit.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from .. import limits
from .._io import atomic_write, check_regular_file, read_regular_bytes
from ..errors import LearningError, SkyharvestError
from .log import MeasurementLog

COLUMNS = ("flight", "x", "y", "node", "gain_db")
OPTIONAL = ("z",)
FORMATS = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}
Z_TOL = 1e-6  # metres: a campaign's z must equal the scenario altitude to this tolerance
_MAX_PARQUET_ROWS = limits.MAX_TEXT_FILE_BYTES // 10  # as many rows as the largest CSV campaign can hold
_MAX_PARQUET_BYTES = 16 * limits.MAX_TEXT_FILE_BYTES  # decompressed: a small file may unpack to far more


def campaign_format(path: str | Path, option: str = "`measurements`") -> str:
    """``csv`` or ``parquet`` from the file extension; anything else is refused."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise LearningError(f"{option} {path}: a measurement campaign must be a .csv or .parquet file")
    return FORMATS[suffix]


# ---- reading --------------------------------------------------------------------------------------
class _Table:
    """Columns of raw cells plus how to name a row in an error message."""

    def __init__(self, header: list[str], cells: dict[str, list], lines: list[int] | None):
        self.header, self.cells, self.lines = header, cells, lines

    def __len__(self) -> int:
        return len(next(iter(self.cells.values()))) if self.cells else 0

    def where(self, i: int) -> str:
        return f"row {i + 1}" if self.lines is None else f"row {i + 1} (line {self.lines[i]})"


def _regular(path: Path, where: str, option: str, binary: bool) -> bytes | None:
    """The bytes of a CSV (None for Parquet, which pyarrow opens), after refusing a missing path, a FIFO,
    device or directory (they would block or fail deep in a reader) and a file over the text limit."""
    if not path.exists():
        raise LearningError(f"{where}: not found")
    try:
        if binary:
            check_regular_file(path, "measurement campaign", max_bytes=limits.MAX_TEXT_FILE_BYTES)
            return None
        return read_regular_bytes(path, "measurement campaign")
    except SkyharvestError as exc:
        raise LearningError(f"{option} {exc}") from None


def _read_csv(path: Path, where: str, option: str) -> _Table:
    raw = _regular(path, where, option, binary=False)
    try:
        with io.StringIO(raw.decode("utf-8-sig"), newline="") as fh:  # utf-8-sig: spreadsheets add a BOM
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise LearningError(f"{where}: empty file (expected the header {','.join(COLUMNS)})")
            header = [h.strip() for h in header]
            rows, lines = [], []
            for row in reader:
                if not any(c.strip() for c in row):
                    continue  # blank line
                if len(row) != len(header):
                    raise LearningError(f"{where}: line {reader.line_num}: {len(row)} fields, but the header has "
                                        f"{len(header)}")
                rows.append(row)
                lines.append(reader.line_num)
    except UnicodeDecodeError:
        raise LearningError(f"{where}: not a UTF-8 text file") from None
    except csv.Error as exc:
        raise LearningError(f"{where}: not readable CSV ({' '.join(str(exc).split())[:120]})") from None
    _check_header(header, where)
    cells = {name: [r[j] for r in rows] for j, name in enumerate(header)}
    return _Table(header, cells, lines)


def _read_parquet(path: Path, where: str, option: str) -> _Table:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise LearningError(f"{where}: Parquet needs pyarrow (pip install 'skyharvest[parquet]'), or use a "
                            ".csv file") from None
    _regular(path, where, option, binary=True)
    try:
        meta = pq.ParquetFile(path).metadata  # the footer only: refuse a huge table before reading it
        if meta.num_rows > _MAX_PARQUET_ROWS:
            raise LearningError(f"{where}: {meta.num_rows} rows, over the limit of {_MAX_PARQUET_ROWS}")
        unpacked = sum(meta.row_group(i).total_byte_size for i in range(meta.num_row_groups))
        if unpacked > _MAX_PARQUET_BYTES:
            raise LearningError(f"{where}: {unpacked} bytes once decompressed, over the limit of {_MAX_PARQUET_BYTES}")
        table = pq.read_table(path)
    except LearningError:
        raise
    except FileNotFoundError:
        raise LearningError(f"{where}: not found") from None
    except Exception as exc:  # pyarrow raises its own error types for a foreign or torn file
        raise LearningError(f"{where}: not a readable Parquet file ({' '.join(str(exc).split())[:120]})") from None
    header = [str(n).strip() for n in table.column_names]
    _check_header(header, where)
    cells = {name: table.column(j).to_pylist() for j, name in enumerate(header)}
    return _Table(header, cells, None)


def _check_header(header: list[str], where: str) -> None:
    want = f"expected the columns {','.join(COLUMNS)} (and optionally z)"
    seen = set()
    for name in header:
        if name in seen:
            raise LearningError(f"{where}: column {name!r} appears twice")
        seen.add(name)
        if name not in COLUMNS + OPTIONAL:
            raise LearningError(f"{where}: unknown column {name!r} ({want})")
    for name in COLUMNS:
        if name not in seen:
            raise LearningError(f"{where}: missing column {name!r} ({want})")


def _as_float(raw) -> float:
    """A cell as a float (nan when it is not a number); bools are not numbers."""
    if raw is None or isinstance(raw, bool):
        return math.nan
    if isinstance(raw, (int, float)):
        return float(raw)
    try:
        return float(str(raw).strip())
    except ValueError:
        return math.nan


def _numbers(cells: list) -> np.ndarray:
    try:  # fast path: every cell parses
        return np.fromiter((float(c) if not isinstance(c, bool) and c is not None else math.nan for c in cells),
                           np.float64, len(cells))
    except (TypeError, ValueError):
        return np.fromiter((_as_float(c) for c in cells), np.float64, len(cells))


def _show(raw) -> str:
    text = repr(raw) if isinstance(raw, str) else str(raw)
    return text if len(text) <= 40 else text[:37] + "..."


def read_campaign(path: str | Path, scenario, option: str = "`measurements`") -> MeasurementLog:
    """A campaign file as a ``MeasurementLog`` of ``scenario``; a bad file is refused in one line."""
    path = Path(path)
    where = f"{option} {path}"
    fmt = campaign_format(path, option)
    table = _read_csv(path, where, option) if fmt == "csv" else _read_parquet(path, where, option)
    n = len(table)
    if n == 0:
        raise LearningError(f"{where}: no measurements (the file has a header but no rows)")
    values = {name: _numbers(table.cells[name]) for name in table.header}
    K = len(scenario.nodes_xy)
    lx, ly = scenario.city.size
    h = float(scenario.uav.altitude)
    whole = lambda v: np.isfinite(v) & (v == np.round(v))  # noqa: E731
    g = values["gain_db"]
    tests = {  # column -> (bad mask, what the cell must be)
        "flight": (~(whole(values["flight"]) & (values["flight"] >= 0) & (values["flight"] <= limits.MAX_FLIGHT_ID)),
                   f"must be a whole number >= 0 and <= {limits.MAX_FLIGHT_ID}"),
        "x": (~((values["x"] >= 0) & (values["x"] <= lx)), f"must be a number in the map [0, {lx:g}] m"),
        "y": (~((values["y"] >= 0) & (values["y"] <= ly)), f"must be a number in the map [0, {ly:g}] m"),
        "node": (~(whole(values["node"]) & (values["node"] >= 0) & (values["node"] < K)),
                 f"must be a node index 0..{K - 1} (the scenario's [[nodes]] order)"),
        "gain_db": (~(np.isfinite(g) & (g >= -limits.MAX_ABS_DB) & (g <= limits.MAX_GAIN_DB)),
                    f"must be a finite number (dB) in [{-limits.MAX_ABS_DB:g}, {limits.MAX_GAIN_DB:g}] (received "
                    f"minus sent power; above {limits.MAX_GAIN_DB:g} dB is not a path-loss channel)"),
    }
    if "z" in values:
        tests["z"] = (~(np.abs(values["z"] - h) <= Z_TOL), f"must equal the scenario's UAV altitude {h:g} m")
    first = None  # (row, header position, column)
    for name, (bad, _) in tests.items():
        rows = np.flatnonzero(bad)
        if len(rows):
            cand = (int(rows[0]), table.header.index(name), name)
            first = cand if first is None or cand < first else first
    if first is not None:
        i, _, name = first
        raw = table.cells[name][i]
        got = "empty" if raw is None or (isinstance(raw, str) and not raw.strip()) else _show(raw)
        raise LearningError(f"{where}: {table.where(i)}, column {name}: {tests[name][1]} (got {got})")
    log = MeasurementLog.for_scenario(scenario)
    log.add(np.column_stack([values["x"], values["y"]]), values["node"].astype(np.int64), values["gain_db"],
            values["flight"].astype(np.int64))
    log.check_fits(scenario, where)
    return log


# ---- writing --------------------------------------------------------------------------------------
def write_campaign(log: MeasurementLog, path: str | Path, altitude: float | None = None, *,
                   overwrite: bool = False, option: str = "`export_measurements`") -> Path:
    """Write ``log`` as a campaign file (atomically); ``altitude`` adds the ``z`` column."""
    fmt = campaign_format(path, option)
    uav_xy, node, gain_db, flight = log.arrays
    if fmt == "csv":
        head = ",".join(COLUMNS + (("z",) if altitude is not None else ()))
        tail = "" if altitude is None else f",{float(altitude)!r}"
        # repr(float) is the shortest text that parses back to the same float: the round trip is exact.
        body = "".join(f"{f},{x!r},{y!r},{k},{g!r}{tail}\n" for f, (x, y), k, g in
                       zip(flight.tolist(), uav_xy.tolist(), node.tolist(), gain_db.tolist()))
        return _write(path, lambda p: p.write_text(head + "\n" + body), overwrite, option)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise LearningError(f"{option} {path}: Parquet needs pyarrow (pip install 'skyharvest[parquet]'), "
                            "or use a .csv file") from None
    cols = {"flight": pa.array(flight, pa.int64()), "x": pa.array(uav_xy[:, 0], pa.float64()),
            "y": pa.array(uav_xy[:, 1], pa.float64()), "node": pa.array(node, pa.int64()),
            "gain_db": pa.array(gain_db, pa.float64())}
    if altitude is not None:
        cols["z"] = pa.array(np.full(len(node), float(altitude)), pa.float64())
    table = pa.table(cols)
    return _write(path, lambda p: pq.write_table(table, p), overwrite, option)


def _write(path, write, overwrite: bool, option: str) -> Path:
    try:
        return atomic_write(path, write, overwrite=overwrite)
    except SkyharvestError:
        raise
    except OSError as exc:  # name the destination, never the temporary file beside it
        raise LearningError(f"{option} {path}: cannot write ({exc.strerror or type(exc).__name__})") from None


def check_output(path: str | Path | None, force: bool, option: str = "`export_measurements`") -> None:
    """Refuse a bad or existing output path before any work is done."""
    if path is None:
        return
    campaign_format(path, option)
    if Path(path).exists() and not force:
        raise LearningError(f"{option} {path}: already exists (refusing to overwrite; pass `force=True`)")
