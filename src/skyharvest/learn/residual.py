"""The residual the learned curves cannot explain: extra noise per LoS class, and its correlation along the flight.

When the truth is ray-traced, the learned channel psi(d, phi, class) is a misspecified model: reflections and
diffraction make the true NLoS gain depend on where the link is, not only on (d, phi), and the anchors'
measurements scatter around the learned NLoS curve by several times the shadowing sigma. Localization (eq. 18)
weighs every measurement by the known 1 / sigma_z^2, so it would trust the NLoS misfits far too much and be
pulled towards wrong places.

``misfit_sigmas`` estimates, per class, the spread of the labelled cells' means around the learned curve that
the shadowing does not account for: b_z^2 = sum_i n_i ((m_i - psi_i)^2 - sigma_z^2 / n_i) / sum_i n_i over the
cells of class z (n_i measurements with mean m_i; E[(m_i - psi_i)^2] = bias_i^2 + sigma_z^2 / n_i), floored at
0. ``with_misfit_sigmas`` returns the channel with sigma_z^2 + b_z^2 as its sigmas, for localization
(``joint.misfit_sigma``); the learned world keeps the known sigmas (its expected rates model the shadowing).
On a ray-traced truth this more than halves the median localization error; where the truth is the segmented
model the misfit is near zero and the estimates are unchanged (measurements: docs/design.md#misfit-sigmas).
"""

from __future__ import annotations

import dataclasses

import numpy as np


def misfit_sigmas(training_set, channel) -> dict[bool, float]:
    """{True: b_LoS, False: b_NLoS} in dB: the anchors' spread around ``channel`` beyond its shadowing sigmas."""
    pred = np.asarray(channel.mean_gain_db(training_set.distance, training_set.elevation, training_set.los), float)
    out: dict[bool, float] = {}
    for cls, sigma in ((True, channel.sigma_los), (False, channel.sigma_nlos)):
        m = (np.asarray(training_set.los, bool) == cls) & (np.asarray(training_set.count) > 0)
        if not m.any():
            out[cls] = 0.0
            continue
        n = np.asarray(training_set.count, float)[m]
        excess = (np.asarray(training_set.mean, float)[m] - pred[m]) ** 2 - sigma**2 / n
        out[cls] = float(np.sqrt(max(0.0, float((n * excess).sum() / n.sum()))))
    return out


def with_misfit_sigmas(channel, training_set):
    """A copy of the learned channel whose sigmas include the misfit: sqrt(sigma_z^2 + b_z^2)."""
    b = misfit_sigmas(training_set, channel)
    return dataclasses.replace(channel, sigma_los=float(np.hypot(channel.sigma_los, b[True])),
                               sigma_nlos=float(np.hypot(channel.sigma_nlos, b[False])),
                               info={**channel.info, "misfit_db": {"los": b[True], "nlos": b[False]}})


def residual_correlation(training_set, channel, radius_m: float) -> float:
    """How many measurement points one independent one is worth, from the labelled cells' residuals.

    A channel model that misses something the truth has (reflections, diffraction, a wrong map) leaves
    residuals that are correlated along the flight, and the likelihood then counts the same error many
    times: its log-ratios between candidate positions are too large by about the factor returned,
    1 + sum_{i != j} z_i z_j / sum_i z_i^2 over pairs of cells of the same node whose UAV points are at
    most ``radius_m`` apart (z the cell means' standardized residuals), pooled over the labelled nodes and
    floored at 1. With the segmented truth the residuals are independent and it is about 1 (paper: 1.2);
    on the ray-traced paper scenario the anchors give 12-19. The localizer tempers every posterior by it.
    """
    node, point = training_set.node, training_set.point
    if radius_m <= 0 or node is None or point is None or len(node) == 0:
        return 1.0
    los = np.asarray(training_set.los, bool)
    pred = np.asarray(channel.mean_gain_db(training_set.distance, training_set.elevation, los), float)
    n = np.asarray(training_set.count, float)
    sigma = np.where(los, channel.sigma_los, channel.sigma_nlos)
    z = (np.asarray(training_set.mean, float) - pred) * np.sqrt(n) / sigma
    sums = [neighbour_sums(z[m], np.asarray(point, float)[m], radius_m)
            for m in (np.flatnonzero((node == k) & (n > 0)) for k in np.unique(node))]
    return overcount_of(sum(c for c, _ in sums), sum(q for _, q in sums))


def neighbour_sums(z: np.ndarray, points: np.ndarray, radius_m: float) -> tuple[float, float]:
    """(sum_{i != j, |p_i - p_j| <= radius_m} z_i z_j, sum_i z_i^2) for one node's standardized residuals."""
    near = np.hypot(points[:, None, 0] - points[None, :, 0], points[:, None, 1] - points[None, :, 1]) <= radius_m
    np.fill_diagonal(near, False)
    return float(z @ (near @ z)), float(z @ z)


def overcount_of(cross: float, squares: float) -> float:
    """1 + cross / squares, floored at 1 (1 without residuals)."""
    return max(1.0, 1.0 + cross / squares) if squares > 0 else 1.0
