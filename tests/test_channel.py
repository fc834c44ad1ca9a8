"""The channel against closed forms, and the quadrature against Monte Carlo."""

import numpy as np
import pytest

from skyharvest.channel import (PathLoss, Radio, SegmentedChannel, expected_rate, expected_rate_reference,
                                link_geometry, rate,
                                rate_from_snr_db)

CH = SegmentedChannel(PathLoss(2.27, -30.0, np.sqrt(2)), PathLoss(3.64, -35.0, np.sqrt(5)))
RADIO = Radio(20.0, -80.0)


def test_mean_gain_closed_form():
    d = np.array([1.0, 10.0, 100.0, 1000.0])
    assert np.allclose(CH.mean_gain_db(d, 0 * d, np.ones(4, bool)), -30.0 - 22.7 * np.log10(d))
    assert np.allclose(CH.mean_gain_db(d, 0 * d, np.zeros(4, bool)), [-35.0, -71.4, -107.8, -144.2])
    assert np.array_equal(CH.sigma_db(np.array([True, False])), [np.sqrt(2), np.sqrt(5)])


def test_rate_closed_form_and_no_overflow():
    # P + g - noise = 20 - 70 + 80 = 30 dB -> SNR 1000
    assert rate(-70.0, RADIO) == pytest.approx(np.log2(1001.0), rel=1e-12)
    assert rate_from_snr_db(0.0) == pytest.approx(1.0)
    big = rate_from_snr_db(4000.0)  # 10^400 overflows a float; the stable form does not
    assert np.isfinite(big) and big == pytest.approx(4000.0 * np.log2(10) / 10, rel=1e-12)
    assert rate_from_snr_db(-400.0) >= 0.0


def test_link_geometry_elevation_is_arcsin_ground_over_d():
    d, phi = link_geometry(np.array([30.0, 40.0, 60.0]), np.array([0.0, 0.0, 0.0]))
    assert d == pytest.approx(np.sqrt(50**2 + 60**2))
    assert phi == pytest.approx(np.arcsin(50 / d))
    d0, phi0 = link_geometry(np.array([5.0, 5.0, 60.0]), np.array([5.0, 5.0, 0.0]))
    assert d0 == pytest.approx(60.0) and phi0 == 0.0


@pytest.mark.parametrize("mu,sigma", [(-70.0, np.sqrt(2)), (-100.0, np.sqrt(5)), (-125.0, 4.0), (-40.0, 1.0)])
def test_quadrature_matches_monte_carlo(mu, sigma):
    rng = np.random.default_rng(7)
    samples = rate(mu + sigma * rng.standard_normal(2_000_000), RADIO)
    mc, se = samples.mean(), samples.std() / np.sqrt(samples.size)
    gh = expected_rate(mu, sigma, RADIO)
    assert abs(gh - mc) < 4 * se + 1e-9
    if mu < -90:  # Jensen: log2(1 + SNR) is curved at low SNR, so E[rate] differs from rate(E[g])
        assert gh != pytest.approx(rate(mu, RADIO), abs=1e-4)


def test_quadrature_order_converged():
    mu = np.linspace(-140, -40, 50)
    assert np.allclose(expected_rate(mu, 2.2, RADIO, order=20), expected_rate(mu, 2.2, RADIO, order=80),
                       rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("order", [1, 5, 8, 13, 32, 129])
def test_kernel_quadrature_matches_numpy_reference(order):
    # the parallel kernel mirrors the numpy form's operations and its pairwise sum (< 8, unrolled 8-way with
    # a remainder, and the > 128 fallback); broadcast shapes, a zero spread and a scalar are kept
    rng = np.random.default_rng(order)
    mu = rng.uniform(-170.0, -30.0, (23, 7))
    sd = rng.uniform(0.0, 9.0, (1, 7))
    sd[0, 3] = 0.0
    got, ref = expected_rate(mu, sd, RADIO, order), expected_rate_reference(mu, sd, RADIO, order)
    assert got.shape == ref.shape == (23, 7)
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=0.0)
    assert np.isscalar(expected_rate(-80.0, 3.0, RADIO)) or np.ndim(expected_rate(-80.0, 3.0, RADIO)) == 0
    assert float(expected_rate(-80.0, 3.0, RADIO)) == pytest.approx(float(expected_rate_reference(-80.0, 3.0, RADIO)),
                                                                  rel=1e-14)


@pytest.mark.parametrize("order", [7, 8, 9, 16, 17])
def test_kernel_quadrature_is_bit_identical_to_the_numpy_reference_at_the_unroll_edges(order):
    """expected_rate promises numpy's operations in numpy's order, pairwise sum included: equal to the last bit
    (not only to 1e-14) on both sides of the 8-way unroll, so a learned world does not depend on which form ran."""
    # catches: channel.py `if m < 8:` -> `m <= 8` (8 terms summed one by one: ~40 % of the values differ in the last
    # bits, within the rtol=1e-14 above)
    rng = np.random.default_rng(100 + order)
    mu = rng.uniform(-170.0, -30.0, (200, 7))
    sd = rng.uniform(0.0, 9.0, (1, 7))
    np.testing.assert_array_equal(expected_rate(mu, sd, RADIO, order), expected_rate_reference(mu, sd, RADIO, order))
