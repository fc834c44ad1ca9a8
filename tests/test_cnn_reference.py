"""The Q-networks against an independent numpy reference: the weights read out by name, the layers written
out by hand (valid cross-correlation, ReLU, flatten in (channel, row, column) order, dense layers).

``MapQNetwork`` (agents/cnn.py): per branch (local map, then global map) ``conv_layers`` valid convolutions
each followed by a ReLU, flattened; one dense layer on [local features, global features, scalars], a ReLU,
then ``hidden[1:]`` dense layers each followed by a ReLU, then a dense layer to one value per action.
``QNetwork`` (agents/networks.py): dense + ReLU per hidden layer, then a dense layer. Dropping, reordering or
replacing any layer, activation or pooling (the global map's block mean, agents/map_obs.py) changes the
outputs compared here. Each test names in a comment the one-line bugs it was checked to catch.
"""

import json

import numpy as np
import pytest
import torch

from skyharvest.agents.cnn import MapQNetwork
from skyharvest.agents.dqn import DQNAgent
from skyharvest.agents.map_obs import MapObservation
from skyharvest.agents.networks import QNetwork
from skyharvest.scenario import scenario_from_dict
from skyharvest.settings import DQNConfig


def conv_valid(x, w, b):
    """(N, C, H, W) * (K, C, kh, kw) -> (N, K, H - kh + 1, W - kw + 1): cross-correlation, no padding."""
    win = np.lib.stride_tricks.sliding_window_view(x, w.shape[2:], axis=(2, 3))  # (N, C, H', W', kh, kw)
    return np.einsum("nchwij,kcij->nkhw", win, w) + b[None, :, None, None]


def relu(x):
    return np.maximum(x, 0.0)


def dense(x, w, b):
    return x @ w.T + b


def reference_map_q(sd, local, global_, obs, conv_layers, n_dense):
    """Q-values of rows [cell, scalars...] from the state_dict ``sd`` (numpy float64), layer by layer."""
    p = {k: v.detach().double().numpy() for k, v in sd.items()}
    out = []
    for row in np.asarray(obs, dtype=np.float64):
        cell, scalars = int(row[0]), row[1:]
        feats = []
        for name, maps in (("local", local), ("global", global_)):
            x = np.asarray(maps, np.float64)[cell][None]
            for layer in range(conv_layers):  # Sequential: conv at 2 * layer, ReLU at 2 * layer + 1
                x = relu(conv_valid(x, p[f"branches.{name}.{2 * layer}.weight"], p[f"branches.{name}.{2 * layer}.bias"]))
            feats.append(x.reshape(-1))  # (channel, row, column) order
        h = relu(dense(np.concatenate(feats + [scalars]), p["first.weight"], p["first.bias"]))
        for k in range(n_dense - 1):  # head: ReLU at 0, then (Linear, ReLU) pairs, then the output Linear
            h = relu(dense(h, p[f"head.{2 * k + 1}.weight"], p[f"head.{2 * k + 1}.bias"]))
        out.append(dense(h, p[f"head.{2 * n_dense - 1}.weight"], p[f"head.{2 * n_dense - 1}.bias"]))
    return np.array(out)


def _maps(shape, seed):
    return np.random.default_rng(seed).random(shape).astype(np.float32)


# Rows with repeated states, both battery ends, and cell/battery pairs that a careless key would merge
# ((0, 1.0) vs (1, 0.0) under key cell + b; (3, 0.5) repeated).
OBS = np.array([[3, 0.5], [0, 1.0], [1, 0.0], [3, 0.5], [11, 0.0], [3, 0.25], [7, 1.0], [0, 0.0]], np.float32)


