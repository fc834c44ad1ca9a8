"""In-flight learning: a world learned between two steps of a real flight, in milliseconds.

The between-flight learner (``learner.WorldLearner``: channel network + PSO) needs about a second; a real
UAV has a fraction of that between two steps. This learner trades the network for the physical model the
paper's channel is (a log-distance line per LoS class, eq. 4) and the swarm for a grid, so that everything
it keeps is a running sum:

- Channel: per class, Bayesian linear regression of the anchors' measured gains on x = log10 d - 2, with
  the published urban ranges (``priors.ChannelPrior``) as the prior and the shadowing variance estimated
  from the residuals. Before any measurement the prior alone: the very first flight starts from it.
- Nodes: each unknown node's posterior over a grid of candidate positions off the buildings (uniform prior:
  "anywhere a node can be"), LoS of each candidate told by the UAV's map. The measurements enter through
  six sums per (node, candidate, class) -- count, x, x^2, g, g x, g^2 -- so an update costs the grid, not
  the log, and the line's remaining uncertainty (with the prior's model-error floor) is integrated out in
  closed form per candidate.
- Expected data: the step data of every lattice step averaged over the node posteriors and the channel's
  predictive spread: the posterior-expected world the replanner's dynamic programme runs on.

Rows are added one at a time in log order by a compiled kernel, so the sums do not depend on how the log
was cut into chunks: a run resumed from its log (replayed at once) holds the same sums as the unbroken
run that added them step by step. The channel and the posteriors are functions of the sums alone
(``channel_of_sums``, ``log_likelihood_of_sums``): a fleet's per-UAV learners add theirs up and learn one
world (``learn.fleet_learner``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import limits
from ..channel import expected_rate
from ..errors import LearningError
from .localize import FeasibleMap
from .priors import X0, ChannelPrior

N_BINS = 4096  # log-distance bins of the rate table (about 0.3 mdecade each on a 1 km map: < 0.01 dB)
SIGMA_PRIOR_DB, SIGMA_PRIOR_DOF = 3.0, 2.0  # the shadowing prior: a scaled inverse chi-square
CHUNK_ROWS = 512  # log rows tabulated at a time (candidates x points of a chunk in memory)
MIN_POOL = 20  # measurements of a class before its spread is the prior of a class with fewer


@dataclass(frozen=True)
class InFlightConfig:
    grid_m: float = 10.0  # candidate grid step (coarsened to keep candidates x sample points within limits)
    model_error_db: float = 1.0  # added (in quadrature) to the learned shadowing: what the line cannot say
    tempering: float = 1.0  # the node likelihood is raised to 1 / tempering (> 1: less confident)


def _residual_sd(sums, m0, P0) -> float:
    """Residual spread (dB) of a class's sums about its least-squares line (the prior as a weak anchor)."""
    n, sx, sxx, sg, sgx, sgg = sums
    Sxx, Sxg = np.array([[n, sx], [sx, sxx]]), np.array([sg, sgx])
    m = np.linalg.solve(P0 * 1e-6 + Sxx, P0 @ np.asarray(m0) * 1e-6 + Sxg)
    return math.sqrt(max(sgg - 2 * m @ Sxg + m @ Sxx @ m, 0.0) / max(n - 2, 1.0)) or SIGMA_PRIOR_DB


def check_config(c: InFlightConfig) -> None:
    if not (c.grid_m > 0 and c.model_error_db >= 0 and c.tempering >= 1):
        raise LearningError("in-flight learner: needs grid_m > 0, model_error_db >= 0, tempering >= 1")


def candidate_grid(city, node_height: float, grid_m: float, n_points: int) -> tuple[np.ndarray, float]:
    """Grid points off the buildings and their step: ``grid_m`` coarsened until candidates x ``n_points``
    (the sample points tabulated against every candidate) fit ``limits.MAX_IN_FLIGHT_ENTRIES``."""
    fmap, step = FeasibleMap(city, node_height), float(grid_m)
    while True:
        cand = fmap.grid(step, offset=(step / 2, step / 2))
        if len(cand) * n_points <= limits.MAX_IN_FLIGHT_ENTRIES or step > 1e4:
            break
        step *= 1.25
    if len(cand) == 0:
        raise LearningError("in-flight learner: no candidate node position off the buildings")
    return cand, step


