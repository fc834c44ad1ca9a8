"""Particle swarm optimisation (Kennedy & Eberhart), vectorised over particles and seeded.

Global-best topology with the constriction-equivalent parameters of Clerc & Kennedy (inertia 0.7298,
cognitive = social = 1.49618) by default. Positions stay inside the box bounds (clipped, the offending
velocity component zeroed), and an optional constraint hook maps each proposed position to a feasible
one (it receives the proposals and the particles' previous, feasible positions; see
``localize.FeasibleMap``). The objective takes an (n, D) array and returns n values; infeasible
candidates may return +inf. ``pyswarms`` is not used: it is unmaintained and cannot be seeded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

Objective = Callable[[np.ndarray], np.ndarray]
Constraint = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PSOConfig:
    n_particles: int = 40
    iterations: int = 60
    inertia: float = 0.7298
    cognitive: float = 1.49618
    social: float = 1.49618
    max_velocity: float = 0.2  # fraction of the box width per iteration
    patience: int | None = None  # stop when the best value has not improved for this many iterations
    tol: float = 0.0  # improvement smaller than this does not count for ``patience``

    def __post_init__(self):
        if self.n_particles < 1 or self.iterations < 0:
            raise ValueError("PSO needs n_particles >= 1 and iterations >= 0")
        if not (self.max_velocity > 0 and self.inertia >= 0 and self.cognitive >= 0 and self.social >= 0):
            raise ValueError("PSO coefficients must be >= 0 and max_velocity > 0")


@dataclass
class PSOResult:
    x: np.ndarray  # (D,) best position found
    f: float  # its objective value
    iterations: int
    evaluations: int
    history: list[float] = field(default_factory=list)  # best value after each iteration (index 0: init)


def pso(objective: Objective, lower, upper, rng: np.random.Generator, config: PSOConfig = PSOConfig(),
        init: np.ndarray | None = None, constraint: Constraint | None = None) -> PSOResult:
    """Minimise ``objective`` over the box [lower, upper].

    ``init``: optional (m, D) starting positions; the swarm takes the first ``n_particles`` of them and
    fills the rest uniformly in the box. Starting velocities are uniform in +-max_velocity.
    """
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    if lo.shape != hi.shape or lo.ndim != 1 or not np.all(hi >= lo):
        raise ValueError("bounds must be two 1D arrays with upper >= lower")
    D, n = len(lo), config.n_particles
    width = hi - lo
    x = lo + width * rng.random((n, D))
    if init is not None:
        init = np.asarray(init, dtype=float).reshape(-1, D)[:n]
        x[: len(init)] = np.clip(init, lo, hi)
    if constraint is not None:
        x = constraint(x, x)
    vmax = config.max_velocity * width
    v = vmax * (2.0 * rng.random((n, D)) - 1.0)
    f = np.asarray(objective(x), dtype=float).reshape(n)
    f = np.where(np.isnan(f), np.inf, f)
    pbest, pbest_f = x.copy(), f.copy()
    g = int(np.argmin(pbest_f))
    gbest, gbest_f = pbest[g].copy(), float(pbest_f[g])
    history, evals, stall, it = [gbest_f], n, 0, 0
    for it in range(1, config.iterations + 1):
        r1, r2 = rng.random((n, D)), rng.random((n, D))
        v = config.inertia * v + config.cognitive * r1 * (pbest - x) + config.social * r2 * (gbest - x)
        v = np.clip(v, -vmax, vmax)
        new = x + v
        out = (new < lo) | (new > hi)
        new = np.clip(new, lo, hi)
        v = np.where(out, 0.0, v)
        if constraint is not None:
            new = constraint(new, x)
        x = new
        f = np.asarray(objective(x), dtype=float).reshape(n)
        f = np.where(np.isnan(f), np.inf, f)
        evals += n
        better = f < pbest_f
        pbest[better], pbest_f[better] = x[better], f[better]
        g = int(np.argmin(pbest_f))
        improved = gbest_f - pbest_f[g] > config.tol
        if pbest_f[g] < gbest_f:
            gbest, gbest_f = pbest[g].copy(), float(pbest_f[g])
        history.append(gbest_f)
        stall = 0 if improved else stall + 1
        if config.patience is not None and stall >= config.patience:
            break
    return PSOResult(gbest, gbest_f, it, evals, history)
