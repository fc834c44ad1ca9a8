"""One learned world from every UAV's measurements: the in-flight learner (``learn.in_flight``) for a fleet.

Each UAV flies at its own altitude and logs its own ``MeasurementLog``. A row's sums (count, x, x^2, g,
g x, g^2 per node, candidate and class) use that row's own geometry -- x = log10 d - 2 and the LoS class
from the UAV's altitude -- so sums of different UAVs add up to the sums of all rows: one channel line per
class and one posterior per unknown node learned from the whole fleet, as if one UAV had flown every
altitude. So:

- one ``InFlightLearner`` per UAV, on ``scenario.for_uav(u)`` and its world's sample points, all on ONE
  candidate grid (coarsened until candidates x every UAV's sample points fit
  ``limits.MAX_IN_FLIGHT_ENTRIES``: the fleet tabulates one table per UAV);
- ``add_logs``: each UAV's learner adds its own log's new rows, in its own log order;
- ``update``: the per-UAV sums are added up in UAV order (never interleaved, so a replay of saved logs
  holds the same sums bit for bit), the channel and the posteriors computed once from them, and each UAV's
  posterior-expected per-node step rates (P_u, 5, K) read off its own table: the learned fleet is
  ``fleet.with_rates(rates)``.

Fine refinement (``FineConfig``, on by default): the shared grid is coarse (12.5 m on fleet-paper: the
tables of every UAV must fit the limit), and once a node's posterior sits on one or a few cells the grid's
quantization (up to half a diagonal) is the error that remains, which costs the fleet's plan several per
cent. So each node whose coarse support (cells holding >= ``rel_mass`` of its top cell's mass, their
neighbours too) is at most ``max_cells`` cells is re-scored on a sub-grid of ``sub`` x ``sub`` points per
support cell (off the buildings): its logged rows are added into fine sums with the same kernel (per UAV in
log order, pooled in UAV order, so a replay holds the same numbers bit for bit), judged by the same pooled
channel and likelihood, and its rates, estimate and 90 % radius come from that fine posterior. A node still
spread over more cells keeps its coarse posterior (its spread dwarfs the quantization). The fine points'
LoS to each UAV's sample points is fixed geometry: computed when first needed (a block of rows x columns)
and kept, so a learner updated after every flight pays only for new cells and newly measured points.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .. import limits
from ..errors import LearningError
from .in_flight import (N_BINS, InFlightConfig, InFlightLearner, _add_rows, candidate_grid, channel_of_sums,
                        check_config, log_likelihood_of_sums, posterior_of_log_likelihood)
from .localize import FeasibleMap
from .log import scenario_fingerprint
from .posterior import NodePosterior
from .priors import ChannelPrior

RATE_MASS = 1e-9  # fine candidates of less posterior mass are skipped in the rates (as the coarse learner's)


@dataclass(frozen=True)
class FineConfig:
    """The local fine refinement of each concentrated node posterior (see the module docstring)."""

    sub: int = 5  # fine points per support cell and axis: spacing grid_m / sub, covering the cell
    rel_mass: float = 1e-3  # coarse cells holding >= this fraction of the node's top cell's mass are its support
    max_cells: int = 24  # a node with more support cells than this (before neighbours) is left coarse
    neighbours: bool = True  # each support cell's 8 neighbours too (the truth's cell can rank below a neighbour
    # at the coarse centres when a shadow edge crosses it)

    def __post_init__(self):
        if not (int(self.sub) == self.sub and self.sub >= 1 and 0 < self.rel_mass <= 1 and self.max_cells >= 1):
            raise LearningError(f"fleet learner: fine: needs an integer sub >= 1, 0 < rel_mass <= 1 and "
                                f"max_cells >= 1 (got sub={self.sub}, rel_mass={self.rel_mass}, "
                                f"max_cells={self.max_cells})")


@dataclass
class FinePosterior:
    """One node's fine posterior: points (F, 2), weights (F,) summing to 1, the coarse cells (i, j) it covers."""

    points: np.ndarray
    weights: np.ndarray
    cells: list[tuple[int, int]]
    cell_of: np.ndarray  # (F,) position of each point's cell in ``cells``