def channel_of_sums(sums: np.ndarray, prior: ChannelPrior) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per class (0 NLoS, 1 LoS) of the anchors' sums (2, 6): line (level, slope) at x, its covariance
    (2, 2), shadowing sigma. A function of the sums alone, so a fleet's pooled sums give the fleet's line."""
    line, cov, sigma = np.zeros((2, 2)), np.zeros((2, 2, 2)), np.zeros(2)
    p = prior
    # the shadowing prior of a class: the other class's residual spread once it has data (a class the
    # anchors never see would otherwise keep a broad prior spread, and every candidate claiming that
    # class would lose against one explaining all data by the well-measured class)
    s0 = [SIGMA_PRIOR_DB, SIGMA_PRIOR_DB]
    for z in (0, 1):
        o = sums[1 - z]
        if o[0] >= MIN_POOL and sums[z][0] < MIN_POOL:
            s0[z] = _residual_sd(o, p.line(bool(1 - z)), p.precision(bool(1 - z)))
    for z in (0, 1):
        n, sx, sxx, sg, sgx, sgg = sums[z]
        m0 = np.asarray(p.line(bool(z)))
        P0 = p.precision(bool(z))
        Sxx, Sxg = np.array([[n, sx], [sx, sxx]]), np.array([sg, sgx])
        s2 = s0[z] ** 2
        for _ in range(3):  # posterior mean given sigma, then sigma given the residuals
            A = P0 + Sxx / s2
            m = np.linalg.solve(A, P0 @ m0 + Sxg / s2)
            rss = max(sgg - 2 * m @ Sxg + m @ Sxx @ m, 0.0)
            s2 = (rss + SIGMA_PRIOR_DOF * s0[z] ** 2) / (n + SIGMA_PRIOR_DOF)
        A = P0 + Sxx / s2
        xbar = sx / n if n > 0 else 0.0
        fl2, fs2 = p.floor_level_db**2, p.floor_slope_db**2
        floor = np.array([[fl2 + fs2 * xbar**2, -fs2 * xbar], [-fs2 * xbar, fs2]])
        line[z], cov[z] = np.linalg.solve(A, P0 @ m0 + Sxg / s2), np.linalg.inv(A) + floor
        sigma[z] = math.sqrt(s2)
    return line, cov, sigma


def log_likelihood_of_sums(stats: np.ndarray, line, cov, sigma, model_error_db: float,
                           tempering: float) -> np.ndarray:
    """(Ku, C) log-likelihood of each unknown node's sums (Ku, C, 2, 6) at each candidate, the line's
    uncertainty integrated out (per class, closed form with 2 x 2 matrices), tempered."""
    ll = np.zeros(stats.shape[:2])
    e2 = model_error_db**2
    for z in (0, 1):
        n, sx, sxx, sg, sgx, sgg = np.moveaxis(stats[:, :, z], -1, 0)
        s2, (a, b), cz = sigma[z] ** 2 + e2, line[z], cov[z]
        rr = sgg - 2 * (a * sg + b * sgx) + a * a * n + 2 * a * b * sx + b * b * sxx
        u0, u1 = sg - a * n - b * sx, sgx - a * sx - b * sxx  # X' r
        ci = np.linalg.inv(cz)
        m00, m01, m11 = ci[0, 0] + n / s2, ci[0, 1] + sx / s2, ci[1, 1] + sxx / s2
        det = m00 * m11 - m01 * m01
        quad = (m11 * u0 * u0 - 2 * m01 * u0 * u1 + m00 * u1 * u1) / det
        logdet = np.log(det * np.linalg.det(cz))
        ll -= 0.5 * (n * math.log(2 * math.pi * s2) + logdet + rr / s2 - quad / s2**2)
    return ll / tempering


def posterior_of_log_likelihood(ll: np.ndarray) -> np.ndarray:
    """(Ku, C) each unknown node's posterior over the candidates (uniform prior)."""
    w = np.exp(ll - ll.max(axis=1, keepdims=True))
    return w / w.sum(axis=1, keepdims=True)


