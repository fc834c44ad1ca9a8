"""The fleet learner's local fine refinement of concentrated node posteriors (``fleet_learner`` module
docstring, "Fine refinement"): the fine points of a node's coarse support cells and best basins, their
rate-table indices and fine sums kept per cell, and the fine posterior under the pooled channel.

A mixin of ``FleetLearner``: it reads the learner's grid (``cand``, ``grid_m``, ``_cell_ij``), its per-UAV
in-flight learners and its kept rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import limits
from ..errors import LearningError
from .in_flight import N_BINS, _add_rows, log_likelihood_of_sums, posterior_of_log_likelihood
from .localize import local_minima


@dataclass(frozen=True)
class FineConfig:
    """The local fine refinement of each concentrated node posterior (see the module docstring)."""

    sub: int = 5  # fine points per support cell and axis: spacing grid_m / sub, covering the cell
    rel_mass: float = 1e-3  # coarse cells (fine points) holding >= this fraction of the node's top one's mass
    max_cells: int = 24  # a node with more coarse support cells than this is left coarse
    basins: int = 3  # the cells of this many more of the coarse likelihood's best local maxima refined too: with
    # many precise rows a candidate a few metres off the truth misfits badly, so the truth's cell can rank below
    # a far basin's and hold none of the coarse mass
    expand: int = 3  # rounds of adding the neighbour cells the fine mass reaches (the truth's cell can rank
    # below a neighbour at the coarse centres when a shadow edge crosses it)

    def __post_init__(self):
        if not (int(self.sub) == self.sub and self.sub >= 1 and 0 < self.rel_mass <= 1 and self.max_cells >= 1
                and int(self.expand) == self.expand and self.expand >= 0 and int(self.basins) == self.basins
                and self.basins >= 0):
            raise LearningError(f"fleet learner: fine: needs integers sub >= 1, expand >= 0 and basins >= 0, "
                                f"0 < rel_mass <= 1 and max_cells >= 1 (got sub={self.sub}, rel_mass={self.rel_mass}, "
                                f"max_cells={self.max_cells}, expand={self.expand}, basins={self.basins})")


@dataclass
class FinePosterior:
    """One node's fine posterior: points (F, 2), weights (F,) summing to 1, the coarse lattice cells (i, j) it
    covers and each point's position in that list."""

    points: np.ndarray
    weights: np.ndarray
    cells: list[tuple[int, int]]
    cell_of: np.ndarray


UNSET = np.uint16(65535)  # a (fine point, sample point) pair not tabulated yet


class _FineCell:
    """A coarse lattice cell's fine points; per UAV their rate-table index (class x N_BINS + log-distance bin)
    to its sample points, filled block by block when needed; per (UAV, node) the fine sums of that node's
    rows added so far and how many."""

    def __init__(self, xy: np.ndarray, node_height: float, n_points: list[int]):
        self.xy = xy
        self.xyz = np.column_stack([xy, np.full(len(xy), node_height)])
        self.index = [np.full((len(xy), n), UNSET, np.uint16) for n in n_points]
        self.sums: dict[tuple[int, int], tuple[np.ndarray, int]] = {}