@pytest.mark.parametrize("conv_layers, hidden", [(2, (16, 12, 8)), (1, (10,)), (3, (9, 9))])
def test_map_network_matches_the_numpy_reference(conv_layers, hidden):
    # catches, in agents/cnn.py: `mods += [nn.Conv2d(c, kernels, kernel_size), nn.ReLU()]` -> without the ReLU or
    # with `nn.LeakyReLU(0.1)` / `nn.Tanh()`; the head's first ReLU (`layers, d = [nn.ReLU()], hidden[0]`) replaced by
    # nn.Identity(); `layers += [nn.Linear(d, units), nn.ReLU()]` -> without the ReLU; a ReLU after the output layer;
    # a 3 x 3 average pooling (stride 1, padding 1) inserted before the flatten; the bias of the first layer dropped (`F.linear(...,
    # w[:, :k])`); the branches concatenated in the other order; `obs[:, 0].double() * 3 + ...` -> `obs[:, 0].double()
    # + ...` (states merged); `per_cell[cell_of]` -> `per_cell[cell_of.flip(0)]`
    local = _maps((12, 3, 9, 8), 1)  # non-square maps: rows and columns cannot be confused
    glob = _maps((12, 3, 11, 10), 2)
    torch.manual_seed(0)
    net = MapQNetwork(torch.as_tensor(local), torch.as_tensor(glob), n_scalars=1, conv_layers=conv_layers,
                      conv_kernels=4, kernel_size=3, hidden=hidden)
    with torch.no_grad():
        q = net(torch.as_tensor(OBS)).double().numpy()
    ref = reference_map_q(net.state_dict(), local, glob, OBS, conv_layers, len(hidden))
    assert q.shape == (len(OBS), 5)
    np.testing.assert_allclose(q, ref, rtol=1e-4, atol=1e-5)
    assert np.ptp(ref, axis=0).min() > 1e-3  # the rows really differ (a constant output would not pass)


def test_map_network_reference_has_live_activations():
    """The comparison above is only sensitive to a dropped ReLU if some pre-activations are negative: checked."""
    local, glob = _maps((12, 3, 9, 8), 1), _maps((12, 3, 11, 10), 2)
    torch.manual_seed(0)
    net = MapQNetwork(torch.as_tensor(local), torch.as_tensor(glob), conv_layers=2, conv_kernels=4, kernel_size=3,
                      hidden=(16, 12, 8))
    p = {k: v.detach().double().numpy() for k, v in net.state_dict().items()}
    pre = conv_valid(local[:4].astype(np.float64), p["branches.local.0.weight"], p["branches.local.0.bias"])
    assert (pre < 0).mean() > 0.1 and (pre > 0).mean() > 0.1


