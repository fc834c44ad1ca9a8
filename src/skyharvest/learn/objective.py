"""The localization objective of one node (paper eq. 18, with the channel correction integrated out).

``NodeObjective`` caches everything candidate-free; ``_objective`` is its inner loop as one numba kernel:
per candidate, the tabulated gains and log-distance at every measurement point, each class's posterior
correction (two passes, three with the robust reweighting), and the per-point costs, with no (C, U)
temporaries. ``NodeObjective._values_reference`` is the same computation in numpy, kept as its test oracle.
See ``localize`` for the formulas and the search that uses them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .gain_table import GainTable
from .priors import X0, CorrectionPrior


class NodeObjective:
    """L*(c) of eq. 18 for one node, vectorised over candidates; everything candidate-free is cached.

    With ``correction`` (a ``CorrectionPrior``), each class's affine log-distance correction is integrated
    out (module docstring); without, it is eq. 18 exactly.
    """

    def __init__(self, points_xy, count, mean, ss, table: GainTable, sigma_los: float, sigma_nlos: float,
                 los_index, altitude: float, node_height: float, correction: CorrectionPrior | None = None,
                 chunk: int = 512, link_prior: float | None = None):
        keep = np.asarray(count) > 0
        self.points_xy = np.ascontiguousarray(np.asarray(points_xy, dtype=float)[keep])
        self.uav_xyz = np.column_stack([self.points_xy, np.full(len(self.points_xy), float(altitude))])
        self.count = np.asarray(count, dtype=float)[keep]
        self.mean = np.asarray(mean, dtype=float)[keep]
        ss = np.asarray(ss, dtype=float)[keep]
        self.table = table
        log_ratio = math.log(sigma_los**2 / sigma_nlos**2)
        # candidate-free parts of the per-point cost, per class
        self.base_los = self.count * log_ratio + ss / sigma_los**2
        self.scatter = (ss / sigma_nlos**2, ss / sigma_los**2)  # within-point residuals, per class
        self.weight = (self.count / sigma_nlos**2, self.count / sigma_los**2)
        self.los_index = los_index
        self.node_height = float(node_height)
        self.correction = correction
        # the kernel's operands, contiguous once (without a correction its precision is never read)
        self._precision = np.ascontiguousarray(np.zeros((2, 2, 2)) if correction is None else correction.precision,
                                               dtype=float)
        self._prior_logdet = np.array([np.linalg.slogdet(self._precision[z])[1] if correction is not None else 0.0
                                       for z in (0, 1)])
        self._px = np.ascontiguousarray(self.points_xy[:, 0])
        self._py = np.ascontiguousarray(self.points_xy[:, 1])
        self._table_values = np.ascontiguousarray(table.values, dtype=float)
        self._logd = np.ascontiguousarray(table.log_distance if table.log_distance is not None
                                          else np.zeros(table.values.shape[1]), dtype=float)
        self.chunk = int(chunk)
        if link_prior is not None and not 0.0 < link_prior < 0.5:
            raise ValueError(f"link_prior must be in (0, 0.5) or None (got {link_prior})")
        self.link_prior = link_prior  # P(the map's class of a link is wrong); None: the map is right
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

    def values(self, cands, los: np.ndarray | None = None, cap: float | None = None,
               flip: float | None = None) -> np.ndarray:
        """L*(c) for (C, 2) candidates; ``los`` (C, U) if already known.

        ``cap``: robust variant for ranking only, each point's misfit term n (mean - psi)^2 / sigma^2
        truncated at n * cap (a misclassified measurement then costs at most ``cap`` instead of hundreds),
        and with ``flip`` at most its cost under the other class plus n * flip.
        """
        c = np.atleast_2d(np.asarray(cands, dtype=float))
        out = np.empty(len(c))
        for s in range(0, len(c), self.chunk):
            part = slice(s, s + self.chunk)
            out[part] = self._values(c[part], None if los is None else los[part], cap, flip)
        self.evaluations += len(c)
        return out

    __call__ = values

    def _residuals(self, c: np.ndarray):
        """Numpy residuals of the learned curves at every (candidate, point): the oracle's own interpolation."""
        ground = np.hypot(c[:, None, 0] - self.points_xy[None, :, 0], c[:, None, 1] - self.points_xy[None, :, 1])
        if self.correction is None:
            psi_n, psi_l = self.table.both(ground)
            return (self.mean - psi_n, self.mean - psi_l), None
        psi_n, psi_l, logd = self.table.with_log_distance(ground)
        return (self.mean - psi_n, self.mean - psi_l), logd - X0

    def _values(self, c, los, cap, flip=None):
        if los is None:
            los = self.los(c)
        cx, cy = np.ascontiguousarray(c[:, 0], dtype=float), np.ascontiguousarray(c[:, 1], dtype=float)
        return _objective(cx, cy, self._px, self._py, float(self.table.step), self._table_values, self._logd,
                          self.mean, X0, np.ascontiguousarray(los, dtype=np.bool_), self.weight[0], self.weight[1],
                          self.scatter[0], self.scatter[1], self.base_los - self.scatter[1], self.count,
                          self._precision, self._prior_logdet, self.correction is not None,
                          math.nan if cap is None else float(cap), math.nan if flip is None else float(flip),
                          math.nan if self.link_prior is None else float(self.link_prior))

    def _values_reference(self, c, los, cap, flip=None):
        """The numpy form of ``_values`` (its test oracle): (C, U) arrays throughout."""
        if los is None:
            los = self.los(c)
        (r_n, r_l), x = self._residuals(c)
        log_ratio = self.base_los - self.scatter[1]  # count * log(sigma_LoS^2 / sigma_NLoS^2), LoS points only
        extra = 0.0
        if self.correction is None:
            mis = (self.weight[0] * r_n**2, self.weight[1] * r_l**2)
        else:
            mis = []
            for z, (mask, r) in enumerate(((~los, r_n), (los, r_l))):
                coef, occam = self._correction(mask, r, x, z)
                m = self.weight[z] * (r - coef[:, 0:1] - coef[:, 1:2] * x) ** 2
                if cap is not None:
                    # robust: refit the correction on the points it explains (one reweighting step), so a
                    # few misclassified links near a building edge do not drag it
                    coef, occam = self._correction(mask & (m <= self.count * cap), r, x, z)
                    m = self.weight[z] * (r - coef[:, 0:1] - coef[:, 1:2] * x) ** 2
                mis.append(m)
                # the correction's prior cost c'Pc completes the marginal: R - t'(S+P)^-1 t = min_c |r - Xc|^2 + c'Pc
                extra = extra + np.einsum("ci,ij,cj->c", coef, self.correction.precision[z], coef) + occam
        # each point's cost under each class: misfit, within-point scatter, and the log-ratio term for LoS
        cost_n = mis[0] + self.scatter[0]
        cost_l = mis[1] + self.scatter[1] + log_ratio
        cost = np.where(los, cost_l, cost_n)
        if cap is not None:
            cost = np.minimum(cost, np.where(los, self.scatter[1] + log_ratio, self.scatter[0]) + self.count * cap)
            if flip is not None:  # the other class at a price: a link a few metres from a shadow edge
                cost = np.minimum(cost, np.where(los, cost_n, cost_l) + self.count * flip)
        if self.link_prior is not None:  # each link's class latent, the map's with probability 1 - link_prior
            e = self.link_prior
            a, b = cost - 2.0 * math.log1p(-e), np.where(los, cost_n, cost_l) - 2.0 * math.log(e)
            lo = np.minimum(a, b)
            cost = lo - 2.0 * np.log1p(np.exp(-(np.maximum(a, b) - lo) / 2.0))
        return cost.sum(axis=1) + extra

    def _correction(self, mask, r, x, z: int):
        """Posterior-mean correction (a, b) per candidate for class z, and its Occam term."""
        W = mask * self.weight[z]
        Wx = W * x
        s0, s1, s2 = W.sum(axis=1), Wx.sum(axis=1), (Wx * x).sum(axis=1)
        t0, t1 = (W * r).sum(axis=1), (Wx * r).sum(axis=1)
        P = self.correction.precision[z]
        a11, a12, a22 = s0 + P[0, 0], s1 + P[0, 1], s2 + P[1, 1]
        det = a11 * a22 - a12**2
        coef = np.column_stack([(a22 * t0 - a12 * t1) / det, (a11 * t1 - a12 * t0) / det])
        return coef, np.log(det) - self._prior_logdet[z]

    def _fit_residuals(self, cand):
        """At one candidate, per point: its class by the map, and the residual of its mean after the correction."""
        c = np.atleast_2d(np.asarray(cand, dtype=float))[:1]
        los = self.los(c)
        (r_n, r_l), x = self._residuals(c)
        out = np.zeros(los.shape)
        for z, (mask, r) in enumerate(((~los, r_n), (los, r_l))):
            if self.correction is not None:
                coef, _ = self._correction(mask, r, x, z)
                r = r - coef[:, 0:1] - coef[:, 1:2] * x
            out = np.where(mask, r, out)
        return los[0], out[0]

    def fit_chi2(self, cand) -> float:
        """Reduced chi-square of the fit at one candidate: residual sum of squares over sigma^2, per measurement."""
        los, r = self._fit_residuals(cand)
        total = np.where(los, self.weight[1] * r**2 + self.scatter[1], self.weight[0] * r**2 + self.scatter[0]).sum()
        return float(total) / max(self.n_measurements, 1)

    def overcount(self, cand, radius_m: float) -> float:
        """``residual.residual_correlation`` of this node's own points at one candidate: how much the fit's
        residuals there are correlated along the flight (>= 1; 1 for ``radius_m`` 0)."""
        if radius_m <= 0:
            return 1.0
        from .residual import neighbour_sums, overcount_of

        los, r = self._fit_residuals(cand)
        z = r * np.sqrt(np.where(los, self.weight[1], self.weight[0]))
        return overcount_of(*neighbour_sums(z, self.points_xy, radius_m))


