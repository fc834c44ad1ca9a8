"""Localization of the unknown nodes (paper eq. 18-19) by a map-aware PSO over the learned channel.

For one unknown node and a candidate position c, every measurement of that node is classified LoS or
NLoS by the 3D map *for that candidate* (exact ``LosIndex`` geometry from c to the UAV sample point), and

    L*(c) = log(sigma_LoS^2 / sigma_NLoS^2) |M_LoS(c)| + sum_z sum_{n in M_z(c)} (g_n - psi*(d_n, phi_n, z))^2 / sigma_z^2

(eq. 18). Here the log-ratio term does depend on c (the classes move with the candidate), so it stays.
Nodes are localized one by one (the paper's single-node decomposition; the channel is shared).

What makes it fast and robust (measurements: docs/design.md#localization-search):

* Measurements are reduced to unique UAV points with count, mean and scatter per point (a sum of
  squares over the rows at a point is ss + n (mean - psi)^2), so a candidate costs one LoS test and one
  table look-up per unique point, whatever the number of flights over it.
* The network is never called inside the search: ``LearnedChannel.table`` tabulates psi* per class on a
  0.05 m ground-distance grid (UAV altitude and node height are fixed, so d and phi follow from the
  ground distance), interpolated linearly.
* The objective (``objective.NodeObjective``) is one numba kernel over a chunk of candidates: table
  look-up, both classes' corrections and the per-point costs without (C, U) temporaries (markedly faster
  than the same objective in numpy).
* The landscape is a patchwork: each measurement's class flips along the shadow edges of buildings, a
  misclassified short link costs hundreds, and the cell of the true position is often under a square
  metre. A PSO started uniformly over the map, and even one seeded at the best point of a coarse scan,
  regularly ends a few metres off in a neighbouring cell (or in a far basin). Hence:
  1. coarse global scan: every point of a ``grid_step`` grid (offset drawn from the seed, so the truth
     is not on it by construction) outside the buildings is scored; its LoS matrix to the measurement
     points is computed once and shared by all unknown nodes (and, in the agents' loop, kept across
     flights: ``GridLos``). For this ranking only, the objective is made robust to the links a point a
     few metres from the truth misclassifies: each measurement's misfit is truncated at ``scan_cap``
     sigma^2, and it may be taken under the other class at a price of ``scan_flip`` sigma^2 (for the
     worst nodes this brings the true basin among the starts, and it lowers the suite's tail error);
  2. the ``n_starts`` best *local minima* of the scan (one per basin: the best few points of one wide
     basin are no alternatives) are each refined by a zoom: local scans of ever finer grids (``zoom``
     steps, each over +- the previous step), the first ``robust_zoom`` scored like the scan, the rest with
     the exact objective; in the agents' loop a node's previous estimate is one more start;
  3. one PSO swarm is seeded at the best zoomed start (the start itself plus particles spread around it)
     and run on the exact objective; the best point seen is the estimate.
* Candidates stay feasible (inside the map, outside every building): ``FeasibleMap`` clips to the map and
  pushes a candidate that lands inside a building to the nearest face; if that lands in another building,
  the particle keeps its previous (feasible) position.

Channel uncertainty (the joint learner, ``joint``): when a class's curve is known only roughly (an anchor
that never sees the UAV in LoS, a narrow range of distances), ``NodeObjective`` integrates an affine
log-distance correction of each class out of the likelihood, in closed form per candidate
(``priors``): with the candidate's class sums S = sum n/sigma^2 [1, x; x, x^2], t = sum n/sigma^2 r [1, x]
(r the residual of the learned curve) and the correction's prior precision P,

    -2 log p(g | c) = L*(c) - t' (S + P)^-1 t + log det(S + P) - log det P      (per class)

so a candidate is judged with the best correction it can have, minus an Occam charge for needing it.
With ``correction=None`` and ``link_prior=None`` (the map taken as a fact) it is eq. 18 exactly.

Uncertainty: each node's posterior over its position is kept as weighted cells (``posterior``: an even
sampling of every cell that may hold mass, weighted by exp(-(L - L_min) / 2T) with T >= 1 the reduced
chi-square of the fit at the estimate, so a channel that fits worse than its sigmas say widens the
posterior instead of making it overconfident). ``uncertainty_m`` is the posterior's RMS distance from the
estimate, ``radius90_m`` the radius around it that holds 90 % of the mass; posterior sampling draws from
the cells. Each link's LoS/NLoS class is latent (``link_prior``): the map's class is its prior, so a wrong
map or a shadow edge costs a bounded price.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import LearningError
from .channel_net import LearnedChannel
from .gain_table import GainTable
from .objective import NodeObjective
from .posterior import NodePosterior, grid_posterior, posterior_weights  # noqa: F401 (posterior_weights re-exported)
from .priors import CorrectionPrior
from .pso import PSOConfig, pso


@dataclass(frozen=True)
class LocalizeConfig:
    grid_step: float = 10.0  # spacing of the coarse global scan (m); its offset is drawn from the seed
    n_starts: int = 4  # best coarse local minima, each zoomed; a swarm refines the best of them
    start_separation: float = 15.0  # minimum distance between two starts (m); starts are distinct local minima
    zoom: tuple[float, ...] = (2.0, 0.5, 0.125)  # local scans around each start, each over +- the previous step
    seed_spread: float = 0.5  # s.d. of the particles around their (zoomed) start (m)
    scan_cap: float | None = 9.0  # robust truncation (sigma^2 units) of the coarse scan's misfit; None: exact
    scan_flip: float | None = 2.0  # the scan may take the other class at this price (sigma^2 units); None: never
    robust_zoom: int = 1  # the first zoom levels scored like the scan (the rest, and the swarm, exactly)
    link_prior: float | None = 0.01  # P(the 3D map's LoS/NLoS class of a link is wrong); None: the map is a fact
    model_error_radius_m: float = 50.0  # posteriors tempered by the labelled residuals' correlation within this; 0: off
    pso: PSOConfig = field(default_factory=lambda: PSOConfig(n_particles=12, iterations=20, patience=8, tol=1e-9))
    table_step: float = 0.05  # ground-distance step of the tabulated channel (m)
    posterior_step: float = 2.0  # step of the posterior grid over every refined scan cell (m)
    posterior_fine_step: float = 0.5  # step of the finest posterior grid, around the estimate and each basin (m)
    posterior_fine_half: float = 4.0  # half-width of that finest grid (m)
    posterior_cut: float = 30.0  # scan cells within 2 T x this of the scan's best are refined on the posterior grid
    posterior_cells: int = 150  # at most this many scan cells refined (the best), with their neighbours
    chunk: int = 512  # candidates evaluated at once (bounds memory: chunk x measurement points)

    def __post_init__(self):
        if not (self.grid_step > 0 and all(z > 0 for z in self.zoom) and self.table_step > 0 and self.n_starts >= 1
                and self.start_separation >= 0 and self.seed_spread >= 0 and self.posterior_step > 0
                and self.chunk >= 1):
            raise ValueError("grid_step, zoom, table_step and posterior_step must be > 0, n_starts and chunk "
                             ">= 1, distances >= 0")
        if not (0 < self.posterior_fine_step <= self.posterior_step <= self.grid_step):
            raise ValueError("posterior_fine_step, posterior_step and grid_step must satisfy "
                             f"0 < posterior_fine_step <= posterior_step <= grid_step (got {self.posterior_fine_step}, "
                             f"{self.posterior_step}, {self.grid_step})")
        if self.link_prior is not None and not 0.0 < self.link_prior < 0.5:
            raise ValueError(f"link_prior must be in (0, 0.5), or None for a map taken as a fact (got {self.link_prior})")
        if not self.model_error_radius_m >= 0:
            raise ValueError(f"model_error_radius_m must be >= 0 (got {self.model_error_radius_m})")
        if not (self.posterior_fine_half >= 0 and self.posterior_cut > 0 and self.posterior_cells >= 0):
            raise ValueError("posterior_fine_half must be >= 0, posterior_cut > 0 and posterior_cells >= 0")


@dataclass
class NodeEstimate:
    node: int  # index of the node in the scenario
    position: np.ndarray  # (2,)
    objective: float  # L* at the estimate
    measurements: int  # measurements of this node used
    error_m: float | None = None  # distance to the true position, when known (evaluation only)
    seconds: float = 0.0
    uncertainty_m: float | None = None  # posterior RMS distance from the estimate
    posterior: "NodePosterior | None" = None
    tempering: float = 1.0  # T of the posterior (reduced chi-square of the fit at the estimate, >= 1)
    radius90_m: float | None = None  # radius around the estimate holding the node with 90 % posterior probability

    def to_json(self) -> dict:
        out = {"node": int(self.node), "position": [float(v) for v in self.position],
               "objective": float(self.objective), "measurements": int(self.measurements)}
        if self.uncertainty_m is not None:
            out["uncertainty_m"] = float(self.uncertainty_m)
        if self.radius90_m is not None:
            out["radius90_m"] = float(self.radius90_m)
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


def local_minima(grid: np.ndarray, vals: np.ndarray, step: float) -> np.ndarray:
    """Which points of a regular grid (missing points allowed) are no worse than any of their 8 neighbours."""
    ij = np.rint((grid - grid.min(axis=0)) / step).astype(int)
    nx, ny = ij.max(axis=0) + 1
    dense = np.full((nx + 2, ny + 2), np.inf)
    dense[ij[:, 0] + 1, ij[:, 1] + 1] = np.where(np.isfinite(vals), vals, np.inf)
    core = dense[1:-1, 1:-1]
    ok = np.isfinite(core)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                ok &= core <= dense[1 + di : nx + 1 + di, 1 + dj : ny + 1 + dj]
    return ok[ij[:, 0], ij[:, 1]]


def _pick_starts(cands: np.ndarray, vals: np.ndarray, n: int, separation: float,
                 minima: np.ndarray | None = None) -> np.ndarray:
    """Up to n best candidates, each at least ``separation`` from the ones already picked; with ``minima``,
    local minima first (one start per basin: the best few points of one wide basin are no alternatives)."""
    order = np.argsort(vals, kind="stable")
    if minima is not None:
        order = np.concatenate([order[minima[order]], order[~minima[order]]])
    chosen: list[int] = []
    for i in order:
        if not np.isfinite(vals[i]):
            break
        if all(np.hypot(*(cands[i] - cands[j])) >= separation for j in chosen):
            chosen.append(int(i))
            if len(chosen) == n:
                break
    return cands[chosen]


class GridLos:
    """LoS from the coarse scan grid to UAV points, kept across calls: a log that grows by one flight only
    costs the LoS of that flight's new points (a replanned flight over known points costs nothing)."""

    def __init__(self, scenario, grid: np.ndarray):
        self.scenario, self.grid = scenario, grid
        self.grid_xyz = np.column_stack([grid, np.full(len(grid), float(scenario.node_height))])
        self.index: dict[tuple[float, float], int] = {}
        self.los = np.zeros((len(grid), 0), dtype=bool)

    def columns(self, points: np.ndarray) -> np.ndarray:
        """(G, U) LoS of every grid point to each of ``points`` (U, 2)."""
        keys = [(float(x), float(y)) for x, y in points]
        fresh = list(dict.fromkeys(k for k in keys if k not in self.index))
        if fresh:
            xyz = np.column_stack([np.asarray(fresh), np.full(len(fresh), float(self.scenario.uav.altitude))])
            add = self.scenario.uav_los_index.los(self.grid_xyz[:, None, :], xyz[None, :, :])
            for k in fresh:
                self.index[k] = len(self.index)
            self.los = np.concatenate([self.los, add], axis=1)
        return self.los[:, [self.index[k] for k in keys]]


