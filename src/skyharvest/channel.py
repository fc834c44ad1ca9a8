"""The radio channel (docs/model.md section 5, paper eq. 4 and 6).

A channel maps link geometry (3D distance d, elevation phi = arcsin(ground distance / d), LoS flag) to a
mean gain in dB and a shadowing spread. The true segmented channel and the learned one (``learn/``)
share this interface, so a world does not know which it holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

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


def expected_rate(mean_gain_db, sigma_db, radio: Radio, order: int = GAUSS_HERMITE_ORDER):
    """E over eta ~ N(0, sigma^2) of log2(1 + SNR(g + eta)) by Gauss-Hermite quadrature."""
    x, w = np.polynomial.hermite.hermgauss(order)
    mu = np.asarray(mean_gain_db, dtype=float)[..., None]
    sd = np.asarray(sigma_db, dtype=float)[..., None]
    return (rate(mu + np.sqrt(2.0) * sd * x, radio) * w).sum(axis=-1) / np.sqrt(np.pi)
