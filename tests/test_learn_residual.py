"""The misfit-sigma prototype (learn/residual.py) against hand-made training sets with a known model error."""

from dataclasses import dataclass, field

import numpy as np
import pytest

from skyharvest.learn.channel_net import TrainingSet
from skyharvest.learn.residual import misfit_sigmas, with_misfit_sigmas


@dataclass
class _Curve:
    """A stand-in learned channel (a dataclass, like LearnedChannel): a fixed curve per class, known sigmas."""

    sigma_los: float = 1.0
    sigma_nlos: float = 2.0
    info: dict = field(default_factory=dict)

    def mean_gain_db(self, d, phi, los):
        return np.where(los, -40.0 - 20 * np.log10(d), -50.0 - 30 * np.log10(d))


def _cells(bias_sd_los, bias_sd_nlos, n=40, cells=3000, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.uniform(60, 700, cells)
    los = rng.random(cells) < 0.5
    truth = _Curve().mean_gain_db(d, 0 * d, los) + np.where(los, bias_sd_los, bias_sd_nlos) * rng.standard_normal(cells)
    sig = np.where(los, 1.0, 2.0)
    samples = truth[:, None] + sig[:, None] * rng.standard_normal((cells, n))
    mean = samples.mean(1)
    ss = ((samples - mean[:, None]) ** 2).sum(1)
    return TrainingSet(d, 0 * d, los, mean, np.full(cells, float(n)), ss)


def test_a_known_model_error_is_recovered():
    b = misfit_sigmas(_cells(0.5, 9.0), _Curve())
    assert b[True] == pytest.approx(0.5, abs=0.05) and b[False] == pytest.approx(9.0, rel=0.05)


def test_no_model_error_gives_next_to_nothing():
    b = misfit_sigmas(_cells(0.0, 0.0), _Curve())
    assert b[True] < 0.1 and b[False] < 0.2  # only the sampling noise of sigma^2 / n is left, and it is removed


def test_the_channel_copy_carries_the_inflated_sigmas():
    ch = with_misfit_sigmas(_Curve(), _cells(0.0, 9.0))
    assert ch.sigma_los == pytest.approx(1.0, abs=0.01)
    assert ch.sigma_nlos == pytest.approx(np.hypot(2.0, 9.0), rel=0.05)
    assert ch.info["misfit_db"]["nlos"] == pytest.approx(9.0, rel=0.05)
