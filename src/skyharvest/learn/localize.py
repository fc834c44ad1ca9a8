"""Localization of the unknown nodes (paper eq. 18-19) by a map-aware PSO over the learned channel.

For one unknown node and a candidate position c, every measurement of that node is classified LoS or
NLoS by the 3D map *for that candidate* (exact ``LosIndex`` geometry from c to the UAV sample point), and

    L*(c) = log(sigma_LoS^2 / sigma_NLoS^2) |M_LoS(c)| + sum_z sum_{n in M_z(c)} (g_n - psi*(d_n, phi_n, z))^2 / sigma_z^2

(eq. 18). Here the log-ratio term does depend on c (the classes move with the candidate), so it stays.
Nodes are localized one by one (the paper's single-node decomposition; the channel is shared).

What makes it fast and robust (each step measured on the paper scenario, ``bench_localization``):

* Measurements are reduced to unique UAV points with count, mean and scatter per point (a sum of
  squares over the rows at a point is ss + n (mean - psi)^2), so a candidate costs one LoS test and one
  table look-up per unique point, whatever the number of flights over it.
* The network is never called inside the search: ``LearnedChannel.table`` tabulates psi* per class on a
  0.05 m ground-distance grid (UAV altitude and node height are fixed, so d and phi follow from the
  ground distance), interpolated linearly.
* The landscape is a patchwork: each measurement's class flips along the shadow edges of buildings, a
  misclassified short link costs hundreds, and the cell of the true position is often under a square
  metre. A PSO started uniformly over the map, and even one seeded at the best point of a coarse scan,
  regularly ends a few metres off in a neighbouring cell (or in a far basin). Hence:
  1. coarse global scan: every point of a ``grid_step`` grid (offset drawn from the seed, so the truth
     is not on it by construction) outside the buildings is scored; its LoS matrix to the measurement
     points is computed once and shared by all unknown nodes. For this ranking only, each measurement's
     misfit is truncated at ``scan_cap`` sigma^2 (robust to the few misclassified links that a point a
     few metres from the truth has), which put the right basin first for every node and seed tried;
  2. the ``n_starts`` best well-separated scan points are each refined by a zoom: local scans of ever
     finer grids (``zoom`` steps, each over +- the previous step) with the exact L*;
  3. an independent PSO swarm is seeded at each zoomed start (the start itself plus particles spread
     around it) and run on the exact L*; the best point seen by any stage is the estimate.
* Candidates stay feasible (inside the map, outside every building): ``FeasibleMap`` clips to the map and
  pushes a candidate that lands inside a building to the nearest face; if that lands in another building,
  the particle keeps its previous (feasible) position.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import LearningError
from .channel_net import GainTable, LearnedChannel
from .pso import PSOConfig, pso


@dataclass(frozen=True)
class LocalizeConfig:
    grid_step: float = 10.0  # spacing of the coarse global scan (m); its offset is drawn from the seed
    n_starts: int = 2  # best well-separated coarse points, each refined and then searched by its own swarm
    start_separation: float = 30.0  # minimum distance between two starts (m)
    zoom: tuple[float, ...] = (2.0, 0.5, 0.125)  # local scans around each start, each over +- the previous step
    seed_spread: float = 0.5  # s.d. of the particles around their (zoomed) start (m)
    scan_cap: float | None = 9.0  # robust truncation (sigma^2 units) of the coarse scan's misfit; None: exact
    pso: PSOConfig = field(default_factory=lambda: PSOConfig(n_particles=12, iterations=20, patience=8, tol=1e-9))
    table_step: float = 0.05  # ground-distance step of the tabulated channel (m)

    def __post_init__(self):
        if not (self.grid_step > 0 and all(z > 0 for z in self.zoom) and self.table_step > 0 and self.n_starts >= 1
                and self.start_separation >= 0 and self.seed_spread >= 0):
            raise ValueError("grid_step, zoom and table_step must be > 0, n_starts >= 1, distances >= 0")


@dataclass
class NodeEstimate:
    node: int  # index of the node in the scenario
    position: np.ndarray  # (2,)
    objective: float  # L* at the estimate
    measurements: int  # measurements of this node used
    error_m: float | None = None  # distance to the true position, when known (evaluation only)
    seconds: float = 0.0

    def to_json(self) -> dict:
        out = {"node": int(self.node), "position": [float(v) for v in self.position],
               "objective": float(self.objective), "measurements": int(self.measurements)}
        if self.error_m is not None:
            out["error_m"] = float(self.error_m)
        return out


class FeasibleMap:
    """Where a ground node can be: inside the map [0, Lx] x [0, Ly] and outside every building's interior."""

    def __init__(self, city, node_height: float = 0.0):
        self.city = city
        self.size = np.asarray(city.size, dtype=float)
        b = city.boxes
        # Only buildings taller than the node can contain it.
        self.boxes = b[b[:, 4] > node_height]
        self.node_height = float(node_height)

    def inside_box(self, xy: np.ndarray) -> np.ndarray:
        """(n, B) bool: strictly inside the footprint of box j (the interior test of ``City``)."""
        b = self.boxes
        x, y = xy[:, 0:1], xy[:, 1:2]
        return (x > b[None, :, 0]) & (x < b[None, :, 2]) & (y > b[None, :, 1]) & (y < b[None, :, 3])

    def feasible(self, xy) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        in_map = np.all((xy >= 0) & (xy <= self.size), axis=1)
        return in_map & ~self.inside_box(xy).any(axis=1)

    def project(self, new: np.ndarray, old: np.ndarray, rounds: int = 3) -> np.ndarray:
        """Feasible positions: clip to the map, push out of buildings to the nearest face, else keep ``old``."""
        xy = np.clip(np.asarray(new, dtype=float), 0.0, self.size)
        for _ in range(rounds):
            inside = self.inside_box(xy)
            rows = np.flatnonzero(inside.any(axis=1))
            if len(rows) == 0:
                return xy
            j = inside[rows].argmax(axis=1)
            b = self.boxes[j]
            p = xy[rows]
            # distances to the four faces: left, right, bottom, top
            gaps = np.column_stack([p[:, 0] - b[:, 0], b[:, 2] - p[:, 0], p[:, 1] - b[:, 1], b[:, 3] - p[:, 1]])
            face = gaps.argmin(axis=1)
            q = p.copy()
            q[face == 0, 0] = b[face == 0, 0]
            q[face == 1, 0] = b[face == 1, 2]
            q[face == 2, 1] = b[face == 2, 1]
            q[face == 3, 1] = b[face == 3, 3]
            xy[rows] = np.clip(q, 0.0, self.size)
        bad = ~self.feasible(xy)
        xy[bad] = np.asarray(old, dtype=float)[bad]
        return xy

    def grid(self, step: float, offset=(0.0, 0.0), lower=None, upper=None) -> np.ndarray:
        """Feasible points offset + step * (i, j) inside [lower, upper] (default: the map), borders included."""
        lo = np.zeros(2) if lower is None else np.maximum(np.asarray(lower, dtype=float), 0.0)
        hi = self.size if upper is None else np.minimum(np.asarray(upper, dtype=float), self.size)
        off = np.asarray(offset, dtype=float)
        axes = []
        for a in range(2):
            i0 = math.ceil((lo[a] - off[a]) / step - 1e-9)
            i1 = math.floor((hi[a] - off[a]) / step + 1e-9)
            axes.append(off[a] + step * np.arange(i0, i1 + 1))
        gx, gy = np.meshgrid(*axes, indexing="ij")
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        return pts[self.feasible(pts)]


