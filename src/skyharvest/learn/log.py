"""The measurement log: every real-world RSS measurement, kept over flights and saved to ``.npz``.

One row per measurement: the UAV sample position (x, y) (its altitude is the scenario's), the node index
k (as in the scenario), the measured gain g in dB (mean gain plus shadowing, docs/model.md section 5) and
the id of the flight that took it. A real step of S sample points towards K nodes adds S * K rows.

A log belongs to one scenario: it stores the node count and a fingerprint of everything that determines
the measurements (city, UAV, channel, nodes), and refuses to load into another. Files are written
atomically and reload bit-for-bit (same arrays, same dtypes, same order). Campaign files (CSV /
Parquet tables a user can write by hand) are read and written by ``campaign``.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .._io import atomic_write
from ..errors import LearningError

FORMAT = "skyharvest-measurement-log"
VERSION = 1
_KEYS = ("format", "version", "n_nodes", "fingerprint", "uav_xy", "node", "gain_db", "flight")


def scenario_fingerprint(scenario) -> str:
    """SHA-256 (hex) of what fixes the measurements: city boxes and size, UAV, channel and nodes.

    The city enters by content (not by file name), node names and the safety penalty do not enter.
    """
    spec = scenario.spec
    city = scenario.city
    payload = {
        "city": {"size": [float(s) for s in city.size],
                 "boxes": hashlib.sha256(np.ascontiguousarray(city.boxes, dtype="<f8").tobytes()).hexdigest()},
        "uav": spec.uav.model_dump(),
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
        return int(f.max()) + 1 if len(f) else 0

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
    def from_state_dict(cls, d: dict) -> "MeasurementLog":
        return cls._from_arrays({k: np.asarray(d[k]) for k in _KEYS if k in d}, "measurement log state")

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        uav_xy, node, gain_db, flight = self.arrays

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:  # a file object: np.savez would append ".npz" to a bare name
                np.savez(fh, format=np.array(FORMAT), version=np.array(VERSION, dtype=np.int64),
                         n_nodes=np.array(self.n_nodes, dtype=np.int64), fingerprint=np.array(self.fingerprint),
                         uav_xy=uav_xy, node=node, gain_db=gain_db, flight=flight)

        return atomic_write(path, write, overwrite=overwrite)

    @classmethod
    def load(cls, path: str | Path, n_nodes: int | None = None, fingerprint: str | None = None) -> "MeasurementLog":
        """Read a log; with ``n_nodes`` / ``fingerprint`` given, refuse one of another scenario."""
        path = Path(path)
        where = f"measurement log {path}"
        try:
            z = np.load(path, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise LearningError(f"{where}: not a measurement log (expected an .npz archive)")
            with z:
                data = {k: z[k] for k in _KEYS if k in z.files}
        except FileNotFoundError:
            raise LearningError(f"{where}: not found") from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, zlib.error) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise LearningError(f"{where}: unreadable ({reason})") from None
        log = cls._from_arrays(data, where)
        log._check_compatible(n_nodes if n_nodes is not None else log.n_nodes,
                              fingerprint if fingerprint is not None else log.fingerprint, where)
        return log

    @classmethod
    def _from_arrays(cls, data: dict, where: str) -> "MeasurementLog":
        missing = [k for k in _KEYS if k not in data]
        if missing:
            raise LearningError(f"{where}: not a measurement log (missing {missing[0]!r})")
        if data["format"].shape != () or str(data["format"]) != FORMAT:
            raise LearningError(f"{where}: not a measurement log (format {str(data['format'])[:40]!r})")
        if data["version"].shape != () or data["version"].dtype.kind != "i" or int(data["version"]) != VERSION:
            raise LearningError(f"{where}: unsupported version {str(data['version'])[:20]} (expected {VERSION})")
        uav_xy, node, gain_db, flight = (data[k] for k in ("uav_xy", "node", "gain_db", "flight"))
        shapes_ok = (uav_xy.ndim == 2 and uav_xy.shape[1] == 2 and node.ndim == gain_db.ndim == flight.ndim == 1
                     and len(uav_xy) == len(node) == len(gain_db) == len(flight))
        types_ok = (uav_xy.dtype == np.float64 and gain_db.dtype == np.float64 and node.dtype == np.int64
                    and flight.dtype == np.int64 and data["n_nodes"].dtype.kind == "i" and data["n_nodes"].shape == ()
                    and data["fingerprint"].shape == () and data["fingerprint"].dtype.kind == "U")
        if not (shapes_ok and types_ok):
            raise LearningError(f"{where}: corrupt (arrays of wrong shape or type)")
        if int(data["n_nodes"]) < 1:
            raise LearningError(f"{where}: corrupt (node count {int(data['n_nodes'])})")
        log = cls(int(data["n_nodes"]), str(data["fingerprint"]))
        try:
            _check_rows(uav_xy, node, gain_db, flight, log.n_nodes, "rows")
        except LearningError as exc:
            raise LearningError(f"{where}: corrupt ({exc})") from None
        if len(node):
            log._chunks.append((uav_xy.copy(), node.copy(), gain_db.copy(), flight.copy()))
        return log

    def _check_compatible(self, n_nodes: int, fingerprint: str, where: str) -> None:
        if int(n_nodes) != self.n_nodes:
            raise LearningError(f"{where}: has {self.n_nodes} nodes but the scenario has {n_nodes}")
        if fingerprint != self.fingerprint:
            raise LearningError(f"{where}: recorded in another scenario (fingerprint {self.fingerprint[:12]!r} "
                                f"!= {fingerprint[:12]!r})")


def _check_rows(uav_xy, node, gain_db, flight, n_nodes: int, where: str) -> None:
    if len(node) == 0:
        return
    if not (np.isfinite(uav_xy).all() and np.isfinite(gain_db).all()):
        raise LearningError(f"{where}: positions and gains must be finite numbers")
    if node.min() < 0 or node.max() >= n_nodes:
        raise LearningError(f"{where}: node index out of range 0..{n_nodes - 1}")
    if flight.min() < 0:
        raise LearningError(f"{where}: flight ids must be >= 0")
