"""The MDP step and observation (docs/model.md section 6) against a lattice enumerated by hand."""

import numpy as np
import pytest

from skyharvest import mdp, world
from skyharvest.mdp import ACTION_NAMES, ACTIONS, COST_HALF, N_ACTIONS, Action
from skyharvest.world import Lattice

# A 25 m x 12 m map, step 10, start (12, 1): x in {2, 12, 22}, y in {1, 11}; a 3 x 2 lattice whose start is
# in the bottom row's middle, not at the origin. Indices p = 2 * i + j (x-major):
#   p1 (2, 11)   p3 (12, 11)   p5 (22, 11)
#   p0 (2, 1)    p2 (12, 1)    p4 (22, 1)
SIZE = (25.0, 12.0)
POSITIONS = [(2, 1), (2, 11), (12, 1), (12, 11), (22, 1), (22, 11)]
# Next index after (hover, right +x, left -x, up +y, down -y); -1 leaves the map.
NEXT = {
    0: (0, 2, -1, 1, -1),
    1: (1, 3, -1, -1, 0),
    2: (2, 4, 0, 3, -1),
    3: (3, 5, 1, -1, 2),
    4: (4, -1, 2, 5, -1),
    5: (5, -1, 3, -1, 4),
}


@pytest.fixture(scope="module")
def lat():
    return Lattice((12.0, 1.0), (22.0, 11.0), 10.0, SIZE)


def test_the_hand_lattice_is_the_lattice(lat):
    assert lat.shape == (3, 2) and lat.start_index == 2 and lat.end_index == 5
    np.testing.assert_array_equal(lat.positions, POSITIONS)


def test_actions_in_the_order_of_the_model():
    assert [int(a) for a in Action] == [0, 1, 2, 3, 4] and N_ACTIONS == 5
    assert [a.name for a in Action] == ["HOVER", "RIGHT", "LEFT", "UP", "DOWN"]
    assert ACTION_NAMES == ("hover", "right", "left", "up", "down")
    assert ACTIONS.tolist() == [[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]]
    assert COST_HALF.tolist() == [1, 2, 2, 2, 2]  # hover 0.5, a move 1
    assert mdp.HOVER == 0 and type(mdp.HOVER) is int
    with pytest.raises(ValueError):
        COST_HALF[0] = 0  # shared read-only tables


def test_world_reexports_the_same_constants():
    assert world.ACTIONS is ACTIONS and world.COST_HALF is COST_HALF
    assert world.ACTION_NAMES is ACTION_NAMES and world.HOVER == mdp.HOVER


@pytest.mark.parametrize("p", range(6))
@pytest.mark.parametrize("a", range(5))
def test_step_every_position_and_action(lat, p, a):
    nxt, nb = mdp.step(lat, p, 7, a)
    assert (nxt, nb) == (NEXT[p][a], 6 if a == 0 else 5)
    assert type(nxt) is int and type(nb) is int


def test_step_by_name_and_off_the_map(lat):
    assert mdp.step(lat, 2, 4, Action.HOVER) == (2, 3)  # hovering stays and costs one half unit
    assert mdp.step(lat, 2, 4, Action.RIGHT) == (4, 2)
    assert mdp.step(lat, 2, 4, Action.UP) == (3, 2)
    assert mdp.step(lat, 2, 4, Action.DOWN) == (-1, 2)  # below the bottom row
    assert mdp.step(lat, 4, 4, Action.RIGHT) == (-1, 2)  # past the right border
    assert mdp.step(lat, 1, 2, Action.LEFT) == (-1, 0)


def test_step_on_arrays_agrees_with_scalars(lat):
    p, a = np.meshgrid(np.arange(6), np.arange(5), indexing="ij")
    b = np.full(p.shape, 9) + p  # batteries differ per element
    nxt, nb = mdp.step(lat, p, b, a)
    assert nxt.shape == nb.shape == (6, 5) and nxt.dtype.kind == nb.dtype.kind == "i"
    np.testing.assert_array_equal(nxt, [NEXT[i] for i in range(6)])
    np.testing.assert_array_equal(nb, b - np.where(a == 0, 1, 2))
    for i in range(6):
        for k in range(5):
            assert mdp.step(lat, i, int(b[i, k]), k) == (nxt[i, k], nb[i, k])
    # one action for many positions, one battery for all (the planner's form)
    nxt1, nb1 = mdp.step(lat, np.array([0, 3, 4]), 5, 1)
    np.testing.assert_array_equal(nxt1, [2, 5, -1])
    assert nb1 == 3


def test_observation_on_a_non_square_map(lat):
    xy = mdp.position_obs(lat.positions, SIZE)
    assert xy.dtype == np.float32 and xy.shape == (6, 2)
    np.testing.assert_array_equal(xy, np.array([[2 / 25, 1 / 12], [2 / 25, 11 / 12], [12 / 25, 1 / 12],
                                                [12 / 25, 11 / 12], [22 / 25, 1 / 12], [22 / 25, 11 / 12]],
                                               dtype=np.float32))
    o = mdp.observation(xy, 3, 7, 8)
    assert o.dtype == np.float32 and o.shape == (3,)
    np.testing.assert_array_equal(o, np.array([12 / 25, 11 / 12, 7 / 8], dtype=np.float32))


def test_observation_on_arrays_agrees_with_scalars(lat):
    xy = mdp.position_obs(lat.positions, SIZE)
    p, b = np.array([[0, 5], [2, 3]]), np.array([[8, 1], [0, 4]])
    o = mdp.observation(xy, p, b, 8)
    assert o.dtype == np.float32 and o.shape == (2, 2, 3)
    for idx in np.ndindex(p.shape):
        np.testing.assert_array_equal(o[idx], mdp.observation(xy, int(p[idx]), int(b[idx]), 8))
    np.testing.assert_array_equal(o[1, 0], np.array([12 / 25, 1 / 12, 0.0], dtype=np.float32))
    # many positions, one battery
    np.testing.assert_array_equal(mdp.observation(xy, np.arange(6), 4, 8)[:, 2], np.full(6, 0.5, np.float32))