class NodeObjective:
    """L*(c) of eq. 18 for one node, vectorised over candidates; everything candidate-free is cached."""

    def __init__(self, points_xy, count, mean, ss, table: GainTable, sigma_los: float, sigma_nlos: float,
                 los_index, altitude: float, node_height: float):
        keep = np.asarray(count) > 0
        self.points_xy = np.ascontiguousarray(np.asarray(points_xy, dtype=float)[keep])
        self.uav_xyz = np.column_stack([self.points_xy, np.full(len(self.points_xy), float(altitude))])
        self.count = np.asarray(count, dtype=float)[keep]
        self.mean = np.asarray(mean, dtype=float)[keep]
        ss = np.asarray(ss, dtype=float)[keep]
        self.table = table
        self.inv_var = (1.0 / sigma_nlos**2, 1.0 / sigma_los**2)
        log_ratio = math.log(sigma_los**2 / sigma_nlos**2)
        # candidate-free parts of the per-point cost, per class
        self.base_los = self.count * log_ratio + ss / sigma_los**2
        self.base_nlos = ss / sigma_nlos**2
        self.los_index = los_index
        self.node_height = float(node_height)
        self.evaluations = 0

    @property
    def n_measurements(self) -> int:
        return int(self.count.sum())

    def candidates_xyz(self, cands) -> np.ndarray:
        c = np.atleast_2d(np.asarray(cands, dtype=float))
        return np.column_stack([c, np.full(len(c), self.node_height)])

    def los(self, cands) -> np.ndarray:
        """(C, U) LoS flag of each measurement point for each candidate node position (3D map)."""
        c = self.candidates_xyz(cands)
        return self.los_index.los(c[:, None, :], self.uav_xyz[None, :, :])

    def values(self, cands, los: np.ndarray | None = None, cap: float | None = None) -> np.ndarray:
        """L*(c) for (C, 2) candidates; ``los`` (C, U) if already known.

        ``cap``: robust variant for ranking only, each point's misfit term n (mean - psi)^2 / sigma^2
        truncated at n * cap (a misclassified measurement then costs at most ``cap`` instead of hundreds).
        """
        c = np.atleast_2d(np.asarray(cands, dtype=float))
        if los is None:
            los = self.los(c)
        ground = np.hypot(c[:, None, 0] - self.points_xy[None, :, 0], c[:, None, 1] - self.points_xy[None, :, 1])
        psi_n, psi_l = self.table.both(ground)
        mis_l = self.count * self.inv_var[1] * (self.mean - psi_l) ** 2
        mis_n = self.count * self.inv_var[0] * (self.mean - psi_n) ** 2
        if cap is not None:
            mis_l, mis_n = np.minimum(mis_l, self.count * cap), np.minimum(mis_n, self.count * cap)
        self.evaluations += len(c)
        return np.where(los, self.base_los + mis_l, self.base_nlos + mis_n).sum(axis=1)

    __call__ = values


