"""The radio channel (docs/model.md section 5, paper eq. 4 and 6).

A channel maps link geometry (3D distance d, elevation phi = arcsin(ground distance / d), LoS flag) to a
mean gain in dB and a shadowing spread. The true segmented channel and the learned one (``learn/``)
share this interface, so a world does not know which it holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np
from numba import njit, prange

LN10_OVER_10 = np.log(10.0) / 10.0
LN2 = np.log(2.0)
GAUSS_HERMITE_ORDER = 32


class Channel(Protocol):
    def mean_gain_db(self, distance: np.ndarray, elevation: np.ndarray, los: np.ndarray) -> np.ndarray: ...

    def sigma_db(self, los: np.ndarray) -> np.ndarray: ...


class PositionalChannel(Protocol):
    """A channel known only at positions (the ray-traced one, ``raytracing.py``): a world asks it for the
    (U, K) table of mean gains between its UAV sample points and its nodes, given their LoS flags."""

    def link_gains_db(self, uav_xyz: np.ndarray, nodes_xyz: np.ndarray, los: np.ndarray) -> np.ndarray: ...

    def sigma_db(self, los: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class PathLoss:
    """One propagation segment: g = beta_db - 10 alpha log10(d), shadowing N(0, sigma_db^2)."""

    alpha: float
    beta_db: float
    sigma_db: float


@dataclass(frozen=True)
class SegmentedChannel:
    """The true LoS/NLoS segmented log-distance channel; elevation does not enter it."""

    los: PathLoss
    nlos: PathLoss

    def mean_gain_db(self, distance, elevation, los):
        los = np.asarray(los, dtype=bool)
        alpha = np.where(los, self.los.alpha, self.nlos.alpha)
        beta = np.where(los, self.los.beta_db, self.nlos.beta_db)
        return beta - 10.0 * alpha * np.log10(distance)

    def sigma_db(self, los):
        return np.where(np.asarray(los, dtype=bool), self.los.sigma_db, self.nlos.sigma_db)


@dataclass(frozen=True)
class Radio:
    """Link budget shared by every node: transmit power and receiver noise, both in dBm."""

    tx_power_dbm: float
    noise_dbm: float

    def snr_db(self, gain_db):
        return self.tx_power_dbm + np.asarray(gain_db) - self.noise_dbm


def link_geometry(uav_xyz: np.ndarray, node_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3D distance and the paper's elevation angle phi = arcsin(ground distance / d), broadcast."""
    diff = np.asarray(uav_xyz, dtype=float) - np.asarray(node_xyz, dtype=float)
    ground = np.hypot(diff[..., 0], diff[..., 1])
    d = np.sqrt(ground**2 + diff[..., 2] ** 2)
    phi = np.arcsin(np.clip(ground / np.maximum(d, 1e-12), 0.0, 1.0))
    return d, phi


def rate_from_snr_db(snr_db):
    """log2(1 + 10^(snr/10)) without overflow for large SNR."""
    return np.logaddexp(0.0, np.asarray(snr_db, dtype=float) * LN10_OVER_10) / LN2


def rate(gain_db, radio: Radio):
    """Spectral efficiency (bits/s/Hz) of one measurement with gain g (dB, shadowing included)."""
    return rate_from_snr_db(radio.snr_db(gain_db))


def expected_rate_reference(mean_gain_db, sigma_db, radio: Radio, order: int = GAUSS_HERMITE_ORDER):
    """E over eta ~ N(0, sigma^2) of log2(1 + SNR(g + eta)) by Gauss-Hermite quadrature (numpy; the oracle
    of ``expected_rate``)."""
    x, w = np.polynomial.hermite.hermgauss(order)
    mu = np.asarray(mean_gain_db, dtype=float)[..., None]
    sd = np.asarray(sigma_db, dtype=float)[..., None]
    return (rate(mu + np.sqrt(2.0) * sd * x, radio) * w).sum(axis=-1) / np.sqrt(np.pi)


@lru_cache(maxsize=8)
def _hermgauss(order: int) -> tuple[np.ndarray, np.ndarray]:
    return np.polynomial.hermite.hermgauss(order)


def expected_rate(mean_gain_db, sigma_db, radio: Radio, order: int = GAUSS_HERMITE_ORDER):
    """E over eta ~ N(0, sigma^2) of log2(1 + SNR(g + eta)) by Gauss-Hermite quadrature.

    The same operations as ``expected_rate_reference`` in the same order (numpy's pairwise sum included),
    in one parallel pass without (..., order) temporaries: every posterior draw of a learned world
    tabulates it over all links.
    """
    mu, sd = np.broadcast_arrays(np.asarray(mean_gain_db, dtype=float), np.asarray(sigma_db, dtype=float))
    if order > 128:  # numpy's pairwise sum recurses above 128 terms; not worth mirroring
        return expected_rate_reference(mean_gain_db, sigma_db, radio, order)
    x, w = _hermgauss(int(order))
    out = np.empty(mu.shape)
    _expected_rate_kernel(np.ascontiguousarray(mu).ravel(), np.ascontiguousarray(sd).ravel(), x, w,
                          float(radio.tx_power_dbm), float(radio.noise_dbm), out.reshape(-1))
    return out if out.ndim else out[()]