class Localizer:
    """Localizes unknown nodes from one log. What does not depend on the channel (per-point statistics, the
    coarse scan grid and its LoS to every measurement point) is computed once and shared by every node
    and by every round of the joint learner (and, through ``grid_los``, by later logs of the same run)."""

    def __init__(self, log, scenario, config: LocalizeConfig = LocalizeConfig(), seed: int = 0, nodes=None,
                 grid_los: GridLos | None = None):
        nodes = np.flatnonzero(~scenario.known) if nodes is None else np.asarray(nodes, dtype=np.int64).reshape(-1)
        self.nodes, self.config, self.seed, self.scenario = nodes, config, int(seed), scenario
        self.altitude, self.node_height = float(scenario.uav.altitude), float(scenario.node_height)
        self.fmap = FeasibleMap(scenario.uav_city, self.node_height)
        if len(nodes) == 0:
            return
        self.points, self.count, self.mean, self.ss = log.point_statistics(nodes)
        missing = [int(k) for k, c in zip(nodes, self.count.sum(axis=0)) if c == 0]
        if missing:
            raise LearningError(f"node {missing[0]} has no measurement: it cannot be localized (fly over the map first)")
        if grid_los is None:
            grid_los = GridLos(scenario, scan_grid(scenario, config, self.seed))
        self.grid = grid_los.grid
        self.grid_los = grid_los.columns(self.points)  # (G, U)

    def run(self, channel: LearnedChannel, correction: CorrectionPrior | None = None,
            previous: dict | None = None, model_tempering: float | None = None) -> list[NodeEstimate]:
        """Every node's estimate; ``previous``: node -> an earlier (confident) estimate of it, searched from
        as well as the scan's starts; ``model_tempering``: the likelihood's overcount from correlated model
        error found in the labelled data (``residual.residual_correlation``); each posterior is tempered by
        it or by its own node's overcount at the estimate, whichever is larger (None: neither)."""
        if len(self.nodes) == 0:
            return []
        lx, ly = self.scenario.city.size
        table = channel.table(self.altitude - self.node_height, math.hypot(lx, ly) + 1.0, self.config.table_step)
        previous = previous or {}
        return [self._one(col, int(k), table, channel, correction, previous.get(int(k)), model_tempering)
                for col, k in enumerate(self.nodes)]

    def _one(self, col: int, k: int, table: GainTable, channel: LearnedChannel, correction,
             previous: np.ndarray | None = None, model_tempering: float | None = None) -> NodeEstimate:
        config, fmap = self.config, self.fmap
        t0 = time.perf_counter()
        have = self.count[:, col] > 0
        obj = NodeObjective(self.points, self.count[:, col], self.mean[:, col], self.ss[:, col], table,
                            channel.sigma_los, channel.sigma_nlos, self.scenario.uav_los_index, self.altitude,
                            self.node_height, correction, config.chunk, config.link_prior)
        scan = obj.values(self.grid, self.grid_los[:, have], cap=config.scan_cap, flip=config.scan_flip)
        minima = local_minima(self.grid, scan, config.grid_step)
        starts = _pick_starts(self.grid, scan, config.n_starts, config.start_separation, minima)
        if previous is not None:  # an extra start: the basin it found before, whatever the scan ranks first
            starts = np.vstack([np.asarray(previous, dtype=float)[None], starts])
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, k]))
        n = config.pso.n_particles
        lo, hi = np.zeros(2), np.asarray(self.scenario.city.size, dtype=float)
        # zoom: local scans ever finer around each start (each grid is anchored at the best point so far,
        # so it contains it); then one swarm, seeded at the best zoomed start, refines it
        basins = []  # (zoomed point, exact value) per start
        for s in starts:
            half = config.grid_step
            for level, step in enumerate(config.zoom):
                local = fmap.grid(step, offset=s, lower=s - half, upper=s + half)
                robust = level < config.robust_zoom
                lv = obj.values(local, cap=config.scan_cap if robust else None, flip=config.scan_flip if robust else None)
                s, half = local[int(np.argmin(lv))], step
            basins.append((s, float(obj.values(s[None])[0])))
        basins.sort(key=lambda b: b[1])
        s, best_f = basins[0]
        init = s + config.seed_spread * rng.standard_normal((n, 2))
        init[0] = s
        init = fmap.project(np.clip(init, lo, hi), np.repeat(s[None], n, axis=0))
        res = pso(obj, lo, hi, rng, config.pso, init=init, constraint=fmap.project)
        best_x, best_f = (res.x, res.f) if res.f < best_f else (s, best_f)
        best_x = np.asarray(best_x, dtype=float).copy()
        # the fit's excess scatter, times the overcount of correlated model error: the labelled nodes' (given)
        # or this node's own at its estimate, whichever is larger
        tempering = max(1.0, obj.fit_chi2(best_x))
        if model_tempering is not None:
            tempering *= max(1.0, model_tempering, obj.overcount(best_x, config.model_error_radius_m))
        # other basins enter the posterior where their weight is not negligible
        others = [b for b, f in basins[1:] if (f - best_f) / (2.0 * tempering) < 30.0]
        posterior = grid_posterior(obj, scan, self.grid, [best_x] + others, tempering, config, fmap)
        return NodeEstimate(k, best_x, float(best_f), obj.n_measurements, seconds=time.perf_counter() - t0,
                            uncertainty_m=posterior.rms_distance(best_x), posterior=posterior, tempering=tempering,
                            radius90_m=posterior.radius(best_x, 0.9))


