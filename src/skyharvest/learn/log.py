"""The measurement log: every real-world RSS measurement, kept over flights and saved to ``.npz``.

One row per measurement: the UAV sample position (x, y) (its altitude is the scenario's), the node index
k (as in the scenario), the measured gain g in dB (mean gain plus shadowing, docs/model.md section 5) and
the id of the flight that took it. A real step of S sample points towards K nodes adds S * K rows.

A log belongs to one scenario: it stores the node count and a fingerprint of everything that determines
the measurements (city, UAV, channel, nodes), and refuses to load into another. Files are written
atomically and reload bit-for-bit (same arrays, same dtypes, same order). A file read back is untrusted:
``npz_archive.read_npz`` checks every member's header before loading it, ``_from_arrays`` every field, and
``check_fits`` the rows against the scenario they are used in. Campaign files (CSV / Parquet tables a user
can write by hand) are read and written by ``campaign``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from .. import limits
from .._io import atomic_write
from ..errors import LearningError, SkyharvestError
from ..npz_archive import read_npz

FORMAT = "skyharvest-measurement-log"
VERSION = 1
_KEYS = ("format", "version", "n_nodes", "fingerprint", "uav_xy", "node", "gain_db", "flight")
# What each member of the file must be, checked on its npy header before anything is allocated.
_MEMBERS = {"format": ("U", 0), "version": (None, 0), "n_nodes": ("i", 0), "fingerprint": ("U", 0),
            "uav_xy": ("f", 2), "node": ("i", 1), "gain_db": ("f", 1), "flight": ("i", 1)}
POSITION_TOL_M = 1e-6  # a logged UAV position may lie this far outside the map (rounding), no further


def scenario_fingerprint(scenario) -> str:
    """SHA-256 (hex) of what fixes the measurements: city boxes and size, UAV, channel and nodes.

    The city enters by content (not by file name), node names and the safety penalty do not enter.
    """
    spec = scenario.spec
    city = scenario.city
    payload = {
        "city": {"size": [float(s) for s in city.size],
                 "boxes": hashlib.sha256(np.ascontiguousarray(city.boxes, dtype="<f8").tobytes()).hexdigest()},
        "uav": spec.uav_list[0].model_dump(),  # a fleet logs one file per UAV (Scenario.for_uav)
        "channel": spec.channel.model_dump(),
        "nodes": [{"position": [float(v) for v in n.position], "known": bool(n.known)} for n in spec.nodes],
    }
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class MeasurementLog:
    """Append-only table of measurements (uav_xy, node, gain_db, flight) for one scenario."""

    def __init__(self, n_nodes: int, fingerprint: str = ""):
        if int(n_nodes) < 1:
            raise LearningError(f"a measurement log needs at least one node (got {n_nodes})")
        self.n_nodes = int(n_nodes)
        self.fingerprint = str(fingerprint)
        self._chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._arrays = (np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64))

    @classmethod
    def for_scenario(cls, scenario) -> "MeasurementLog":
        return cls(len(scenario.nodes_xy), scenario_fingerprint(scenario))

    # ---- growing ---------------------------------------------------------------------------------
    def add(self, uav_xy, node, gain_db, flight) -> None:
        """Append rows; ``flight`` is one id for all of them or one per row."""
        uav_xy = np.asarray(uav_xy, dtype=np.float64).reshape(-1, 2)
        node = np.asarray(node, dtype=np.int64).reshape(-1)
        gain_db = np.asarray(gain_db, dtype=np.float64).reshape(-1)
        flight = np.broadcast_to(np.asarray(flight, dtype=np.int64), node.shape).copy()
        if not (len(uav_xy) == len(node) == len(gain_db)):
            raise LearningError(f"measurement rows disagree in length ({len(uav_xy)}, {len(node)}, {len(gain_db)})")
        _check_rows(uav_xy, node, gain_db, flight, self.n_nodes, "measurements")
        if len(node):
            self._chunks.append((uav_xy, node, gain_db, flight))

    def add_step(self, uav_xy, gain_db, flight: int) -> None:
        """One real step: S sample positions (S, 2) and the measured gains (S, K) of every node at each."""
        uav_xy = np.asarray(uav_xy, dtype=np.float64).reshape(-1, 2)
        gain_db = np.asarray(gain_db, dtype=np.float64)
        if gain_db.shape != (len(uav_xy), self.n_nodes):
            raise LearningError(f"a step needs gains of shape ({len(uav_xy)}, {self.n_nodes}), got {gain_db.shape}")
        S, K = gain_db.shape
        self.add(np.repeat(uav_xy, K, axis=0), np.tile(np.arange(K), S), gain_db.reshape(-1), flight)

    def extend(self, other: "MeasurementLog") -> None:
        """Append another log of the same scenario, flight ids unchanged."""
        self._check_compatible(other.n_nodes, other.fingerprint, "log")
        if len(other):
            self._chunks.append(other.arrays)

    def next_flight(self) -> int:
        """The id a new flight should take (one more than the largest so far, 0 for an empty log)."""
        f = self.flight
        nxt = int(f.max()) + 1 if len(f) else 0
        if nxt > limits.MAX_FLIGHT_ID:
            raise LearningError(f"flight: the log's flight ids reach the limit {limits.MAX_FLIGHT_ID}; no new flight "
                                "id is left (renumber the campaign's flights from 0)")
        return nxt

    # ---- reading ---------------------------------------------------------------------------------
    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self._chunks:
            base = [self._arrays] if len(self._arrays[1]) else []
            parts = base + self._chunks
            self._arrays = tuple(np.concatenate([p[i] for p in parts]) for i in range(4))
            self._chunks = []
        return self._arrays

    @property
    def uav_xy(self) -> np.ndarray:
        return self.arrays[0]

    @property
    def node(self) -> np.ndarray:
        return self.arrays[1]

    @property
    def gain_db(self) -> np.ndarray:
        return self.arrays[2]

    @property
    def flight(self) -> np.ndarray:
        return self.arrays[3]

    def __len__(self) -> int:
        return len(self.node)

    def digest(self) -> str:
        """SHA-256 (hex) of the rows: two logs with the same measurements in the same order agree."""
        h = hashlib.sha256()
        for a, dtype in zip(self.arrays, ("<f8", "<i8", "<f8", "<i8")):
            h.update(np.ascontiguousarray(a, dtype=dtype).tobytes())
        return h.hexdigest()

    @property
    def n_flights(self) -> int:
        return len(np.unique(self.flight))

    def counts_per_node(self) -> np.ndarray:
        return np.bincount(self.node, minlength=self.n_nodes)

    def select(self, nodes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(uav_xy, node, gain_db) of the rows whose node is in ``nodes``."""
        keep = np.isin(self.node, np.asarray(nodes, dtype=np.int64))
        return self.uav_xy[keep], self.node[keep], self.gain_db[keep]

    def point_statistics(self, nodes=None):
        """Sufficient statistics per (unique UAV point, node) for a Gaussian likelihood.

        Returns (points (U, 2), count (U, K'), mean (U, K'), ss (U, K')) over the nodes asked for (all by
        default): sum_i (g_i - psi)^2 over the rows at one point equals ss + count * (mean - psi)^2, so
        every squared-error sum can run over unique points instead of rows. Cells without rows have count
        0, mean 0, ss 0.
        """
        nodes = np.arange(self.n_nodes) if nodes is None else np.asarray(nodes, dtype=np.int64).reshape(-1)
        xy, node, g = self.uav_xy, self.node, self.gain_db
        col = np.full(self.n_nodes, -1, dtype=np.int64)
        col[nodes] = np.arange(len(nodes))
        keep = col[node] >= 0
        xy, c, g = xy[keep], col[node[keep]], g[keep]
        points, inv = np.unique(xy, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        U, K = len(points), len(nodes)
        flat = inv * K + c
        count = np.bincount(flat, minlength=U * K).astype(np.float64)
        total = np.bincount(flat, weights=g, minlength=U * K).astype(np.float64)
        mean = np.divide(total, count, out=np.zeros_like(total), where=count > 0)
        ss = np.bincount(flat, weights=(g - mean[flat]) ** 2, minlength=U * K).astype(np.float64)
        return points, count.reshape(U, K), mean.reshape(U, K), ss.reshape(U, K)

    # ---- state (checkpoints) and files --------------------------------------------------------------
    def state_dict(self) -> dict:
        """Plain arrays and metadata (what ``save`` writes), for checkpoints."""
        uav_xy, node, gain_db, flight = self.arrays
        return {"format": FORMAT, "version": VERSION, "n_nodes": self.n_nodes, "fingerprint": self.fingerprint,
                "uav_xy": uav_xy.copy(), "node": node.copy(), "gain_db": gain_db.copy(), "flight": flight.copy()}

    @classmethod
    def from_state_dict(cls, d: dict, where: str = "measurement log state") -> "MeasurementLog":
        """The log of ``state_dict`` (e.g. from a checkpoint), checked as a file is; then ``check_fits``."""
        if not isinstance(d, dict):
            raise LearningError(f"{where}: not a measurement log (a {type(d).__name__}, expected a mapping)")
        try:
            arrays = {k: np.asarray(d[k]) for k in _KEYS if k in d}
        except (ValueError, TypeError) as exc:
            raise LearningError(f"{where}: not a measurement log ({' '.join(str(exc).split())[:80]})") from None
        return cls._from_arrays(arrays, where)

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        uav_xy, node, gain_db, flight = self.arrays

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:  # a file object: np.savez would append ".npz" to a bare name
                np.savez(fh, format=np.array(FORMAT), version=np.array(VERSION, dtype=np.int64),
                         n_nodes=np.array(self.n_nodes, dtype=np.int64), fingerprint=np.array(self.fingerprint),
                         uav_xy=uav_xy, node=node, gain_db=gain_db, flight=flight)

        try:
            return atomic_write(path, write, overwrite=overwrite)
        except SkyharvestError:
            raise
        except OSError as exc:  # name the destination, never the temporary file beside it
            reason = exc.strerror or type(exc).__name__
            raise LearningError(f"measurement log {path}: cannot write ({reason})") from None

    @classmethod
    def load(cls, path: str | Path, n_nodes: int | None = None, fingerprint: str | None = None) -> "MeasurementLog":
        """Read a log; with ``n_nodes`` / ``fingerprint`` given, refuse one of another scenario."""
        path = Path(path)
        where = f"measurement log {path}"
        data = read_npz(path, "measurement log", _MEMBERS, error=LearningError)
        log = cls._from_arrays(data, where)
        log._check_compatible(n_nodes if n_nodes is not None else log.n_nodes,
                              fingerprint if fingerprint is not None else log.fingerprint, where)
        return log

    @classmethod
    def _from_arrays(cls, data: dict, where: str) -> "MeasurementLog":
        missing = [k for k in _KEYS if k not in data]
        if missing:
            raise LearningError(f"{where}: not a measurement log (missing {missing[0]!r})")
        fmt, version = data["format"], data["version"]
        if fmt.shape != () or fmt.dtype.kind != "U" or str(fmt) != FORMAT:
            raise LearningError(f"{where}: not a measurement log (format {str(fmt)[:40]!r})")
        if version.shape != () or version.dtype.kind not in "iu":
            text = " ".join(str(version).split())[:20]
            got = (f'"{text}" is a string' if version.dtype.kind in "US"
                   else f"{text} is {version.dtype} of shape {version.shape}")
            raise LearningError(f"{where}: version {got}, expected the integer {VERSION}")
        if int(version) != VERSION:
            raise LearningError(f"{where}: unsupported version {int(version)} (expected {VERSION})")
        want = {"n_nodes": ("i", "an integer", 0), "fingerprint": ("U", "a string", 0),
                "uav_xy": ("f8", "a float64 array (rows, 2)", 2), "node": ("i8", "an int64 array", 1),
                "gain_db": ("f8", "a float64 array", 1), "flight": ("i8", "an int64 array", 1)}
        for name, (code, text, ndim) in want.items():
            a = data[name]
            ok_type = a.dtype.kind == code if len(code) == 1 else a.dtype == np.dtype(code)
            if not ok_type or a.ndim != ndim or (name == "uav_xy" and a.shape[1] != 2):
                raise LearningError(f"{where}: {name}: {a.dtype} of shape {a.shape}, expected {text}")
        uav_xy, node, gain_db, flight = (data[k] for k in ("uav_xy", "node", "gain_db", "flight"))
        if not (len(uav_xy) == len(node) == len(gain_db) == len(flight)):
            raise LearningError(f"{where}: uav_xy, node, gain_db, flight: lengths differ "
                                f"({len(uav_xy)}, {len(node)}, {len(gain_db)}, {len(flight)})")
        n_nodes = int(data["n_nodes"])
        if not 1 <= n_nodes <= limits.MAX_NODES:
            raise LearningError(f"{where}: n_nodes: {n_nodes} is not a node count 1..{limits.MAX_NODES}")
        log = cls(n_nodes, str(data["fingerprint"]))
        try:
            _check_rows(uav_xy, node, gain_db, flight, log.n_nodes, "rows")
        except LearningError as exc:
            raise LearningError(f"{where}: corrupt ({exc})") from None
        if len(node):
            log._chunks.append((uav_xy.copy(), node.copy(), gain_db.copy(), flight.copy()))
        return log

    def check_fits(self, scenario, where: str) -> None:
        """Refuse, in one line naming ``where`` and the field, rows that ``scenario`` cannot have produced: a
        UAV position off its map (beyond POSITION_TOL_M), a gain not finite or beyond limits.MAX_ABS_DB, a
        node index outside its nodes, a flight id outside 0..limits.MAX_FLIGHT_ID. A log that passes
        cannot misplace anything it is learned with; call it wherever a log is loaded for a scenario."""
        K = len(scenario.nodes_xy)
        if self.n_nodes != K:
            raise LearningError(f"{where}: n_nodes: the log has {self.n_nodes} nodes but the scenario has {K}")
        uav_xy, node, gain_db, flight = self.arrays
        if not len(node):
            return
        w, h = (float(v) for v in scenario.city.size)
        tol = POSITION_TOL_M
        with np.errstate(invalid="ignore"):
            bad = {
                "uav_xy": (~np.all(np.isfinite(uav_xy) & (uav_xy >= -tol) & (uav_xy <= np.array([w, h]) + tol), axis=1),
                           f"must lie on the map [0, {w:g}] x [0, {h:g}] m"),
                "node": ((node < 0) | (node >= K), f"must be a node index 0..{K - 1}"),
                "gain_db": (~(np.abs(gain_db) <= limits.MAX_ABS_DB),
                            f"must be a finite gain within +-{limits.MAX_ABS_DB:g} dB"),
                "flight": ((flight < 0) | (flight > limits.MAX_FLIGHT_ID),
                           f"must be a flight id 0..{limits.MAX_FLIGHT_ID}"),
            }
        first = min(((int(np.argmax(m)), name) for name, (m, _) in bad.items() if m.any()), default=None)
        if first is None:
            return
        i, name = first
        got = {"uav_xy": lambda: f"({uav_xy[i, 0]:g}, {uav_xy[i, 1]:g})", "node": lambda: str(node[i]),
               "gain_db": lambda: f"{gain_db[i]:g}", "flight": lambda: str(flight[i])}[name]()
        raise LearningError(f"{where}: row {i + 1}, {name}: {bad[name][1]} (got {got})")

    def _check_compatible(self, n_nodes: int, fingerprint: str, where: str) -> None:
        if int(n_nodes) != self.n_nodes:
            raise LearningError(f"{where}: n_nodes: has {self.n_nodes} nodes but the scenario has {n_nodes}")
        if fingerprint != self.fingerprint:
            raise LearningError(f"{where}: fingerprint: recorded in another scenario ({self.fingerprint[:12]!r} "
                                f"!= {fingerprint[:12]!r})")


def _check_rows(uav_xy, node, gain_db, flight, n_nodes: int, where: str) -> None:
    if len(node) == 0:
        return
    if not np.isfinite(uav_xy).all():
        raise LearningError(f"{where}: uav_xy: positions must be finite numbers")
    if not np.isfinite(gain_db).all():
        raise LearningError(f"{where}: gain_db: gains must be finite numbers")
    if node.min() < 0 or node.max() >= n_nodes:
        raise LearningError(f"{where}: node: index out of range 0..{n_nodes - 1}")
    if flight.min() < 0:
        raise LearningError(f"{where}: flight: ids must be >= 0")
    if flight.max() > limits.MAX_FLIGHT_ID:
        raise LearningError(f"{where}: flight: ids must be <= {limits.MAX_FLIGHT_ID} (got {int(flight.max())})")
