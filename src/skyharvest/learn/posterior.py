"""A node's position posterior: weighted cells over the map, and how the localizer samples them.

The localization landscape is a patchwork (each link's LoS class flips along the shadow edges of
buildings), so the optimised estimate cannot stand for its neighbourhood: ``grid_posterior`` samples the
candidate positions evenly, on grids that get finer where the mass is, and weighs each point by
exp(-(L - L_min) / 2T) times its cell's area (T >= 1 the tempering, ``localize.Localizer``).
``NodePosterior`` keeps the result: its RMS distance, 90 % radius, draws for sampled worlds and its
checkpoint state. The search itself (scan, zoom, PSO) is ``localize``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .objective import NodeObjective


@dataclass
class NodePosterior:
    """A node's position posterior as weighted points, each standing for a square cell of half-side ``half``."""

    points: np.ndarray  # (M, 2)
    weights: np.ndarray  # (M,), sum 1
    half: np.ndarray  # (M,)

    def sample(self, rng: np.random.Generator, fmap, n: int = 1) -> np.ndarray:
        """n positions: a point drawn by weight, spread uniformly over its cell, kept feasible by ``fmap``
        (a ``localize.FeasibleMap``)."""
        i = rng.choice(len(self.weights), size=n, p=self.weights)
        base = self.points[i]
        cand = base + self.half[i, None] * rng.uniform(-1.0, 1.0, (n, 2))
        return fmap.project(cand, base)

    def rms_distance(self, center) -> float:
        d2 = ((self.points - np.asarray(center, dtype=float)) ** 2).sum(axis=1) + 2.0 * self.half**2 / 3.0
        return float(np.sqrt((self.weights * d2).sum()))

    def radius(self, center, probability: float = 0.9, split: int = 4) -> float:
        """The smallest r with posterior mass >= ``probability`` within r of ``center``: each point's cell is
        split into split x split equal parts, each at its own distance (a cell straddling the circle counts
        in part)."""
        if not 0.0 < probability < 1.0:
            raise ValueError(f"probability must be in (0, 1) (got {probability})")
        u = (np.arange(split) + 0.5) / split * 2.0 - 1.0  # sub-cell centres in [-1, 1]
        ox, oy = np.meshgrid(u, u, indexing="ij")
        sub = self.points[:, None, :] + self.half[:, None, None] * np.stack([ox.ravel(), oy.ravel()], axis=1)[None]
        d = np.hypot(*(sub - np.asarray(center, dtype=float)).transpose(2, 0, 1)).ravel()
        w = np.repeat(self.weights / split**2, split**2)
        order = np.argsort(d, kind="stable")
        mass = np.cumsum(w[order])
        return float(d[order][min(int(np.searchsorted(mass, probability * mass[-1])), len(d) - 1)])

    def state_dict(self) -> dict:
        return {"points": self.points.copy(), "weights": self.weights.copy(), "half": self.half.copy()}

    @classmethod
    def from_state_dict(cls, d: dict) -> "NodePosterior":
        return cls(*(np.asarray(d[k], dtype=float) for k in ("points", "weights", "half")))


def posterior_weights(values: np.ndarray, tempering: float) -> np.ndarray:
    """exp(-(L - L_min) / 2T), normalised; non-finite values get weight 0."""
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    w = np.zeros(len(v))
    if ok.any():
        w[ok] = np.exp(-(v[ok] - v[ok].min()) / (2.0 * tempering))
        w /= w.sum()
    return w


