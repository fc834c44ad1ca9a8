"""What is known about a channel before (or beyond) the data: weak physical priors per LoS class, and the
affine log-distance correction through which channel uncertainty enters localization and posterior
sampling.

A class's mean gain is written near 100 m as a line in log-distance, g(d) ~ g100 + s (log10 d - 2), with a
Gaussian prior on the level g100 (dB at 100 m) and the slope s (dB per decade, -10 alpha). The defaults
cover the published urban air-to-ground ranges (alpha_LoS 2.0-2.5, alpha_NLoS 2.5-4.0, beta -30 to
-40 dB; e.g. 3GPP TR 36.777, Al-Hourani et al. 2014, Esrafilian et al. 2020) within two standard
deviations, and are deliberately weak: they only decide a class the data say nothing about.

Uncertainty of the learned channel is an affine correction a + b (log10 d - 2) of each class's curve.
Given the data a class was learned from, the correction has the Gaussian posterior N(0, (I_z + P_z)^-1):
I_z = sum_i n_i / sigma_z^2 [1, x_i; x_i, x_i^2] (x_i = log10 d_i - 2) is the information of that data, P_z
the prior precision. Localization integrates the correction out (``localize``: closed form per
candidate), so a node can be placed even when its LoS curve is known to +- 10 dB only; posterior
sampling draws it (``posterior``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

X0 = 2.0  # log10 of the reference distance, 100 m


@dataclass(frozen=True)
class ChannelPrior:
    los_gain_100m_db: float = -80.0
    los_gain_100m_sd: float = 10.0
    los_slope_db: float = -22.5  # per decade of distance (-10 alpha)
    los_slope_sd: float = 4.0
    nlos_gain_100m_db: float = -100.0
    nlos_gain_100m_sd: float = 15.0
    nlos_slope_db: float = -32.5
    nlos_slope_sd: float = 7.5
    # Model error kept however much data a class has, as a line centred on the class's data: a level error
    # there (the truth's departure from a smooth curve) and a slope error that grows with the distance from
    # the data (extrapolation), neither of which the data's information covers.
    floor_level_db: float = 0.25
    floor_slope_db: float = 2.0

    def __post_init__(self):
        if min(self.los_gain_100m_sd, self.los_slope_sd, self.nlos_gain_100m_sd, self.nlos_slope_sd) <= 0:
            raise ValueError("prior standard deviations must be > 0")
        if min(self.floor_level_db, self.floor_slope_db) < 0:
            raise ValueError("floor_level_db and floor_slope_db must be >= 0")

    def line(self, los: bool) -> tuple[float, float]:
        """(level at 100 m, slope per decade) of the prior mean line of a class."""
        return (self.los_gain_100m_db, self.los_slope_db) if los else (self.nlos_gain_100m_db, self.nlos_slope_db)

    def mean_gain_db(self, distance, los: bool) -> np.ndarray:
        g100, s = self.line(los)
        return g100 + s * (np.log10(np.asarray(distance, dtype=float)) - X0)

    def precision(self, los: bool) -> np.ndarray:
        """2 x 2 prior precision of (level, slope)."""
        sd = (self.los_gain_100m_sd, self.los_slope_sd) if los else (self.nlos_gain_100m_sd, self.nlos_slope_sd)
        return np.diag(1.0 / np.square(sd))


def information(distance, count, sigma_db: float) -> np.ndarray:
    """2 x 2 information sum n / sigma^2 [1, x; x, x^2] of measurements at distances d (x = log10 d - 2)."""
    x = np.log10(np.asarray(distance, dtype=float)) - X0
    w = np.asarray(count, dtype=float) / sigma_db**2
    return np.array([[w.sum(), (w * x).sum()], [(w * x).sum(), (w * x * x).sum()]])


@dataclass(frozen=True)
class CorrectionPrior:
    """Per class (index 0 NLoS, 1 LoS): the precision of the affine correction of the learned curve."""

    precision: np.ndarray  # (2, 2, 2)

    @classmethod
    def from_data(cls, data, sigma_los: float, sigma_nlos: float, prior: ChannelPrior) -> "CorrectionPrior":
        """Posterior precision of the correction after the data the channel was fitted to."""
        prec = np.zeros((2, 2, 2))
        fl2, fs2 = prior.floor_level_db**2, prior.floor_slope_db**2
        for z, sig in ((0, sigma_nlos), (1, sigma_los)):
            m = data.los == bool(z)
            info = information(data.distance[m], data.count[m], sig)
            xbar = info[0, 1] / info[0, 0] if info[0, 0] > 0 else 0.0
            # a' + b' (x - xbar) with a' ~ N(0, fl2), b' ~ N(0, fs2), written as a + b x
            floor = np.array([[fl2 + fs2 * xbar**2, -fs2 * xbar], [-fs2 * xbar, fs2]])
            prec[z] = np.linalg.inv(np.linalg.inv(prior.precision(bool(z)) + info) + floor)
        return cls(prec)

    def covariance(self, tempering: float = 1.0) -> np.ndarray:
        return np.linalg.inv(self.precision) * float(tempering)

    def sd_at(self, distance: float, los: bool) -> float:
        """Standard deviation (dB) of the corrected curve at one distance."""
        x = np.array([1.0, np.log10(distance) - X0])
        return float(np.sqrt(x @ self.covariance()[int(los)] @ x))

    def to_json(self) -> list:
        return self.precision.tolist()


@dataclass(frozen=True)
class CorrectedChannel:
    """A channel plus an affine log-distance correction per class (a posterior draw of the channel)."""

    base: object
    correction: np.ndarray  # (2, 2): per class (0 NLoS, 1 LoS) the (level, slope) added

    def mean_gain_db(self, distance, elevation, los):
        los = np.asarray(los, dtype=bool)
        c = np.asarray(self.correction, dtype=float)[los.astype(int)]  # (..., 2)
        x = np.log10(np.asarray(distance, dtype=float)) - X0
        return np.asarray(self.base.mean_gain_db(distance, elevation, los)) + c[..., 0] + c[..., 1] * x

    def sigma_db(self, los):
        return self.base.sigma_db(los)


@dataclass(frozen=True)
class TabulatedChannel:
    """A learned channel read from its ``GainTable`` (fixed UAV altitude and node height, so the gain is a
    function of the ground distance per class): a world drawn from the posterior costs a table look-up per
    link instead of a network evaluation, several times cheaper per update (measurements:
    docs/design.md#tabulated-posterior-draws)."""

    base: object
    table: object  # GainTable of ``base`` for the scenario's height difference, covering the map's diagonal

    def mean_gain_db(self, distance, elevation, los):
        d = np.asarray(distance, dtype=float)
        ground = np.sqrt(np.maximum(d**2 - self.table.height**2, 0.0))
        return self.table(ground, los)

    def sigma_db(self, los):
        return self.base.sigma_db(los)
