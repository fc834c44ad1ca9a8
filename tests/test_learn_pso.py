"""Our PSO on textbook functions: shifted sphere and shifted Rastrigin in 2D, seeding, bounds, constraints."""

import numpy as np
import pytest

from skyharvest.learn.pso import PSOConfig, pso

SHIFT = np.array([1.7, -2.3])
LO, HI = np.array([-5.12, -5.12]), np.array([5.12, 5.12])


def sphere(x):
    return ((x - SHIFT) ** 2).sum(axis=1)


def rastrigin(x):
    z = x - SHIFT
    return 20.0 + (z**2 - 10.0 * np.cos(2 * np.pi * z)).sum(axis=1)


def test_shifted_sphere():
    res = pso(sphere, LO, HI, np.random.default_rng(0), PSOConfig(n_particles=20, iterations=100))
    np.testing.assert_allclose(res.x, SHIFT, atol=1e-4)
    assert res.f < 1e-8
    assert res.evaluations == 20 * 101
    assert all(b <= a for a, b in zip(res.history, res.history[1:]))  # the best never gets worse


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shifted_rastrigin_global_minimum(seed):
    # many local minima one unit apart; the global one (value 0) is at SHIFT
    res = pso(rastrigin, LO, HI, np.random.default_rng(seed), PSOConfig(n_particles=60, iterations=200))
    np.testing.assert_allclose(res.x, SHIFT, atol=1e-3)
    assert res.f < 1e-5


def test_same_seed_same_result_and_seed_matters():
    cfg = PSOConfig(n_particles=15, iterations=30)
    a = pso(rastrigin, LO, HI, np.random.default_rng(7), cfg)
    b = pso(rastrigin, LO, HI, np.random.default_rng(7), cfg)
    c = pso(rastrigin, LO, HI, np.random.default_rng(8), cfg)
    assert a.x.tobytes() == b.x.tobytes() and a.history == b.history
    assert a.history != c.history


def test_bounds_respected_and_patience_stops():
    seen = []

    def f(x):
        seen.append(x.copy())
        return ((x - np.array([10.0, 10.0])) ** 2).sum(axis=1)  # minimum outside the box: ends on the corner

    res = pso(f, LO, HI, np.random.default_rng(0), PSOConfig(n_particles=10, iterations=500, patience=20))
    allx = np.concatenate(seen)
    assert np.all(allx >= LO) and np.all(allx <= HI)
    np.testing.assert_allclose(res.x, HI, atol=1e-9)
    assert res.iterations < 500  # stopped by patience once stuck on the corner


def test_constraint_hook_keeps_every_evaluation_feasible():
    # forbidden disc of radius 1 around the sphere's minimum: the best feasible points lie on its rim
    center = SHIFT

    def project(new, old):
        d = np.linalg.norm(new - center, axis=1)
        out = new.copy()
        inside = d < 1.0
        out[inside] = old[inside]  # infeasible: stay where it was (old is feasible)
        return out

    seen = []

    def f(x):
        seen.append(x.copy())
        return sphere(x)

    init = np.tile([[-4.0, 4.0]], (12, 1)) + np.random.default_rng(1).normal(0, 0.1, (12, 2))
    res = pso(f, LO, HI, np.random.default_rng(3), PSOConfig(n_particles=12, iterations=80), init=init,
              constraint=project)
    allx = np.concatenate(seen)
    assert np.all(np.linalg.norm(allx - center, axis=1) >= 1.0)
    assert np.linalg.norm(res.x - center) == pytest.approx(1.0, abs=0.05)


def test_init_positions_are_used():
    start = np.array([[3.0, 3.0]])
    first = []

    def f(x):
        if not first:
            first.append(x.copy())
        return sphere(x)

    pso(f, LO, HI, np.random.default_rng(0), PSOConfig(n_particles=5, iterations=1), init=start)
    np.testing.assert_array_equal(first[0][0], start[0])


def test_bad_configuration():
    with pytest.raises(ValueError):
        PSOConfig(n_particles=0)
    with pytest.raises(ValueError):
        pso(sphere, HI, LO, np.random.default_rng(0))


def test_default_swarm_is_40_particles_for_60_iterations():
    """PSOConfig's defaults: 40 particles, 60 iterations, no early stop: 40 x (1 + 60) evaluations."""
    sizes = []

    def f(x):
        sizes.append(len(x))
        return sphere(x)

    res = pso(f, LO, HI, np.random.default_rng(0))
    assert sizes == [40] * 61 and res.evaluations == 40 * 61 and res.iterations == 60


def test_a_particle_that_leaves_the_box_stops_at_its_wall():
    """A step that would leave the box is clipped to the wall and that velocity component zeroed: with no
    pull (cognitive = social = 0) and inertia 1, a particle moves in a straight line at its starting
    velocity until a coordinate reaches a wall, and that coordinate stays on the wall from then on."""
    seen = []

    def f(x):
        seen.append(x.copy())
        return np.zeros(len(x))

    cfg = PSOConfig(n_particles=8, iterations=12, inertia=1.0, cognitive=0.0, social=0.0)
    pso(f, LO, HI, np.random.default_rng(1), cfg)
    path = np.stack(seen)  # (13, 8, 2)
    steps = np.diff(path, axis=0)
    on_wall = (path == LO) | (path == HI)
    assert on_wall[-1].any(axis=1).all()  # 12 steps of up to 0.2 x 10.24 m: every particle met a wall
    for t in range(1, len(path) - 1):
        stays = on_wall[t]
        np.testing.assert_array_equal(steps[t][stays], 0.0)  # a coordinate on a wall does not leave it
        free = ~on_wall[t + 1] & ~on_wall[t]
        np.testing.assert_allclose(steps[t][free], steps[0][free])  # elsewhere: the starting velocity
