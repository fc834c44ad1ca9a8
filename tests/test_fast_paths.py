"""The fast paths of learned and posterior-sampled worlds against their slow references: the interpolated
expected rate against the quadrature (within its stated bound), and a world that reuses another's LoS
columns against one traced from scratch and against the slab-test oracle."""

import numpy as np
import pytest

from skyharvest.channel import (INTERPOLATION_STEP_DB, Radio, expected_rate, expected_rate_interpolated,
                                expected_rate_reference)
from skyharvest.geometry import los_reference
from skyharvest.scenario import load_scenario
from skyharvest.world import World

BOUND = 5.2e-9  # channel.expected_rate_interpolated: step^4 / 384 * k^4 / (8 ln 2) at 0.25 dB


def test_interpolated_rate_is_within_its_bound_of_the_quadrature():
    # catches: a Hermite basis term with a wrong sign or power, slopes not scaled by the knot step, a knot
    # index off by one (each an error of 1e-3 or more), one sigma's knots used for another's links
    radio = Radio(23.0, -85.0)  # not the paper's budget: the SNR offset must be taken from `radio`
    rng = np.random.default_rng(5)
    mu = rng.uniform(-170.0, -20.0, 30_000)  # rates from ~0 to the linear regime
    mu[:3] = [-170.0, -20.0, -97.123]
    sd = np.where(rng.random(mu.size) < 0.4, 1.4142135623730951, 3.1)
    exact = expected_rate_reference(mu, sd, radio)
    fast = expected_rate_interpolated(mu, sd, radio)
    assert np.abs(fast - exact).max() <= BOUND
    assert np.abs(fast - exact).max() > 0  # interpolated indeed (an exact fallback would pass trivially)
    assert np.abs(expected_rate_interpolated(mu, sd, radio, step_db=2.0) - exact).max() > 1e-6  # the step is used


def test_interpolation_falls_back_to_the_quadrature_where_it_would_not_pay():
    radio = Radio(20.0, -80.0)
    rng = np.random.default_rng(2)
    small = rng.uniform(-140.0, -40.0, 100)
    assert np.array_equal(expected_rate_interpolated(small, 2.0, radio), expected_rate(small, 2.0, radio))
    many_sigmas = rng.uniform(0.5, 4.0, 5000)
    mu = rng.uniform(-140.0, -40.0, 5000)
    assert np.array_equal(expected_rate_interpolated(mu, many_sigmas, radio), expected_rate(mu, many_sigmas, radio))
    with pytest.raises(ValueError, match="step_db"):
        expected_rate_interpolated(mu, 2.0, radio, step_db=0.0)
    assert INTERPOLATION_STEP_DB == 0.25


@pytest.fixture(scope="module")
def fine():
    return load_scenario("paper-fine")  # 31 x 41 lattice: not square, so a transposed table cannot pass


def test_a_world_lending_its_los_gives_the_flags_of_one_traced_from_scratch(fine):
    # catches: copying the base's column for a moved node (`!=` -> `==` in World._los), tracing the moved
    # nodes into the wrong columns, or lending across different lattices
    base = World.from_scenario(fine, uav_map=True)
    moved = fine.nodes_xy.copy()
    moved[[3, 8]] += [[37.0, -11.0], [-23.0, 41.0]]
    reused = World.from_scenario(fine, nodes_xy=moved, uav_map=True, base=base)
    fresh = World.from_scenario(fine, nodes_xy=moved, uav_map=True)
    assert np.array_equal(reused.los, fresh.los)
    assert not np.array_equal(reused.los[:, [3, 8]], base.los[:, [3, 8]])  # the moved nodes' flags did change
    # and against the slab-test oracle on a sample of links of the moved and of an unmoved node
    rng = np.random.default_rng(0)
    rows = rng.choice(len(reused.points_xy), 400, replace=False)
    for k in (3, 8, 1):
        a = np.column_stack([reused.points_xy[rows], np.full(len(rows), fine.uav.altitude)])
        b = np.tile([*moved[k], fine.node_height], (len(rows), 1))
        assert np.array_equal(reused.los[rows, k], los_reference(fine.uav_city.boxes, a, b))
    other = World.from_scenario(load_scenario("paper"), uav_map=True)  # another lattice: not lent from
    assert np.array_equal(World.from_scenario(fine, nodes_xy=moved, uav_map=True, base=other).los, fresh.los)


def test_interpolated_worlds_plan_like_exact_ones(fine):
    # the learned world's step data within the bound of the exact quadrature's (the DP reads nothing else)
    exact = World.from_scenario(fine, uav_map=True)
    fast = World.from_scenario(fine, uav_map=True, rates="interpolated")
    assert np.abs(fast.expected_rate - exact.expected_rate).max() <= BOUND
    assert np.abs(fast.step_data - exact.step_data).max() <= BOUND
    with pytest.raises(ValueError, match="rates"):
        World.from_scenario(fine, rates="fast")
