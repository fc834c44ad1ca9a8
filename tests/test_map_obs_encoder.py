"""The map-based baseline's encoder (``MapObsEncoder``, as it is now) against a hand-built radio map.

The tiny scenario's lattice is 4 x 4 (x, y in {0, 50, 100, 150}); the map R[I, J] = 1 + 4 I + J (I = x/50,
J = y/50) is not symmetric, so a transposed crop shows, and the hover column is the only one that may
enter (the others hold 100).
"""

from types import SimpleNamespace

import numpy as np
import pytest

from skyharvest.agents.features import ObsEncoder
from skyharvest.agents.map_features import MapObsEncoder

R = np.arange(1.0, 17.0).reshape(4, 4)  # R[I, J], max 16


@pytest.fixture(scope="module")
def encoder(tiny):
    world = tiny.world()
    assert world.lattice.shape == (4, 4)
    step_data = np.full((16, 5), 100.0)
    step_data[:, 0] = R.ravel()  # lattice index p = I * 4 + J
    truth = SimpleNamespace(lattice=world.lattice, step_data=step_data)
    return MapObsEncoder(truth, ObsEncoder(world, "onehot"), crop=3, coarse=(2, 2)), world


def _obs(world, x, y, b_half):
    lx, ly = world.city.size
    return np.array([x / lx, y / ly, b_half / world.battery_half], np.float32)


@pytest.mark.parametrize("x, y, local", [
    (0.0, 0.0, [[0, 0, 0], [0, 1, 2], [0, 5, 6]]),  # corner: zeros outside the map
    (100.0, 50.0, [[5, 6, 7], [9, 10, 11], [13, 14, 15]]),
    (150.0, 150.0, [[11, 12, 0], [15, 16, 0], [0, 0, 0]]),
    (50.0, 150.0, [[3, 4, 0], [7, 8, 0], [11, 12, 0]]),
])
def test_local_crop_global_view_and_base(encoder, x, y, local):
    enc, world = encoder
    f = enc(_obs(world, x, y, 5))
    base = 4 + 4 + 1
    assert enc.dim == base + 9 + 4 and f.shape == (enc.dim,)
    onehot = np.zeros(base, np.float32)
    onehot[int(x // 50)] = onehot[4 + int(y // 50)] = 1.0
    onehot[-1] = 5 / world.battery_half
    np.testing.assert_allclose(f[:base], onehot, rtol=1e-6)
    np.testing.assert_allclose(f[base:base + 9], np.array(local, float).ravel() / 16, rtol=1e-6)
    # block means over I in {0,1}/{2,3} and J in {0,1}/{2,3}, in the order (I-block, J-block)
    np.testing.assert_allclose(f[base + 9:], np.array([3.5, 5.5, 11.5, 13.5]) / 16, rtol=1e-6)


def test_batches_and_odd_crop(encoder, tiny):
    enc, world = encoder
    batch = np.stack([_obs(world, 0, 0, 1), _obs(world, 100, 50, 2)])
    out = enc(batch[None])
    assert out.shape == (1, 2, enc.dim)
    np.testing.assert_array_equal(out[0, 1], enc(batch[1]))
    with pytest.raises(ValueError, match="odd"):
        MapObsEncoder(SimpleNamespace(lattice=world.lattice, step_data=np.ones((16, 5))), ObsEncoder(world), crop=4)


def test_map_of_the_true_world_is_its_hover_data(tiny):
    world = tiny.world()
    enc = MapObsEncoder(world, ObsEncoder(world, "raw"), crop=1, coarse=(1, 1))
    hover = world.step_data[:, 0]
    np.testing.assert_allclose(enc.local[:, 0], hover / hover.max(), rtol=1e-6)
    assert enc.global_view[0] == pytest.approx(hover.mean() / hover.max(), rel=1e-6)