def test_map_network_on_a_real_observation_with_pooled_global_maps(tmp_path):
    """End to end on an asymmetric 90 m x 50 m scene: the local crop and the g x g block-mean global map are
    rebuilt here from the layers by their definition, then fed to the numpy reference."""
    # catches: agents/map_obs.py global_maps `.mean(axis=(2, 4))` -> `.max(axis=(2, 4))` (pooling changed), `win =
    # padded[:, i : i + wx, j : j + wy]` -> `padded[:, i : i + wx, j + 1 : j + 1 + wy]` (window slipped one cell);
    # MapObservation `global_maps(maps, pad, global_scaling, min_global)` -> `(maps, pad, 1, min_global)` (no pooling);
    # _pad filling with zeros instead of the layers' pad values
    (tmp_path / "city.json").write_text(json.dumps({"name": "asym", "size": [90.0, 50.0], "buildings": [
        {"x_min": 50.0, "y_min": 10.0, "x_max": 70.0, "y_max": 25.0, "height": 20.0}]}))
    d = {"city": {"file": "city.json"},
         "uav": {"start": [20.0, 10.0], "end": [80.0, 40.0], "altitude": 30.0, "step": 10.0, "battery": 20.0,
                 "samples_per_step": 4},
         "channel": {"tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": 1.5,
                     "los": {"alpha": 2.27, "beta_db": -30.0, "sigma_db": 1.0},
                     "nlos": {"alpha": 3.64, "beta_db": -35.0, "sigma_db": 2.0}},
         "nodes": [{"position": [30.0, 17.0], "known": True}, {"position": [80.0, 5.0]}]}
    sc = scenario_from_dict(d, origin="asym", base=tmp_path)
    w = sc.world()
    mo = MapObservation(w, sc.city, ("buildings", "radio", "start"), local_size=5, global_scaling=3)
    nx, ny = mo.nx, mo.ny
    assert (nx, ny) == (10, 6)
    maps, pad = mo.maps.astype(np.float64), mo.pad

    def at(c, i, j):
        return maps[c, i, j] if 0 <= i < nx and 0 <= j < ny else float(pad[c])

    gx, gy = mo.global_.shape[2:]
    assert (gx, gy) == (7, 5)  # 3-cell blocks: (10 - 1 - 1) / 3 -> 3 blocks each side in x, (6 - 2) / 3 -> 2 in y
    local = np.array([[[[at(c, i + u, j + v) for v in range(-2, 3)] for u in range(-2, 3)] for c in range(3)]
                      for i in range(nx) for j in range(ny)])
    glob = np.array([[[[np.mean([at(c, i + 3 * a + u, j + 3 * b + v) for u in (-1, 0, 1) for v in (-1, 0, 1)])
                        for b in range(-(gy // 2), gy // 2 + 1)] for a in range(-(gx // 2), gx // 2 + 1)]
                      for c in range(3)] for i in range(nx) for j in range(ny)])
    np.testing.assert_allclose(mo.local, local, atol=1e-6)
    np.testing.assert_allclose(mo.global_, glob, atol=1e-6)
    torch.manual_seed(1)
    net = MapQNetwork(torch.as_tensor(mo.local), torch.as_tensor(mo.global_), conv_layers=2, conv_kernels=4,
                      kernel_size=3, hidden=(12, 8))
    xs = np.array([0.0, 60.0, 90.0, 20.0, 40.0])
    ys = np.array([0.0, 20.0, 50.0, 10.0, 30.0])
    obs = mo(np.column_stack([xs / 90.0, ys / 50.0, [1.0, 0.5, 0.0, 0.25, 0.75]]))
    np.testing.assert_array_equal(obs[:, 0], [0, 38, 59, 13, 27])  # i * 6 + j
    with torch.no_grad():
        q = net(torch.as_tensor(obs)).double().numpy()
    np.testing.assert_allclose(q, reference_map_q(net.state_dict(), local, glob, obs, 2, 2), rtol=1e-4, atol=1e-5)


def reference_mlp(sd, x, n_hidden):
    p = {k: v.detach().double().numpy() for k, v in sd.items()}
    h = np.asarray(x, np.float64)
    for k in range(n_hidden):
        h = relu(dense(h, p[f"net.{2 * k}.weight"], p[f"net.{2 * k}.bias"]))
    return dense(h, p[f"net.{2 * n_hidden}.weight"], p[f"net.{2 * n_hidden}.bias"])


@pytest.mark.parametrize("hidden", [(7, 6), (5,), (4, 6, 3)])
def test_dqn_mlp_matches_the_numpy_reference(hidden):
    # catches, in agents/networks.py: `layers += [nn.Linear(d, h), nn.ReLU()]` -> without the ReLU or with
    # `nn.Tanh()` / nn.Identity(); `layers.append(nn.Linear(d, n_actions))` followed by a ReLU
    torch.manual_seed(4)
    net = QNetwork(3, 5, hidden)
    x = np.random.default_rng(0).uniform(-1.0, 1.0, (16, 3)).astype(np.float32)
    with torch.no_grad():
        q = net(torch.as_tensor(x)).numpy()
    ref = reference_mlp(net.state_dict(), x, len(hidden))
    np.testing.assert_allclose(q, ref, rtol=1e-5, atol=1e-6)
    assert (ref < 0).any() and (ref > 0).any()  # a ReLU after the output layer would zero the negatives


def test_dqn_agent_builds_its_mlp_from_the_hidden_setting():
    # catches: agents/dqn.py `QNetwork(obs_dim, n_actions, cfg.hidden)` -> `QNetwork(obs_dim, n_actions)` (the
    # setting ignored: the default is 2 x 120)
    hidden = (7, 6)
    agent = DQNAgent(3, DQNConfig(hidden=hidden), seed=4)
    for net in (agent.q, agent.q_target):
        shapes = [tuple(v.shape) for k, v in net.state_dict().items() if k.endswith("weight")]
        assert shapes == [(7, 3), (6, 7), (5, 6)]
    x = np.random.default_rng(0).uniform(-1.0, 1.0, (16, 3)).astype(np.float32)
    np.testing.assert_allclose(agent.q_values(x), reference_mlp(agent.q.state_dict(), x, 2), rtol=1e-5, atol=1e-6)


def test_plain_q_network_layers_by_hand():
    """A 2 -> 2 -> 1 network with hand-set weights: Q = w2 . relu(W1 x + b1) + b2, computed on paper."""
    # catches: agents/networks.py a dropped ReLU (1.5 instead of 2.0) or a ReLU after the output layer (0 for x2)
    net = QNetwork(2, 1, hidden=(2,))
    with torch.no_grad():
        net.net[0].weight.copy_(torch.tensor([[1.0, -1.0], [2.0, 1.0]]))
        net.net[0].bias.copy_(torch.tensor([0.5, -1.0]))
        net.net[2].weight.copy_(torch.tensor([[1.0, -0.5]]))
        net.net[2].bias.copy_(torch.tensor([0.25]))
        x = torch.tensor([[1.0, 2.0], [0.0, 3.0]])
        # row 1: W1 x + b1 = (-0.5, 3.0) -> relu (0, 3) -> -1.5 + 0.25 = -1.25
        # row 2: (-2.5, 2.0) -> (0, 2) -> -1.0 + 0.25 = -0.75
        np.testing.assert_allclose(net(x).numpy().ravel(), [-1.25, -0.75])


def test_map_network_with_two_scalars_tells_rows_apart_by_every_scalar():
    """With more than one scalar input, rows sharing the cell and the first scalar but not the second are
    different states: each gets its own Q-values (the numpy reference, row by row), in a batch of any size."""
    # catches: agents/cnn.py `if obs.shape[-1] == 2:` -> `obs.shape[-2] == 2` (a batch of two rows) or `== 3`:
    # the cell * 3 + b key, which ignores the second scalar, used for [cell, b, s] rows (rows merged)
    local, glob = _maps((6, 2, 7, 6), 5), _maps((6, 2, 8, 7), 6)
    torch.manual_seed(2)
    net = MapQNetwork(torch.as_tensor(local), torch.as_tensor(glob), n_scalars=2, conv_layers=1, conv_kernels=3,
                      kernel_size=3, hidden=(10, 6))
    obs = np.array([[2, 0.5, 0.0], [2, 0.5, 1.0], [4, 0.25, 0.75], [2, 0.5, 0.0], [4, 0.25, -0.5]], np.float32)
    ref = reference_map_q(net.state_dict(), local, glob, obs, 1, 2)
    for n in range(1, len(obs) + 1):  # the batch size must not matter
        with torch.no_grad():
            q = net(torch.as_tensor(obs[:n])).double().numpy()
        np.testing.assert_allclose(q, ref[:n], rtol=1e-4, atol=1e-5)
    assert np.abs(ref[0] - ref[1]).max() > 1e-3 and np.abs(ref[2] - ref[4]).max() > 1e-3  # the rows do differ


def test_plain_q_network_defaults_are_the_papers_network():
    """QNetwork(obs_dim) alone is the README's network: 71 -> 120 -> 120 -> 5, 23,765 parameters (counted by hand:
    71*120+120 + 120*120+120 + 120*5+5), one output per action of the MDP, as DQNConfig's default hidden layers."""
    # catches: agents/networks.py `n_actions: int = 5` -> `6`, `hidden = (120, 120)` -> `(121, 120)`
    from skyharvest import mdp

    net = QNetwork(71)
    assert sum(p.numel() for p in net.parameters()) == 23_765
    shapes = [tuple(v.shape) for k, v in net.state_dict().items() if k.endswith("weight")]
    assert shapes == [(120, 71), (120, 120), (mdp.N_ACTIONS, 120)] and DQNConfig().hidden == (120, 120)
    assert mdp.N_ACTIONS == 5