class _FineCell:
    """A coarse lattice cell's fine points and, per UAV, their LoS class to its sample points (-1: not yet
    computed; filled block by block when needed)."""

    def __init__(self, xy: np.ndarray, node_height: float, n_points: list[int]):
        self.xy = xy
        self.xyz = np.column_stack([xy, np.full(len(xy), node_height)])
        self.los = [np.full((len(xy), n), -1, np.int8) for n in n_points]


class FleetLearner:
    """Per-UAV running sums of the fleet's logs; ``update()`` pools them into the fleet's learned rates.
    ``fine``: the local refinement of concentrated node posteriors (None: off, the coarse grid alone)."""

    def __init__(self, scenario, fleet, prior: ChannelPrior | None = None, config: InFlightConfig | None = None,
                 fine: FineConfig | None = FineConfig()):
        if len(scenario.uavs) != fleet.n:
            raise LearningError(f"fleet learner: fleet: {fleet.n} UAVs but the scenario has {len(scenario.uavs)}")
        for u, (w, spec) in enumerate(zip(fleet.worlds, scenario.uavs)):
            if w.altitude != float(spec.altitude):
                raise LearningError(f"fleet learner: fleet.worlds[{u}]: altitude {w.altitude:g} m, but the "
                                    f"scenario's uavs[{u}] flies at {float(spec.altitude):g} m")
        if fine is not None and not isinstance(fine, FineConfig):
            raise LearningError(f"fleet learner: fine: a FineConfig or None, got {type(fine).__name__}")
        self.scenario, self.prior = scenario, prior or ChannelPrior()
        self.config = config or InFlightConfig()
        check_config(self.config)
        self.fine_config = fine
        self.n = fleet.n
        n_points = sum(len(w.points_xy) for w in fleet.worlds)
        cand, self.grid_m = candidate_grid(scenario.uav_city, scenario.node_height, self.config.grid_m, n_points)
        views = [scenario.for_uav(u) for u in range(self.n)]
        self._fingerprints = [scenario_fingerprint(v) for v in views]
        self.learners = [InFlightLearner(v, w.points_xy, w.point_index, w.valid, self.prior, self.config,
                                         candidates=cand, candidates_step=self.grid_m)
                         for v, w in zip(views, fleet.worlds)]
        first = self.learners[0]
        self.cand, self.known, self.n_nodes = first.cand, first.known, first.n_nodes
        self.anchors, self.unknown = first.anchors, first.unknown
        if fine is not None:
            self._fmap = FeasibleMap(scenario.uav_city, scenario.node_height)
            self._cell_ij = np.rint((self.cand - self.grid_m / 2) / self.grid_m).astype(np.int64)
            self._cell_key = {(int(a), int(b)): c for c, (a, b) in enumerate(self._cell_ij)}
            h = self.grid_m / fine.sub
            off = h * (np.arange(fine.sub) - (fine.sub - 1) / 2)
            ox, oy = np.meshgrid(off, off, indexing="ij")
            self._fine_offsets = np.column_stack([ox.ravel(), oy.ravel()])
            self._fine_cells: OrderedDict[tuple[int, int], _FineCell] = OrderedDict()
            self._fine_entries = 0
            self._pts_xyz = [np.column_stack([lr.points_xy, np.full(len(lr.points_xy), float(lr.scenario.uav.altitude))])
                             for lr in self.learners]
        self.reset()

    def reset(self) -> None:
        """Forget every measurement of every UAV (the geometry stays)."""
        for lr in self.learners:
            lr.reset()
        # the rows added so far, per UAV (uav_xy, node, gain_db): the fine sums are recomputed from them
        self._logged = [[] for _ in range(self.n)]
        self._state = None  # (rows, sums, channel, coarse posterior, fine posteriors) of the last update

    @property
    def rows(self) -> list[int]:
        """Log rows added so far, per UAV."""
        return [lr.rows for lr in self.learners]

    # ---- adding measurements -------------------------------------------------------------------
    def add_logs(self, logs) -> None:
        """Add each UAV's new log rows (``logs[u]``: UAV u's log, which only ever grows) to its own sums."""
        logs = list(logs)
        if len(logs) != self.n:
            raise LearningError(f"fleet learner: logs: one measurement log per UAV ({self.n}) needed, got {len(logs)}")
        for u, log in enumerate(logs):
            n_nodes = getattr(log, "n_nodes", self.n_nodes)
            if n_nodes != self.n_nodes:
                raise LearningError(f"fleet learner: logs[{u}]: n_nodes: the log has {n_nodes} nodes but the "
                                    f"scenario has {self.n_nodes}")
            fp = getattr(log, "fingerprint", "")
            if fp and fp != self._fingerprints[u]:  # another UAV's log: its rows would get this UAV's altitude
                raise LearningError(f"fleet learner: logs[{u}]: fingerprint: not recorded by UAV {u} of this "
                                    f"scenario ({fp[:12]!r} != {self._fingerprints[u][:12]!r})")
        for u, (lr, log) in enumerate(zip(self.learners, logs)):
            before = lr.rows
            lr.add_log(log)
            if self.fine_config is not None and lr.rows > before:
                xy, node, gain, _ = log.arrays
                self._logged[u].append((np.array(xy[before:lr.rows], dtype=float),
                                        np.array(node[before:lr.rows], dtype=np.int64),
                                        np.array(gain[before:lr.rows], dtype=float)))

    def pooled_sums(self) -> tuple[np.ndarray, np.ndarray]:
        """The fleet's sums, added up in UAV order: anchors (2, 6) per class, unknown nodes (Ku, C, 2, 6)."""
        anchor = self.learners[0].anchor_stats[0, 0].copy()
        stats = self.learners[0].stats.copy()
        for lr in self.learners[1:]:
            anchor += lr.anchor_stats[0, 0]
            stats += lr.stats
        return anchor, stats

    # ---- the pooled world ------------------------------------------------------------------------
    def channel(self, sums: tuple[np.ndarray, np.ndarray] | None = None):
        """Per class: line (level, slope), its covariance (2, 2) and the shadowing sigma, of every UAV's anchors."""
        anchor, _ = self.pooled_sums() if sums is None else sums
        return channel_of_sums(anchor, self.prior)

    def posterior(self, line, cov, sigma, sums: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(Ku, C) each unknown node's posterior over the shared candidates, from every UAV's rows."""
        _, stats = self.pooled_sums() if sums is None else sums
        c = self.config
        return posterior_of_log_likelihood(log_likelihood_of_sums(stats, line, cov, sigma, c.model_error_db,
                                                                  c.tempering))

    def update(self) -> tuple[list[np.ndarray], np.ndarray]:
        """Per UAV the posterior-expected per-node step rates (P_u, 5, K), and the nodes' coarse posteriors
        (Ku, C); the refined nodes' fine posteriors are ``fine_posteriors()``."""
        sums = self.pooled_sums()
        line, cov, sigma = self.channel(sums)
        post = self.posterior(line, cov, sigma, sums)
        if self.fine_config is None:
            return [lr.node_rates(line, cov, sigma, post) for lr in self.learners], post
        fine = self._refine(line, cov, sigma, post)
        self._state = (tuple(self.rows), post, fine)
        return [self._node_rates(u, line, cov, sigma, post, fine) for u in range(self.n)], post

    def _posterior_now(self) -> np.ndarray:
        sums = self.pooled_sums()
        return self.posterior(*self.channel(sums), sums)

    def fine_posteriors(self) -> list[FinePosterior | None]:
        """Per unknown node its fine posterior of the current sums (None: the node is left coarse; every node
        with the refinement off)."""
        if self.fine_config is None:
            return [None] * len(self.unknown)
        if self._state is None or self._state[0] != tuple(self.rows):
            sums = self.pooled_sums()
            line, cov, sigma = self.channel(sums)
            post = self.posterior(line, cov, sigma, sums)
            self._state = (tuple(self.rows), post, self._refine(line, cov, sigma, post))
        return self._state[2]

    def estimates(self, post: np.ndarray | None = None) -> np.ndarray:
        """(K, 2) each node's posterior-mean position (anchors: their known position), for reports; with
        ``post`` (Ku, C) given, of that coarse posterior alone."""
        fine = [None] * len(self.unknown) if post is not None else self.fine_posteriors()
        post = self._posterior_now() if post is None else post
        out = np.asarray(self.scenario.nodes_xy, dtype=float).copy()
        if len(self.unknown):
            out[self.unknown] = post @ self.cand
        for row, f in enumerate(fine):
            if f is not None:
                out[self.unknown[row]] = f.weights @ f.points
        return out

    def radius90(self, post: np.ndarray | None = None) -> np.ndarray:
        """(K,) radius (m) around each node's posterior mean holding 90 % of its posterior mass (each
        candidate standing for its grid cell, as ``posterior.NodePosterior.radius``); 0 for anchors. With
        ``post`` (Ku, C) given, of that coarse posterior alone."""
        fine = [None] * len(self.unknown) if post is not None else self.fine_posteriors()
        post = self._posterior_now() if post is None else post
        est = self.estimates(post) if all(f is None for f in fine) else self.estimates()
        out = np.zeros(self.n_nodes)
        half = np.full(len(self.cand), self.grid_m / 2)
        for row, k in enumerate(self.unknown):
            f = fine[row]
            if f is None:
                out[k] = NodePosterior(self.cand, post[row], half).radius(est[k], 0.9)
            else:
                h = np.full(len(f.points), self.grid_m / self.fine_config.sub / 2)
                out[k] = NodePosterior(f.points, f.weights, h).radius(est[k], 0.9)
        return out

    # ---- the fine refinement -------------------------------------------------------------------
    def support_cells(self, post_row: np.ndarray) -> list[tuple[int, int]] | None:
        """The coarse lattice cells (i, j) one node's fine posterior covers, sorted; None: too spread to refine."""
        fc = self.fine_config
        top = np.flatnonzero(post_row >= fc.rel_mass * post_row.max())
        if len(top) > fc.max_cells:
            return None
        cells = {(int(a), int(b)) for a, b in self._cell_ij[top]}
        if fc.neighbours:
            cells = {(a + da, b + db) for a, b in cells for da in (-1, 0, 1) for db in (-1, 0, 1)}
        return sorted(cells)

    def _cell(self, key: tuple[int, int]) -> _FineCell | None:
        """The fine points of one lattice cell (None: none off the buildings), kept while the cache allows."""
        cell = self._fine_cells.get(key)
        if cell is None:
            centre = self.grid_m / 2 + self.grid_m * np.asarray(key, dtype=float)
            xy = centre + self._fine_offsets
            xy = xy[self._fmap.feasible(xy)]
            cell = _FineCell(xy, float(self.scenario.node_height), [len(lr.points_xy) for lr in self.learners])
            self._fine_cells[key] = cell
            self._fine_entries += len(xy) * sum(len(lr.points_xy) for lr in self.learners)
            while self._fine_entries > 2 * limits.MAX_IN_FLIGHT_ENTRIES and len(self._fine_cells) > 1:
                _, old = self._fine_cells.popitem(last=False)  # least recently used
                self._fine_entries -= len(old.xy) * sum(o.shape[1] for o in old.los)
        else:
            self._fine_cells.move_to_end(key)
        return cell if len(cell.xy) else None

    def _cell_los(self, cell: _FineCell, u: int, rows: np.ndarray | slice, cols: np.ndarray) -> np.ndarray:
        """(rows, cols) LoS class of the cell's fine points to UAV u's sample points, the missing ones computed."""
        store = cell.los[u]
        block = store[rows][:, cols]
        miss = (block < 0).any(axis=0)
        if miss.any():
            cm = cols[miss]
            xyz = cell.xyz[rows]
            new = self.learners[u].scenario.uav_los_index.los(xyz[:, None, :], self._pts_xyz[u][cm][None, :, :])
            r = np.arange(len(cell.xy))[rows]
            store[np.ix_(r, cm)] = new
            block = store[rows][:, cols]
        return block.astype(np.int64)

    def _rows_by_node(self, u: int):
        """UAV u's logged rows: unique points (rounded, as the in-flight learner's), their sample point (-1: off
        the lattice), and per row its point, node and gain, grouped by node in log order."""
        parts = self._logged[u]
        if not parts:
            return None
        if len(parts) > 1:
            parts[:] = [tuple(np.concatenate([p[i] for p in parts]) for i in range(3))]
        xy, node, gain = parts[0]
        pts, col = np.unique(np.round(xy, 6), axis=0, return_inverse=True)
        lr = self.learners[u]
        lattice = np.array([lr._point_key.get(lr._key(p), -1) for p in pts], dtype=np.int64)
        order = np.argsort(node, kind="stable")
        bounds = np.searchsorted(node[order], np.arange(self.n_nodes + 1))
        return pts, lattice, col.reshape(-1).astype(np.int64)[order], gain[order], bounds

    def _refine(self, line, cov, sigma, post) -> list[FinePosterior | None]:
        """Each unknown node's fine posterior over the fine points of its support cells (None: left coarse)."""
        c = self.config
        grouped = [self._rows_by_node(u) for u in range(self.n)]
        out: list[FinePosterior | None] = []
        for row, k in enumerate(self.unknown):
            keys = self.support_cells(post[row])
            cells = [] if keys is None else [(key, self._cell(key)) for key in keys]
            cells = [(key, cell) for key, cell in cells if cell is not None]
            if not cells:
                out.append(None)
                continue
            points = np.concatenate([cell.xy for _, cell in cells])
            stats = np.zeros((1, len(points), 2, 6))
            for u, g in enumerate(grouped):  # per UAV in log order, pooled in UAV order
                if g is None or g[4][k] == g[4][k + 1]:
                    continue
                pts, lattice, col, gain, bounds = g
                col, gain = col[bounds[k]:bounds[k + 1]], gain[bounds[k]:bounds[k + 1]]
                used, col = np.unique(col, return_inverse=True)
                cls = self._classes(cells, u, pts[used], lattice[used])
                x = self.learners[u]._x_between(pts[used][None, :, :], points[:, None, :])
                part = np.zeros_like(stats)
                _add_rows(part, cls, x, col.reshape(-1).astype(np.int64), np.zeros(len(col), np.int64), gain)
                stats += part
            ll = log_likelihood_of_sums(stats, line, cov, sigma, c.model_error_db, c.tempering)
            w = posterior_of_log_likelihood(ll)[0]
            cell_of = np.repeat(np.arange(len(cells)), [len(cell.xy) for _, cell in cells])
            out.append(FinePosterior(points, w, [key for key, _ in cells], cell_of))
        return out

    def _classes(self, cells, u: int, pts: np.ndarray, lattice: np.ndarray) -> np.ndarray:
        """(F, n) LoS class of every fine point of ``cells`` to UAV u's measured points: sample points from the
        kept geometry, points off the lattice (a campaign's) from the map."""
        on = lattice >= 0
        blocks = []
        for _, cell in cells:
            b = np.empty((len(cell.xy), len(pts)), np.int64)
            if on.any():
                b[:, on] = self._cell_los(cell, u, slice(None), lattice[on])
            if (~on).any():
                xyz = np.column_stack([pts[~on], np.full((~on).sum(), float(self.learners[u].scenario.uav.altitude))])
                b[:, ~on] = self.learners[u].scenario.uav_los_index.los(cell.xyz[:, None, :], xyz[None, :, :])
            blocks.append(b)
        return np.concatenate(blocks)

    def _node_rates(self, u: int, line, cov, sigma, post, fine) -> np.ndarray:
        """(P, 5, K) UAV u's posterior-expected rates: refined nodes over their fine posteriors, the rest as
        the in-flight learner's ``node_rates``."""
        lr = self.learners[u]
        refined = [row for row, f in enumerate(fine) if f is not None]
        if not refined:
            return lr.node_rates(line, cov, sigma, post)
        coarse = post.copy()
        coarse[refined] = 0.0
        anchors, unknown = lr._point_rates(line, cov, sigma, coarse)
        table = lr.rate_table(line, cov, sigma).astype(np.float32)
        span = lr._x_hi - lr._x_lo
        every = np.arange(len(lr.points_xy))
        for row in refined:
            f = fine[row]
            acc = np.zeros(len(lr.points_xy), np.float32)
            for i, key in enumerate(f.cells):
                sel = np.flatnonzero((f.cell_of == i) & (f.weights > RATE_MASS))
                if not len(sel):
                    continue
                cell = self._fine_cells[key] if key in self._fine_cells else self._cell(key)
                first = np.flatnonzero(f.cell_of == i)[0]
                local = sel - first
                los = self._cell_los(cell, u, local, every)
                b = np.rint((lr._x_between(lr.points_xy[None, :, :], cell.xy[local][:, None, :]) - lr._x_lo)
                            / span * (N_BINS - 1))
                idx = los * N_BINS + np.clip(b, 0, N_BINS - 1).astype(np.int64)
                acc += f.weights[sel].astype(np.float32) @ table[idx]
            unknown[row] = acc
        per_point = np.zeros((len(lr.points_xy), self.n_nodes))
        for i, r in zip(self.anchors, anchors):
            per_point[:, i] = r
        per_point[:, self.unknown] = unknown.T
        rates = per_point[lr.point_index].mean(axis=2)
        return np.where(lr.valid[..., None], rates, 0.0)
