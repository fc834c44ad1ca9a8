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
quantization (up to half a cell's diagonal) is the error that remains, which costs the fleet's plan several
per cent. So each node whose coarse support (cells holding >= ``rel_mass`` of its top cell's mass) is at most
``max_cells`` cells is re-scored on ``sub`` x ``sub`` fine points per cell (off the buildings) of that
support and of the coarse likelihood's ``basins`` next-best local maxima (precise rows misfit badly a few
metres off the truth, so the truth's cell can rank below a far basin's), grown by the neighbour cells its
heavy fine points border (``expand`` rounds). Its logged rows are added into fine sums per cell with the same
kernel (per UAV in log order, pooled in UAV order: a replay holds the same numbers bit for bit), judged by
the same pooled channel and likelihood, and its rates, estimate and 90 % radius come from that fine
posterior. A node spread over more cells keeps its coarse posterior (its spread dwarfs the quantization).
What is fixed is kept per cell: the fine points' rate-table index to each UAV's sample points (computed
block by block when first needed) and each node's fine sums with the count of rows in them, so a learner
updated after every flight pays for new cells and new rows only.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from ..errors import LearningError
from .in_flight import (InFlightConfig, InFlightLearner, candidate_grid, channel_of_sums,
                        check_config, log_likelihood_of_sums, posterior_of_log_likelihood)
from .fine_posterior import FineConfig, FinePosterior, FineRefinement, _FineCell  # noqa: F401 (re-exported)
from .localize import FeasibleMap
from .log import scenario_fingerprint
from .posterior import NodePosterior
from .priors import ChannelPrior

RATE_MASS = 1e-9  # fine candidates of less posterior mass are skipped in the rates (as the coarse learner's)


class FleetLearner(FineRefinement):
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
            self._fine_step = self.grid_m / fine.sub
            off = self._fine_step * (np.arange(fine.sub) - (fine.sub - 1) / 2)
            ox, oy = np.meshgrid(off, off, indexing="ij")
            self._fine_offsets = np.column_stack([ox.ravel(), oy.ravel()])
            self._fine_cells: OrderedDict[tuple[int, int], _FineCell] = OrderedDict()
            self._fine_entries = 0
            self._pts_xyz = [np.column_stack([lr.points_xy, np.full(len(lr.points_xy), lr.scenario.uav.altitude)])
                             for lr in self.learners]
        self.reset()

    def reset(self) -> None:
        """Forget every measurement of every UAV (the geometry stays)."""
        for lr in self.learners:
            lr.reset()
        if self.fine_config is not None:
            # per UAV and unknown node its rows so far (point id, gain) in log order: the fine sums' input. A
            # point id is the sample point's index, or P_u + an index into the UAV's points off the lattice
            self._node_rows = [[[] for _ in self.unknown] for _ in range(self.n)]
            self._off_key: list[dict] = [{} for _ in range(self.n)]
            self._off_xy: list[list] = [[] for _ in range(self.n)]
            for cell in self._fine_cells.values():
                cell.sums.clear()
        self._state = None  # (rows, coarse posterior, fine posteriors) of the last update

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
                xy, node, gain, _ = (a[before:lr.rows] for a in log.arrays)
                self._keep_rows(u, xy, np.asarray(node, dtype=np.int64), np.asarray(gain, dtype=float))

    def _keep_rows(self, u: int, xy, node, gain) -> None:
        """UAV u's new rows of the unknown nodes, as (point id, gain) per node in log order."""
        lr = self.learners[u]
        pts, col = np.unique(np.round(xy, 6), axis=0, return_inverse=True)
        ids = np.empty(len(pts), np.int64)
        for i, q in enumerate(pts):
            key = lr._key(q)
            j = lr._point_key.get(key)
            if j is None:  # a campaign's point off the sample points
                j = self._off_key[u].get(key)
                if j is None:
                    j = self._off_key[u][key] = len(self._off_xy[u])
                    self._off_xy[u].append(q)
                j += len(lr.points_xy)
            ids[i] = j
        ids = ids[col.reshape(-1)]
        for row, k in enumerate(self.unknown):
            m = node == k
            if m.any():
                self._node_rows[u][row].append((ids[m], gain[m].copy()))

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

    def log_likelihood(self, line, cov, sigma, sums: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(Ku, C) each unknown node's log-likelihood at the shared candidates, from every UAV's rows."""
        _, stats = self.pooled_sums() if sums is None else sums
        c = self.config
        return log_likelihood_of_sums(stats, line, cov, sigma, c.model_error_db, c.tempering)

    def posterior(self, line, cov, sigma, sums: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(Ku, C) each unknown node's posterior over the shared candidates, from every UAV's rows."""
        return posterior_of_log_likelihood(self.log_likelihood(line, cov, sigma, sums))

    def update(self) -> tuple[list[np.ndarray], np.ndarray]:
        """Per UAV the posterior-expected per-node step rates (P_u, 5, K), and the nodes' coarse posteriors
        (Ku, C); the refined nodes' fine posteriors are ``fine_posteriors()``."""
        sums = self.pooled_sums()
        line, cov, sigma = self.channel(sums)
        post = self.posterior(line, cov, sigma, sums)
        if self.fine_config is None:
            return [lr.node_rates(line, cov, sigma, post) for lr in self.learners], post
        fine = self._refine(line, cov, sigma, post, sums)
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
            self._state = (tuple(self.rows), post, self._refine(line, cov, sigma, post, sums))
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

    def _node_rates(self, u: int, line, cov, sigma, post, fine) -> np.ndarray:
        """(P, 5, K) UAV u's posterior-expected rates: refined nodes over their fine posteriors, the rest as
        the in-flight learner's ``node_rates`` (the same operations)."""
        lr = self.learners[u]
        refined = [row for row, f in enumerate(fine) if f is not None]
        if not refined:
            return lr.node_rates(line, cov, sigma, post)
        table = lr.rate_table(line, cov, sigma).astype(np.float32)
        per_point = np.zeros((len(lr.points_xy), self.n_nodes))
        for i in range(len(self.anchors)):
            per_point[:, self.anchors[i]] = lr._expected_rate(line, cov, sigma, lr._anchor_los[:, i].astype(int),
                                                              lr._anchor_x[:, i])
        rest = [row for row in range(len(self.unknown)) if fine[row] is None]
        if rest:
            support = np.flatnonzero(post[rest].max(axis=0) > RATE_MASS)
            per_point[:, self.unknown[rest]] = (post[rest][:, support].astype(np.float32)
                                                @ table[lr._table_index[support]]).T
        every = np.arange(len(lr.points_xy))
        for row in refined:
            f = fine[row]
            acc = np.zeros(len(lr.points_xy), np.float32)
            for i, key in enumerate(f.cells):
                at = np.flatnonzero(f.cell_of == i)
                heavy = np.flatnonzero(f.weights[at] > RATE_MASS)
                if len(heavy):
                    idx = self._cell_index(self._cell(key), u, heavy, every)
                    acc += f.weights[at[heavy]].astype(np.float32) @ table[idx]
            per_point[:, self.unknown[row]] = acc
        rates = per_point[lr.point_index].mean(axis=2)
        return np.where(lr.valid[..., None], rates, 0.0)