def scan_grid(scenario, config: LocalizeConfig, seed: int) -> np.ndarray:
    """The coarse scan's feasible points; its offset is drawn from the seed (the truth is not on it by construction)."""
    from ..limits import MAX_CELLS

    lx, ly = scenario.uav_city.size
    points = (math.floor(lx / config.grid_step) + 1) * (math.floor(ly / config.grid_step) + 1)
    if points > MAX_CELLS:  # refused before the grid is allocated
        raise LearningError(f"learning.grid_step: {config.grid_step:g} m over the {lx:g} x {ly:g} m map gives "
                            f"{points:,} scan points (at most {MAX_CELLS:,})")
    fmap = FeasibleMap(scenario.uav_city, scenario.node_height)
    rng_grid = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5CA7]))
    grid = fmap.grid(config.grid_step, offset=config.grid_step * rng_grid.random(2))
    if len(grid) == 0:
        raise LearningError("no feasible node position on the map (every grid point is inside a building)")
    return grid


def localize_nodes(log, scenario, channel: LearnedChannel, config: LocalizeConfig = LocalizeConfig(),
                   seed: int = 0, nodes=None, correction: CorrectionPrior | None = None) -> list[NodeEstimate]:
    """Estimate the position of every unknown node (or of ``nodes``) from its measurements in ``log``."""
    return Localizer(log, scenario, config, seed, nodes).run(channel, correction)