def grid_posterior(obj: NodeObjective, scan: np.ndarray, grid: np.ndarray, basins: list, tempering: float,
                   cfg, fmap) -> NodePosterior:
    """The node's posterior as weighted cells, sampled without favouring the estimate.

    ``obj``: the node's objective; ``scan``: its robust values on the coarse scan ``grid``; ``basins``: the
    estimate first, then the other refined basins; ``cfg``: the ``localize.LocalizeConfig``; ``fmap``: the
    ``localize.FeasibleMap`` the candidates must stay in.

    The landscape is a patchwork (classes flip along shadow edges), so a cell's mass must come from an
    even sampling of it: a point the search optimised (the estimate) stands for its own neighbourhood
    no better than any other sample. Three resolutions:

    * the finest grids, exact objective: a quarter of ``posterior_fine_step`` over +-1 m around the
      estimate, and ``posterior_fine_step`` over +- ``posterior_fine_half`` around it and every other
      refined basin;
    * the posterior grid (``posterior_step``) over every scan cell that may hold mass: the
      ``posterior_cells`` best cells whose robust scan value is within 2 T ``posterior_cut`` of the
      scan's best, their 8 neighbours and the cells around each basin, exact objective;
    * the coarse scan point (robust objective, which never exceeds the exact one) for every other cell.

    Each point weighs exp(-(L - L_min) / 2T) times its cell's area.
    """
    g, step, fine = cfg.grid_step, cfg.posterior_step, cfg.posterior_fine_step
    centers = [np.asarray(basins[0], dtype=float)]
    for b in basins[1:]:
        if all(math.dist(b, c) > g for c in centers):
            centers.append(np.asarray(b, dtype=float))
    # scan cells to refine: the promising ones, their neighbours, and those around every basin
    ok = np.isfinite(scan)
    refine = np.zeros(len(grid), dtype=bool)
    if ok.any():
        near = np.flatnonzero(ok & (scan - scan[ok].min() <= 2.0 * tempering * cfg.posterior_cut))
        refine[near[np.argsort(scan[near], kind="stable")][: cfg.posterior_cells]] = True
    ij = np.rint((grid - grid[0]) / g).astype(np.int64)
    index = {(int(a), int(b)): n for n, (a, b) in enumerate(ij)}
    for n in np.flatnonzero(refine):
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                m = index.get((int(ij[n, 0]) + di, int(ij[n, 1]) + dj))
                if m is not None:
                    refine[m] = True
    for c in centers:
        refine |= np.max(np.abs(grid - c), axis=1) <= g
    # the fine squares, finest first: +-1 m at a quarter of the fine step around the estimate (a posterior
    # that data sharpen below the fine step), then +-posterior_fine_half around every basin; each skips
    # what a square before it covers
    squares = [(centers[0], 1.0, fine / 4)] + [(c, cfg.posterior_fine_half, fine) for c in centers]
    fine_pts, fine_half, covered = [], [], []
    for c, h, st in squares:
        k = np.arange(-round(h / st), round(h / st) + 1)
        sq = c + st * np.stack(np.meshgrid(k, k, indexing="ij"), axis=-1).reshape(-1, 2)
        for c0, r0 in covered:
            sq = sq[np.max(np.abs(sq - c0), axis=1) > r0]
        covered.append((c, h + st / 2))
        fine_pts.append(sq)
        fine_half.append(np.full(len(sq), st / 2))
    fine_pts, fine_half = np.vstack(fine_pts), np.concatenate(fine_half)
    # the posterior grid over the refined cells, outside the finest squares
    m = max(1, int(round(g / step)))
    sub_half = g / (2 * m)
    offs = (np.arange(m) + 0.5) * (g / m) - g / 2
    sub = np.stack(np.meshgrid(offs, offs, indexing="ij"), axis=-1).reshape(-1, 2)
    mid = (grid[refine][:, None, :] + sub[None]).reshape(-1, 2)
    for c0, r0 in covered:
        mid = mid[np.max(np.abs(mid - c0), axis=1) > r0]
    exact = np.vstack([fine_pts, mid])
    kept = fmap.feasible(exact) if len(exact) else np.zeros(0, dtype=bool)
    exact = exact[kept]
    half_exact = np.concatenate([fine_half, np.full(len(mid), sub_half)])[kept]
    points = np.vstack([grid[~refine], exact])
    values = np.concatenate([scan[~refine], obj.values(exact)])
    half = np.concatenate([np.full(int((~refine).sum()), g / 2), half_exact])
    weights = posterior_weights(values - 2.0 * tempering * np.log((2.0 * half) ** 2), tempering)
    keep = weights > 1e-12 * weights.max()
    return NodePosterior(points[keep], weights[keep] / weights[keep].sum(), half[keep])