def _pick_starts(cands: np.ndarray, vals: np.ndarray, n: int, separation: float) -> np.ndarray:
    """Up to n best candidates, each at least ``separation`` from the ones already picked."""
    order = np.argsort(vals, kind="stable")
    chosen: list[int] = []
    for i in order:
        if not np.isfinite(vals[i]):
            break
        if all(np.hypot(*(cands[i] - cands[j])) >= separation for j in chosen):
            chosen.append(int(i))
            if len(chosen) == n:
                break
    return cands[chosen]


def localize_nodes(log, scenario, channel: LearnedChannel, config: LocalizeConfig = LocalizeConfig(),
                   seed: int = 0, nodes=None) -> list[NodeEstimate]:
    """Estimate the position of every unknown node (or of ``nodes``) from its measurements in ``log``."""
    nodes = np.flatnonzero(~scenario.known) if nodes is None else np.asarray(nodes, dtype=np.int64).reshape(-1)
    if len(nodes) == 0:
        return []
    points, count, mean, ss = log.point_statistics(nodes)
    missing = [int(k) for k, c in zip(nodes, count.sum(axis=0)) if c == 0]
    if missing:
        raise LearningError(f"node {missing[0]} has no measurement: it cannot be localized (fly over the map first)")
    altitude, hn = float(scenario.uav.altitude), float(scenario.node_height)
    fmap = FeasibleMap(scenario.uav_city, hn)
    lx, ly = scenario.city.size
    table = channel.table(altitude - hn, math.hypot(lx, ly) + 1.0, config.table_step)
    rng_grid = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5CA7]))
    grid = fmap.grid(config.grid_step, offset=config.grid_step * rng_grid.random(2))
    if len(grid) == 0:
        raise LearningError("no feasible node position on the map (every grid point is inside a building)")
    # LoS from every coarse grid point to every measurement point: shared by all nodes.
    uav = np.column_stack([points, np.full(len(points), altitude)])
    grid_los = scenario.uav_los_index.los(np.column_stack([grid, np.full(len(grid), hn)])[:, None, :], uav[None, :, :])
    lo, hi = np.zeros(2), np.array([lx, ly], dtype=float)
    out = []
    for col, k in enumerate(nodes):
        t0 = time.perf_counter()
        have = count[:, col] > 0
        obj = NodeObjective(points, count[:, col], mean[:, col], ss[:, col], table, channel.sigma_los,
                            channel.sigma_nlos, scenario.uav_los_index, altitude, hn)
        scan = obj.values(grid, grid_los[:, have], cap=config.scan_cap)
        starts = _pick_starts(grid, scan, config.n_starts, config.start_separation)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(k)]))
        best_x, best_f = starts[0], float(obj.values(starts[:1])[0])
        n = config.pso.n_particles
        for s in starts:
            # zoom: local scans ever finer around the best point so far (each grid is anchored at that
            # point, so it contains it), then a swarm seeded at the result
            half = config.grid_step
            for step in config.zoom:
                local = fmap.grid(step, offset=s, lower=s - half, upper=s + half)
                lv = obj.values(local)
                s, half = local[int(np.argmin(lv))], step
                if lv.min() < best_f:
                    best_x, best_f = s, float(lv.min())
            init = s + config.seed_spread * rng.standard_normal((n, 2))
            init[0] = s
            init = fmap.project(np.clip(init, lo, hi), np.repeat(s[None], n, axis=0))
            res = pso(obj, lo, hi, rng, config.pso, init=init, constraint=fmap.project)
            if res.f < best_f:
                best_x, best_f = res.x, res.f
        out.append(NodeEstimate(int(k), np.asarray(best_x, dtype=float).copy(), float(best_f), obj.n_measurements,
                                seconds=time.perf_counter() - t0))
    return out