@njit(cache=True)
def _add_rows(stats, cls, x, col, node, gain):
    """stats[node, c, cls[c, col], :] += (1, x, x^2, g, g x, g^2) for every row, in row order."""
    for r in range(col.size):
        j, k, g = col[r], node[r], gain[r]
        if k < 0:
            continue
        for c in range(cls.shape[0]):
            z = cls[c, j]
            xv = x[c, j]
            s = stats[k, c, z]
            s[0] += 1.0
            s[1] += xv
            s[2] += xv * xv
            s[3] += g
            s[4] += g * xv
            s[5] += g * g


class InFlightLearner:
    """Running sums of a measurement log; ``update()`` turns them into the posterior-expected step data."""

    def __init__(self, scenario, points_xy: np.ndarray, point_index: np.ndarray, valid: np.ndarray,
                 prior: ChannelPrior | None = None, config: InFlightConfig | None = None,
                 candidates: np.ndarray | None = None, candidates_step: float | None = None):
        """``candidates`` (C, 2), with their grid step ``candidates_step`` (default ``config.grid_m``): the
        candidate node positions given instead of computed (a fleet's UAVs share one grid, so their sums
        add up); None: this UAV's own grid."""
        self.scenario, self.prior = scenario, prior or ChannelPrior()
        self.config = config or InFlightConfig()
        check_config(self.config)
        self.points_xy, self.point_index, self.valid = points_xy, point_index, valid
        self.height = float(scenario.uav.altitude - scenario.node_height)
        known = np.asarray(scenario.known, dtype=bool)
        self.known, self.n_nodes = known, len(known)
        self.anchors = np.flatnonzero(known)
        self.unknown = np.flatnonzero(~known)
        # node index -> its row in the sums: anchors pool into row 0 of ``anchor_stats`` (one channel)
        self._row = np.full(self.n_nodes, -1, np.int64)
        self._row[self.unknown] = np.arange(len(self.unknown))
        self.cand = self._candidates() if candidates is None else self._given(candidates, candidates_step)
        self._cand_xyz = np.column_stack([self.cand, np.full(len(self.cand), float(scenario.node_height))])
        self._tabulate()
        self._point_key = {self._key(p): i for i, p in enumerate(points_xy)}
        self.reset()

    def reset(self) -> None:
        """Forget every measurement (the geometry stays): the learner of an empty log."""
        self.stats = np.zeros((len(self.unknown), len(self.cand), 2, 6))
        self.anchor_stats = np.zeros((1, 1, 2, 6))
        self.rows = 0  # log rows added so far

    # ---- fixed geometry ------------------------------------------------------------------------
    def _candidates(self) -> np.ndarray:
        """Grid points off the buildings, the step coarsened until candidates x sample points fit the limit."""
        cand, self.grid_m = candidate_grid(self.scenario.uav_city, self.scenario.node_height, self.config.grid_m,
                                           len(self.points_xy))
        return cand

    def _given(self, candidates, step) -> np.ndarray:
        cand = np.asarray(candidates, dtype=float)
        if cand.ndim != 2 or cand.shape[1] != 2 or len(cand) == 0 or not np.isfinite(cand).all():
            raise LearningError(f"in-flight learner: candidates must be finite positions (C >= 1, 2), got shape "
                                f"{cand.shape}")
        if len(cand) * len(self.points_xy) > limits.MAX_IN_FLIGHT_ENTRIES:
            raise LearningError(f"in-flight learner: candidates: {len(cand)} x {len(self.points_xy)} sample points "
                                f"exceed limits.MAX_IN_FLIGHT_ENTRIES ({limits.MAX_IN_FLIGHT_ENTRIES})")
        self.grid_m = float(self.config.grid_m if step is None else step)
        return cand

    def _x_between(self, uav_xy: np.ndarray, node_xy: np.ndarray) -> np.ndarray:
        """x = log10 d - 2 of the 3D distance between UAV and node ground positions (broadcast)."""
        d2 = ((np.asarray(uav_xy) - np.asarray(node_xy)) ** 2).sum(-1) + self.height**2
        return 0.5 * np.log10(d2) - X0

    def _x(self, pts_xy: np.ndarray) -> np.ndarray:
        """(C, n) x from every candidate to each UAV point."""
        return self._x_between(pts_xy[None, :, :], self.cand[:, None, :])

    def _los(self, pts_xy: np.ndarray) -> np.ndarray:
        """(C, n) LoS from every candidate to each UAV point, on the UAV's map."""
        xyz = np.column_stack([pts_xy, np.full(len(pts_xy), float(self.scenario.uav.altitude))])
        return self.scenario.uav_los_index.los(self._cand_xyz[:, None, :], xyz[None, :, :])

    def _tabulate(self) -> None:
        """Class and log-distance bin of every (candidate, sample point): the rate table's index, fixed."""
        lx, ly = self.scenario.city.size
        self._x_lo = 0.5 * math.log10(self.height**2) - X0 - 1e-9
        self._x_hi = 0.5 * math.log10(lx**2 + ly**2 + self.height**2) - X0 + 1e-9
        self._x_bins = np.linspace(self._x_lo, self._x_hi, N_BINS)
        idx = np.empty((len(self.cand), len(self.points_xy)), dtype=np.uint16)
        chunk = max(1, 2_000_000 // max(len(self.cand), 1))
        for a in range(0, len(self.points_xy), chunk):
            pts = self.points_xy[a:a + chunk]
            b = np.rint((self._x(pts) - self._x_lo) / (self._x_hi - self._x_lo) * (N_BINS - 1))
            idx[:, a:a + chunk] = self._los(pts) * N_BINS + np.clip(b, 0, N_BINS - 1).astype(np.uint16)
        self._table_index = idx
        anchors_xyz = np.column_stack([self.scenario.nodes_xy[self.anchors],
                                       np.full(len(self.anchors), float(self.scenario.node_height))])
        uav = np.column_stack([self.points_xy, np.full(len(self.points_xy), float(self.scenario.uav.altitude))])
        self._anchor_los = self.scenario.uav_los_index.los_matrix(uav, anchors_xyz)  # (U, Ka)
        self._anchor_x = self._x_between(self.points_xy[:, None, :], anchors_xyz[None, :, :2])  # (U, Ka)

    @staticmethod
    def _key(p) -> tuple[float, float]:
        return (round(float(p[0]), 6), round(float(p[1]), 6))

    # ---- adding measurements -------------------------------------------------------------------
    def add_log(self, log) -> None:
        """Add the log's rows after the ones already added (the log only ever grows)."""
        n = len(log)
        if n < self.rows:
            raise LearningError("in-flight learner: the log is shorter than what was added from it")
        if n == self.rows:
            return
        xy, node, gain, _ = (a[self.rows:] for a in log.arrays)
        for a in range(0, len(xy), CHUNK_ROWS):
            self._add_chunk(xy[a:a + CHUNK_ROWS], node[a:a + CHUNK_ROWS], gain[a:a + CHUNK_ROWS])
        self.rows = n

    def _add_chunk(self, xy, node, gain) -> None:
        pts, col = np.unique(np.round(xy, 6), axis=0, return_inverse=True)
        col = col.reshape(-1).astype(np.int64)
        on_lattice = [self._point_key.get(self._key(p)) for p in pts]
        if all(i is not None for i in on_lattice):
            cls = (self._table_index[:, on_lattice] >= N_BINS).astype(np.int64)
        else:  # a campaign's points off the sample points: their LoS from the map
            cls = self._los(pts).astype(np.int64)
        x = self._x(pts)
        node = np.asarray(node, dtype=np.int64)
        gain = np.asarray(gain, dtype=float)
        _add_rows(self.stats, cls, x, col, self._row[node], gain)
        # anchors: their own (known) positions' class and distance, pooled into one line per class
        a_rows = np.flatnonzero(self.known[node])
        if len(a_rows):
            axyz = self.scenario.nodes_xy[node[a_rows]]
            xyz_u = np.column_stack([xy[a_rows], np.full(len(a_rows), float(self.scenario.uav.altitude))])
            xyz_n = np.column_stack([axyz, np.full(len(a_rows), float(self.scenario.node_height))])
            a_cls = self.scenario.uav_los_index.los(xyz_u, xyz_n).astype(np.int64)
            a_x = self._x_between(xy[a_rows], axyz)
            n_a = len(a_rows)
            _add_rows(self.anchor_stats, a_cls[None, :], a_x[None, :], np.arange(n_a, dtype=np.int64),
                      np.zeros(n_a, np.int64), gain[a_rows])

    # ---- the channel -----------------------------------------------------------------------------
    def channel(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per class (0 NLoS, 1 LoS): line (level, slope) at x, its covariance (2, 2), shadowing sigma."""
        return channel_of_sums(self.anchor_stats[0, 0], self.prior)

    # ---- the nodes -------------------------------------------------------------------------------
    def log_likelihood(self, line, cov, sigma) -> np.ndarray:
        """(Ku, C) log-likelihood of each unknown node's measurements at each candidate, the line's
        uncertainty integrated out (per class, closed form with 2 x 2 matrices), tempered."""
        return log_likelihood_of_sums(self.stats, line, cov, sigma, self.config.model_error_db, self.config.tempering)

    def posterior(self, line, cov, sigma) -> np.ndarray:
        """(Ku, C) each unknown node's posterior over the candidates (uniform prior)."""
        return posterior_of_log_likelihood(self.log_likelihood(line, cov, sigma))

    # ---- the posterior-expected world ----------------------------------------------------------
    def _expected_rate(self, line, cov, sigma, z, x) -> np.ndarray:
        """Expected rate of links of class z at x, the gain's predictive spread (shadowing + the line's
        uncertainty) included."""
        mean = line[z, 0] + line[z, 1] * x
        var = sigma[z] ** 2 + cov[z, 0, 0] + 2 * cov[z, 0, 1] * x + cov[z, 1, 1] * x * x
        return expected_rate(mean, np.sqrt(var), self.scenario.radio)

    def rate_table(self, line, cov, sigma) -> np.ndarray:
        """(2 * N_BINS,) expected rate per (class, log-distance bin)."""
        return np.concatenate([self._expected_rate(line, cov, sigma, z, self._x_bins) for z in (0, 1)])

    def _point_rates(self, line, cov, sigma, post) -> tuple[list[np.ndarray], np.ndarray | None]:
        """Expected rate at every sample point: per anchor (U,) at its known position, and (Ku, U) (float32)
        of each unknown node averaged over its posterior (candidates of negligible mass skipped)."""
        anchors = [self._expected_rate(line, cov, sigma, self._anchor_los[:, i].astype(int), self._anchor_x[:, i])
                   for i in range(len(self.anchors))]
        if not len(self.unknown):
            return anchors, None
        table = self.rate_table(line, cov, sigma)
        support = np.flatnonzero(post.max(axis=0) > 1e-9)
        rates = table.astype(np.float32)[self._table_index[support]]  # (n, U)
        return anchors, post[:, support].astype(np.float32) @ rates

    def update(self):
        """The posterior-expected step data (P, 5) of the current sums, and each node's posterior."""
        line, cov, sigma = self.channel()
        post = self.posterior(line, cov, sigma)
        anchors, unknown = self._point_rates(line, cov, sigma, post)
        per_point = np.zeros(len(self.points_xy))
        for r in anchors:  # anchors at their known positions
            per_point += r
        if unknown is not None:
            per_point += unknown.sum(axis=0, dtype=np.float64)
        per_point /= self.n_nodes
        step = per_point[self.point_index].mean(axis=2)
        return np.where(self.valid, step, 0.0), post

    def node_rates(self, line, cov, sigma, post) -> np.ndarray:
        """(P, 5, K) the posterior-expected rate to each node of every step (0 off the lattice), without the
        1/K slot: R_{u,k} of a fleet (``fleet.step_rates``) for the given channel and posteriors."""
        anchors, unknown = self._point_rates(line, cov, sigma, post)
        per_point = np.zeros((len(self.points_xy), self.n_nodes))
        for i, r in zip(self.anchors, anchors):
            per_point[:, i] = r
        if unknown is not None:
            per_point[:, self.unknown] = unknown.T
        rates = per_point[self.point_index].mean(axis=2)
        return np.where(self.valid[..., None], rates, 0.0)