@njit(cache=True, inline="always")
def _logaddexp0(y):
    """numpy's logaddexp(0, y), branch for branch."""
    if y == 0.0:
        return math.log(2.0)
    if y > 0.0:
        return y + math.log1p(math.exp(-y))
    if y < 0.0:
        return math.log1p(math.exp(y))
    return y + 0.0  # nan


@njit(cache=True, parallel=True)
def _expected_rate_kernel(mu, sd, x, w, tx, noise, out):
    m = x.size
    s2, sp = math.sqrt(2.0), math.sqrt(math.pi)
    for i in prange(mu.size):
        a = s2 * sd[i]
        terms = np.empty(m)
        for q in range(m):
            snr = tx + (mu[i] + a * x[q]) - noise
            terms[q] = _logaddexp0(snr * LN10_OVER_10) / LN2 * w[q]
        if m < 8:  # numpy's pairwise_sum below its 8-way unroll
            s = 0.0
            for q in range(m):
                s += terms[q]
        else:
            r = terms[:8].copy()
            q = 8
            while q < m - (m % 8):
                for k in range(8):
                    r[k] += terms[q + k]
                q += 8
            s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
            while q < m:
                s += terms[q]
                q += 1
        out[i] = s / sp


INTERPOLATION_STEP_DB = 0.25  # knot spacing of ``expected_rate_interpolated``: error <= 5.2e-9 bits/s/Hz (see there)


def _expected_rate_slope(mean_gain_db, sigma_db: float, radio: Radio, order: int = GAUSS_HERMITE_ORDER):
    """d/dmu of ``expected_rate`` (the same quadrature): E[(k / ln 2) sigmoid(k SNR)], k = ln(10) / 10."""
    x, w = _hermgauss(int(order))
    snr = radio.snr_db(np.asarray(mean_gain_db, dtype=float)[:, None] + math.sqrt(2.0) * sigma_db * x)
    return (LN10_OVER_10 / LN2 / (1.0 + np.exp(-LN10_OVER_10 * snr)) * w).sum(axis=1) / math.sqrt(math.pi)


def expected_rate_interpolated(mean_gain_db, sigma_db, radio: Radio, step_db: float = INTERPOLATION_STEP_DB,
                               order: int = GAUSS_HERMITE_ORDER):
    """``expected_rate`` by cubic Hermite interpolation in the mean gain, one set of knots per distinct
    sigma: a learned world holds one sigma per class, so its many links share two smooth 1-D curves.

    The quadrature is a sum of shifted f(x) = log2(1 + e^(k x)), so its 4th derivative is bounded by
    max |f''''| = k^4 / (8 ln 2) = 5.1e-4 per dB^4 and the Hermite error by step^4 / 384 times that:
    5.2e-9 bits/s/Hz at 0.25 dB. Falls back to ``expected_rate`` when knots would not be fewer than links
    (small arrays, or many distinct sigmas).
    """
    mu, sd = np.broadcast_arrays(np.asarray(mean_gain_db, dtype=float), np.asarray(sigma_db, dtype=float))
    if not step_db > 0:
        raise ValueError(f"step_db must be > 0 (got {step_db})")
    levels = np.unique(sd)
    if mu.size < 4096 or len(levels) > 8 or not np.isfinite(mu).all():
        return expected_rate(mu, sd, radio, order)
    out = np.empty(mu.shape)
    for s in levels:
        mask = sd == s
        m = mu[mask]
        lo = math.floor(m.min() / step_db) * step_db
        n = int(math.ceil((m.max() - lo) / step_db)) + 2
        if n * 4 > m.size:
            out[mask] = expected_rate(m, s, radio, order)
            continue
        knots = lo + step_db * np.arange(n)
        f, fp = expected_rate(knots, s, radio, order), _expected_rate_slope(knots, float(s), radio, order) * step_db
        t = (m - lo) / step_db
        i = np.minimum(t.astype(np.int64), n - 2)
        u = t - i
        u2, u3 = u * u, u * u * u
        out[mask] = ((2 * u3 - 3 * u2 + 1) * f[i] + (u3 - 2 * u2 + u) * fp[i]
                     + (-2 * u3 + 3 * u2) * f[i + 1] + (u3 - u2) * fp[i + 1])
    return out