@njit(cache=True, inline="always")
def _class_correction(use, r, x, w, P, logdet0, U):
    """Posterior-mean correction (a, b) of one class from the points in ``use``, and its Occam term."""
    s0 = s1 = s2 = t0 = t1 = 0.0
    for u in range(U):
        if use[u]:
            W = w[u]
            s0 += W
            s1 += W * x[u]
            s2 += W * x[u] * x[u]
            t0 += W * r[u]
            t1 += W * x[u] * r[u]
    a11, a12, a22 = s0 + P[0, 0], s1 + P[0, 1], s2 + P[1, 1]
    det = a11 * a22 - a12 * a12
    ca, cb = (a22 * t0 - a12 * t1) / det, (a11 * t1 - a12 * t0) / det
    extra = ca * (P[0, 0] * ca + P[0, 1] * cb) + cb * (P[1, 0] * ca + P[1, 1] * cb) + math.log(det) - logdet0
    return ca, cb, extra


@njit(cache=True, parallel=True)
def _objective(cx, cy, px, py, step, values, logd, mean, x0, los, w0, w1, sc0, sc1, log_ratio, count,
               precision, prior_logdet, corr, cap, flip, link_prior):
    C, U, n = len(cx), len(px), values.shape[1]
    top = n - 1.0
    robust, flipping = not math.isnan(cap), not math.isnan(flip)  # NaN: not used
    soft = not math.isnan(link_prior)
    p_map = -2.0 * math.log1p(-link_prior) if soft else 0.0
    p_other = -2.0 * math.log(link_prior) if soft else 0.0
    out = np.empty(C)
    for a in prange(C):  # candidates are independent: one per thread, each with its own scratch
        r_n, r_l, x = np.empty(U), np.empty(U), np.empty(U)
        m_n, m_l = np.empty(U), np.empty(U)
        use = np.empty(U, dtype=np.bool_)
        for u in range(U):
            g = math.hypot(cx[a] - px[u], cy[a] - py[u]) / step
            g = min(max(g, 0.0), top)
            i = min(int(g), n - 2)
            t = g - i
            r_n[u] = mean[u] - (values[0, i] + t * (values[0, i + 1] - values[0, i]))
            r_l[u] = mean[u] - (values[1, i] + t * (values[1, i + 1] - values[1, i]))
            x[u] = (logd[i] + t * (logd[i + 1] - logd[i])) - x0
        extra = 0.0
        if not corr:
            for u in range(U):
                m_n[u] = w0[u] * r_n[u] ** 2
                m_l[u] = w1[u] * r_l[u] ** 2
        else:
            for z in range(2):
                r = r_l if z == 1 else r_n
                w = w1 if z == 1 else w0
                m = m_l if z == 1 else m_n
                P = precision[z]
                for u in range(U):
                    use[u] = los[a, u] == (z == 1)
                ca, cb, ex = _class_correction(use, r, x, w, P, prior_logdet[z], U)
                for u in range(U):
                    m[u] = w[u] * (r[u] - ca - cb * x[u]) ** 2
                if robust:  # one reweighting step on the points the correction explains
                    for u in range(U):
                        use[u] = use[u] and m[u] <= count[u] * cap
                    ca, cb, ex = _class_correction(use, r, x, w, P, prior_logdet[z], U)
                    for u in range(U):
                        m[u] = w[u] * (r[u] - ca - cb * x[u]) ** 2
                extra += ex
        total = 0.0
        for u in range(U):
            cost_n = m_n[u] + sc0[u]
            cost_l = m_l[u] + sc1[u] + log_ratio[u]
            if los[a, u]:
                cost = cost_l
                if robust:
                    cost = min(cost, sc1[u] + log_ratio[u] + count[u] * cap)
                    if flipping:
                        cost = min(cost, cost_n + count[u] * flip)
            else:
                cost = cost_n
                if robust:
                    cost = min(cost, sc0[u] + count[u] * cap)
                    if flipping:
                        cost = min(cost, cost_l + count[u] * flip)
            if soft:  # the link's class latent: -2 log((1 - e) exp(-cost / 2) + e exp(-other / 2))
                a_ = cost + p_map
                b_ = (cost_n if los[a, u] else cost_l) + p_other
                lo = min(a_, b_)
                cost = lo - 2.0 * math.log1p(math.exp(-(max(a_, b_) - lo) / 2.0))
            total += cost
        out[a] = total + extra
    return out