class FineRefinement:
    """The refinement's methods (see the module docstring)."""

    def support_cells(self, post_row: np.ndarray) -> list[tuple[int, int]] | None:
        """The coarse lattice cells (i, j) holding >= ``rel_mass`` of one node's top cell's mass, sorted; None:
        more than ``max_cells`` (too spread to refine)."""
        fc = self.fine_config
        top = np.flatnonzero(post_row >= fc.rel_mass * post_row.max())
        if len(top) > fc.max_cells:
            return None
        return sorted({(int(a), int(b)) for a, b in self._cell_ij[top]})

    def _cell(self, key: tuple[int, int]) -> _FineCell:
        """The fine points (off the buildings) of one lattice cell, kept while the cache allows."""
        cell = self._fine_cells.get(key)
        if cell is not None:
            self._fine_cells.move_to_end(key)
            return cell
        centre = self.grid_m / 2 + self.grid_m * np.asarray(key, dtype=float)
        xy = centre + self._fine_offsets
        cell = _FineCell(xy[self._fmap.feasible(xy)], float(self.scenario.node_height),
                         [len(lr.points_xy) for lr in self.learners])
        self._fine_cells[key] = cell
        self._fine_entries += len(cell.xy) * sum(len(lr.points_xy) for lr in self.learners)
        while self._fine_entries > limits.MAX_IN_FLIGHT_ENTRIES and len(self._fine_cells) > 1:
            _, old = self._fine_cells.popitem(last=False)  # least recently used
            self._fine_entries -= len(old.xy) * sum(t.shape[1] for t in old.index)
        return cell

    def _cell_index(self, cell: _FineCell, u: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(rows, cols) rate-table index of the cell's fine points to UAV u's sample points (as the in-flight
        learner tabulates its candidates), the pairs not yet tabulated computed now."""
        table = cell.index[u]
        block = table[np.ix_(rows, cols)]
        miss = (block == UNSET).any(axis=0)
        if miss.any():
            lr, cm = self.learners[u], cols[miss]
            los = lr.scenario.uav_los_index.los(cell.xyz[rows][:, None, :], self._pts_xyz[u][cm][None, :, :])
            x = lr._x_between(lr.points_xy[cm][None, :, :], cell.xy[rows][:, None, :])
            b = np.rint((x - lr._x_lo) / (lr._x_hi - lr._x_lo) * (N_BINS - 1))
            table[np.ix_(rows, cm)] = los * N_BINS + np.clip(b, 0, N_BINS - 1).astype(np.uint16)
            block = table[np.ix_(rows, cols)]
        return block

    def _rows_of(self, u: int, row: int) -> tuple[np.ndarray, np.ndarray]:
        """UAV u's rows of unknown node ``row`` so far: point ids and gains, in log order."""
        parts = self._node_rows[u][row]
        if not parts:
            return np.zeros(0, np.int64), np.zeros(0)
        if len(parts) > 1:
            parts[:] = [(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))]
        return parts[0]

    def _cell_sums(self, cell: _FineCell, row: int) -> np.ndarray:
        """(n, 2, 6) the cell's fine sums of unknown node ``row``: every UAV's rows added in log order to its own
        sums (only rows new since the last call), pooled in UAV order."""
        lrs = self.learners
        pooled = None
        for u, lr in enumerate(lrs):
            ids, gain = self._rows_of(u, row)
            stats, done = cell.sums.get((u, row), (None, 0))
            if stats is None:
                stats = np.zeros((1, len(cell.xy), 2, 6))
            if len(ids) > done:
                used, col = np.unique(ids[done:], return_inverse=True)
                on = used < len(lr.points_xy)
                pts = np.empty((len(used), 2))
                pts[on] = lr.points_xy[used[on]]
                if (~on).any():
                    pts[~on] = np.asarray(self._off_xy[u])[used[~on] - len(lr.points_xy)]
                cls = np.empty((len(cell.xy), len(used)), np.int64)
                every = np.arange(len(cell.xy))
                if on.any():
                    cls[:, on] = self._cell_index(cell, u, every, used[on]) >= N_BINS
                if (~on).any():  # a campaign's points: their LoS from the map (as the in-flight learner's)
                    xyz = np.column_stack([pts[~on], np.full((~on).sum(), float(lr.scenario.uav.altitude))])
                    cls[:, ~on] = lr.scenario.uav_los_index.los(cell.xyz[:, None, :], xyz[None, :, :])
                x = lr._x_between(pts[None, :, :], cell.xy[:, None, :])
                _add_rows(stats, cls, x, col.reshape(-1).astype(np.int64), np.zeros(len(col), np.int64),
                          gain[done:])
                cell.sums[(u, row)] = (stats, len(ids))
            pooled = stats[0].copy() if pooled is None else pooled + stats[0]
        return pooled

    def _refine(self, line, cov, sigma, post, sums) -> list[FinePosterior | None]:
        """Each unknown node's fine posterior over the fine points of its support cells and best basins, grown
        by the neighbour cells its heavy fine points border (None: left coarse)."""
        fc, c = self.fine_config, self.config
        ll_coarse = self.log_likelihood(line, cov, sigma, sums) if fc.basins else None
        out: list[FinePosterior | None] = []
        for row in range(len(self.unknown)):
            keys = self.support_cells(post[row])
            if keys is None:
                out.append(None)
                continue
            if fc.basins:
                v = -ll_coarse[row]
                order = np.argsort(v, kind="stable")
                best = order[self._minima(v)[order]][:fc.basins + 1]
                keys = sorted(set(keys) | {(int(a), int(b)) for a, b in self._cell_ij[best]})
            ll_of: dict[tuple[int, int], np.ndarray] = {}
            for round_ in range(fc.expand + 1):
                for key in keys:
                    if key not in ll_of:
                        cell = self._cell(key)
                        ll_of[key] = (log_likelihood_of_sums(self._cell_sums(cell, row)[None], line, cov, sigma,
                                                             c.model_error_db, c.tempering)[0]
                                      if len(cell.xy) else np.zeros(0))
                keys = [k for k in keys if len(ll_of[k])]
                if not keys:  # every fine point inside a building (a sub-grid missing the cells' centres)
                    break
                points = np.concatenate([self._cell(k).xy for k in keys])
                ll = np.concatenate([ll_of[k] for k in keys])
                w = posterior_of_log_likelihood(ll[None])[0]
                if round_ == fc.expand:
                    break
                grown = self._bordering(points[w >= fc.rel_mass * w.max()], keys)
                if not grown:
                    break
                keys = sorted(set(keys) | grown)
            if not keys:
                out.append(None)
                continue
            cell_of = np.repeat(np.arange(len(keys)), [len(ll_of[k]) for k in keys])
            out.append(FinePosterior(points, w, keys, cell_of))
        return out

    def _minima(self, v: np.ndarray) -> np.ndarray:
        """(C,) which candidates are no worse than any of their 8 grid neighbours (one per basin)."""
        return local_minima(self.cand, v, self.grid_m)

    def _bordering(self, heavy: np.ndarray, keys) -> set[tuple[int, int]]:
        """Lattice cells not in ``keys`` holding a fine neighbour (8-neighbourhood) of a heavy fine point."""
        h = self._fine_step
        d = h * np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if a or b], dtype=float)
        nb = (heavy[:, None, :] + d[None]).reshape(-1, 2)
        nb = nb[self._fmap.feasible(nb)]
        ij = np.floor(nb / self.grid_m).astype(np.int64)
        return {(int(a), int(b)) for a, b in ij} - set(keys)
