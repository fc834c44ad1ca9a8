"""The map-based agent (Bayerlein et al. 2020 on our lattice): map layers, centred local and pooled global
maps, the conv Q-network, double-DQN targets, soft updates, Boltzmann exploration, learning on a tiny map."""

import numpy as np
import pytest
import torch
from torch import nn

from skyharvest.agents.cnn import MapQNetwork
from skyharvest.settings import DQNConfig, MapDQNConfig, TrainConfig, load_settings, settings_to_toml
from skyharvest.agents.dqn import DQNAgent
from skyharvest.agents.map_obs import (MapObservation, building_summary, global_maps, global_shape, local_maps,
                                       map_layers)
from skyharvest.agents.train import train
from skyharvest.city import City
from skyharvest.errors import SkyharvestError
from skyharvest.scenario import scenario_from_dict
from skyharvest.vector_env import obs_of

from conftest import tiny_scenario_dict

# A hand-built 3 x 4 map with two layers: layer 0 (obstacle-like, pad 1) holds 10 i + j, layer 1 (pad 0)
# holds -(10 i + j) - 1, so every cell and every padded cell is told apart.
M = np.stack([np.add.outer(10 * np.arange(3), np.arange(4)), -np.add.outer(10 * np.arange(3), np.arange(4)) - 1])
M = M.astype(np.float32)
PAD = np.array([1.0, 0.0], np.float32)


def _value(c, i, j):
    return M[c, i, j] if 0 <= i < 3 and 0 <= j < 4 else PAD[c]


def test_local_map_is_centred_and_padded_outside_the_map():
    loc = local_maps(M, PAD, 3)
    assert loc.shape == (12, 2, 3, 3)
    # cell (0, 0), p = 0: row -1 and column -1 are outside the map
    np.testing.assert_array_equal(loc[0, 0], [[1, 1, 1], [1, 0, 1], [1, 10, 11]])
    np.testing.assert_array_equal(loc[0, 1], [[0, 0, 0], [0, -1, -2], [0, -11, -12]])
    # cell (1, 2), p = 1 * 4 + 2: fully inside
    np.testing.assert_array_equal(loc[6, 0], [[1, 2, 3], [11, 12, 13], [21, 22, 23]])
    # every entry, against the definition
    for i in range(3):
        for j in range(4):
            for c in range(2):
                want = [[_value(c, i + u - 1, j + v - 1) for v in range(3)] for u in range(3)]
                np.testing.assert_array_equal(loc[i * 4 + j, c], want)


def test_global_map_pools_centred_blocks_with_the_uav_in_the_centre_block():
    assert global_shape(3, 4, 3) == (3, 3)  # 3 x 3 blocks of 3 x 3 cells cover the map from any cell
    assert global_shape(13, 17, 3) == (9, 11)  # the paper lattice
    assert global_shape(13, 17, 1) == (25, 33)  # g = 1: the full centred map, 2n - 1 cells
    glob = global_maps(M, PAD, 3)
    assert glob.shape == (12, 2, 3, 3)
    # cell (0, 0): the centre block is cells i, j in {-1, 0, 1}: four map cells and five pads
    assert glob[0, 0, 1, 1] == pytest.approx((0 + 1 + 10 + 11 + 5 * 1) / 9)
    assert glob[0, 1, 1, 1] == pytest.approx((-1 - 2 - 11 - 12) / 9)
    # cell (0, 0), block (+1, +1): cells i in {2, 3, 4}, j in {2, 3, 4}: (2,2), (2,3) inside
    assert glob[0, 0, 2, 2] == pytest.approx((22 + 23 + 7 * 1) / 9)
    # the corner block away from the map is all padding
    assert glob[0, 0, 0, 0] == pytest.approx(1.0) and glob[0, 1, 0, 0] == pytest.approx(0.0)
    # every entry, against the definition
    for i in range(3):
        for j in range(4):
            for c in range(2):
                for a in range(3):
                    for b in range(3):
                        cells = [_value(c, i + 3 * (a - 1) + u, j + 3 * (b - 1) + v) for u in (-1, 0, 1) for v in (-1, 0, 1)]
                        assert glob[i * 4 + j, c, a, b] == pytest.approx(np.mean(cells))
    assert np.array_equal(global_maps(M, PAD, 1)[6], np.stack([[[_value(c, 1 + u, 2 + v) for v in range(-3, 4)]
                                                                for u in range(-2, 3)] for c in range(2)]))
    with pytest.raises(ValueError):
        global_maps(M, PAD, 2)  # an even block has no centre block


def test_building_summary_by_hand():
    city = City("hand", (100.0, 100.0), np.array([[0, 0, 30, 50, 20.0], [20, 0, 40, 10, 35.0]]))
    cover, mean_h = building_summary(city, np.array([[50.0, 50.0], [0.0, 0.0], [100.0, 100.0]]), 50.0)
    # cell [25, 75]^2 meets box 1 on [25, 30] x [25, 50]: 125 of 2500 m^2
    assert cover[0] == pytest.approx(125 / 2500) and mean_h[0] == pytest.approx(125 * 20 / 2500)
    # cell [0, 25]^2 (clipped to the map): box 1 covers it all; box 2 overlaps on [20, 25] x [0, 10] at 35 m
    assert cover[1] == pytest.approx(1.0)
    assert mean_h[1] == pytest.approx((625 - 50) / 625 * 20 + 50 / 625 * 35)
    assert cover[2] == 0.0 and mean_h[2] == 0.0


def test_building_summary_against_dense_sampling(paper_world):
    lat, city = paper_world.lattice, paper_world.city
    pick = [0, 37, 100, 150, 220]
    cover, mean_h = building_summary(city, lat.positions[pick], lat.step)
    for k, p in enumerate(pick):
        cx, cy = lat.positions[p]
        xs = np.arange(max(cx - 25, 0) + 0.25, min(cx + 25, 600), 0.5)
        ys = np.arange(max(cy - 25, 0) + 0.25, min(cy + 25, 800), 0.5)
        pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
        assert cover[k] == pytest.approx(city.inside_building(pts).mean(), abs=0.01)
        b = city.boxes
        inside = ((pts[:, None, 0] > b[:, 0]) & (pts[:, None, 0] < b[:, 2]) & (pts[:, None, 1] > b[:, 1])
                  & (pts[:, None, 1] < b[:, 3]))
        assert mean_h[k] == pytest.approx(np.where(inside, b[:, 4], 0).max(axis=1).mean(), abs=0.3)


def test_layers_of_the_paper_world_sit_on_the_lattice_index(paper, paper_world):
    lat = paper_world.lattice
    maps, pad = map_layers(paper_world, paper.city, ("radio", "start", "end", "nfz"))
    nx, ny = lat.shape
    assert maps.shape == (4, nx, ny) and list(pad) == [0, 0, 0, 1]
    radio = paper_world.step_data[:, 0]
    np.testing.assert_allclose(maps[0].ravel(), radio / radio.max(), rtol=1e-6)
    i, j = np.unravel_index(int(np.argmax(maps[1])), (nx, ny))
    assert maps[1].sum() == 1 and np.allclose(lat.positions[i * ny + j], paper.uav.start)
    i, j = np.unravel_index(int(np.argmax(maps[2])), (nx, ny))
    assert maps[2].sum() == 1 and np.allclose(lat.positions[i * ny + j], paper.uav.end)
    assert not maps[3].any()
    with pytest.raises(ValueError, match="unknown map layer"):
        map_layers(paper_world, paper.city, ("radio", "roads"))


def test_observation_decodes_the_cell_and_centres_its_maps(paper, paper_world):
    mo = MapObservation(paper_world, paper.city, ("radio", "start"), local_size=5, global_scaling=3)
    lat = paper_world.lattice
    pos = lat.positions
    obs_xy = np.column_stack([pos[:, 0] / 600.0, pos[:, 1] / 800.0]).astype(np.float32)
    p = np.arange(lat.n)
    enc = mo(obs_of(obs_xy, p, np.full(lat.n, 7), paper_world.battery_half))
    np.testing.assert_array_equal(enc[:, 0], p)
    np.testing.assert_allclose(enc[:, 1], 7 / paper_world.battery_half)
    nx, ny = lat.shape
    for q in range(lat.n):
        i, j = divmod(q, ny)
        assert mo.local[q, 0, 2, 2] == mo.maps[0, i, j]  # the UAV's own cell is the centre
        # the centre block of the global map is the 3 x 3 mean around the UAV (pad 0 outside)
        block = [mo.maps[0, a, b] if 0 <= a < nx and 0 <= b < ny else 0.0
                 for a in range(i - 1, i + 2) for b in range(j - 1, j + 2)]
        assert mo.global_[q, 0, 4, 5] == pytest.approx(np.mean(block), abs=1e-6)


def _net(seed=0, hidden=(32, 32)):
    rng = np.random.default_rng(0)
    loc = torch.tensor(rng.random((12, 3, 5, 5)), dtype=torch.float32)
    glo = torch.tensor(rng.random((12, 3, 7, 7)), dtype=torch.float32)
    torch.manual_seed(seed)
    return MapQNetwork(loc, glo, conv_layers=2, conv_kernels=4, kernel_size=3, hidden=hidden)


def test_network_shape_determinism_and_the_per_cell_shortcut():
    net = _net()
    obs = torch.tensor([[3, 0.5], [0, 1.0], [3, 0.25], [11, 0.0]])
    q = net(obs)
    assert q.shape == (4, 5)
    assert torch.equal(q, net(obs)) and torch.equal(q, _net()(obs))  # same seed, same weights, same values
    assert not torch.equal(q, _net(seed=1)(obs))
    # the reference: conv features of every sample, concatenated with the battery, through plain layers
    feats = torch.cat([net.branches["local"](net.local_maps[obs[:, 0].long()]),
                       net.branches["global"](net.global_maps[obs[:, 0].long()])], dim=1)
    assert feats.shape[1] == net.n_map_features == 4 * 1 * 1 + 4 * 3 * 3  # local 5 -> 3 -> 1, global 7 -> 5 -> 3
    ref = net.head(net.first(torch.cat([feats, obs[:, 1:]], dim=1)))
    torch.testing.assert_close(q, ref, rtol=1e-5, atol=1e-6)
    assert q[0, 0] != q[2, 0]  # the battery enters
    # the maps are not weights: a state_dict holds learned parameters only, and reloads exactly
    sd = net.state_dict()
    assert not any("maps" in k for k in sd) and all(isinstance(v, torch.Tensor) for v in sd.values())
    other = _net(seed=5)
    other.load_state_dict(sd)
    assert torch.equal(other(obs), q)
    with pytest.raises(ValueError, match="too small"):
        MapQNetwork(torch.zeros(2, 1, 3, 3), None, conv_layers=2, kernel_size=3)


class TableQ(nn.Module):
    """Q(s, .) = table[s]: a network whose values a test sets by hand."""

    def __init__(self):
        super().__init__()
        self.table = nn.Parameter(torch.zeros(4, 5))

    def forward(self, obs):
        return self.table[obs[:, 0].long()]


def test_double_dqn_targets_by_hand():
    cfg = DQNConfig(gamma=0.5, double_dqn=True, lr=1e-3, grad_clip=0.0)
    agent = DQNAgent(1, cfg, seed=0, network=TableQ)
    with torch.no_grad():
        agent.q.table[:] = torch.tensor([[0, 2, 0, 0, 0], [1, 5, 2, 0, 0], [9, 0, 0, 0, 1], [0, 0, 0, 0, 0.]])
        agent.q_target.table[:] = torch.tensor([[0, 0, 0, 0, 0], [10, 3, 7, 0, 0], [4, 0, 0, 0, 6], [0, 0, 0, 0, 0.]])
    # s' = 1: online argmax 1 -> target 3 (plain DQN would bootstrap 10); s' = 2: argmax 0 -> 4; terminal: r
    reward, terminal = torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.0, 0.0, 1.0])
    y = agent.td_target(reward, torch.tensor([[1.0], [2.0], [1.0]]), terminal)
    torch.testing.assert_close(y, torch.tensor([1 + 0.5 * 3, 2 + 0.5 * 4, 3.0]))
    # the update's merged online pass uses the same targets: loss = mean((Q(s, a) - y)^2)
    batch = (np.array([[0.0], [0.0], [3.0]], np.float32), np.array([1, 0, 2]), reward.numpy(),
             np.array([[1.0], [2.0], [1.0]], np.float32), terminal.numpy())
    loss = agent.update(batch)
    assert loss == pytest.approx(((2 - 2.5) ** 2 + (0 - 4) ** 2 + (0 - 3) ** 2) / 3, rel=1e-6)


def test_soft_target_update_by_hand():
    cfg = DQNConfig(tau=0.25, lr=0.1, grad_clip=0.0)
    agent = DQNAgent(1, cfg, seed=0, network=TableQ)
    with torch.no_grad():
        agent.q_target.table.fill_(4.0)
    batch = (np.zeros((2, 1), np.float32), np.array([0, 1]), np.ones(2, np.float32), np.zeros((2, 1), np.float32),
             np.ones(2, np.float32))
    agent.update(batch)
    online = agent.q.table.detach()
    assert not torch.equal(online, torch.zeros(4, 5))
    torch.testing.assert_close(agent.q_target.table.detach(), 0.25 * online + 0.75 * 4.0)


def test_softmax_exploration_samples_the_boltzmann_distribution():
    cfg = DQNConfig(exploration="softmax", temperature=0.5)
    agent = DQNAgent(1, cfg, seed=3, network=TableQ)
    with torch.no_grad():
        agent.q.table[0] = torch.tensor([0.0, 1.0, 0.5, -1.0, 0.2])
    n = 40_000
    a = agent.act(np.zeros((n, 1), np.float32), eps=0.0)
    freq = np.bincount(a, minlength=5) / n
    p = np.exp(np.array([0.0, 1.0, 0.5, -1.0, 0.2]) / 0.5)
    np.testing.assert_allclose(freq, p / p.sum(), atol=0.01)


def test_map_dqn_config_toml_roundtrip_and_errors(tmp_path):
    cfg = TrainConfig(map_dqn=MapDQNConfig(layers=("radio", "end"), local_size=5, lr=1e-3, global_map=False))
    path = tmp_path / "c.toml"
    path.write_text(settings_to_toml(cfg))
    assert load_settings(path) == cfg
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    for bad, text in ((['layers = ["radio", "roads"]'], "map_dqn.layers"), (["local_size = 4"], "local_size"),
                      (["local_map = false", "global_map = false"], "needs local_map or global_map"),
                      (['exploration = "greedy"'], "exploration")):
        path.write_text("[map_dqn]\n" + "\n".join(bad) + "\n")
        with pytest.raises(SkyharvestError, match=text):
            load_settings(path)


TINY_MAP = {"map_dqn": {"hidden": [32, 32], "local_size": 3, "global_scaling": 1, "conv_layers": 1,
                        "conv_kernels": 4, "batch_size": 16, "learning_starts": 16, "lr": 1e-3,
                        "updates_per_step": 2, "temperature": 0.3}}


def test_map_agent_improves_on_a_tiny_scenario():
    sc = scenario_from_dict(tiny_scenario_dict(battery=6.0), origin="tiny6")
    res = train(sc, "map-dqn", 0, 30, TrainConfig.from_dict(TINY_MAP))
    scores = [c["score"] for c in res.curve]
    assert np.mean(scores[-10:]) > np.mean(scores[:10]) + 0.1
    assert min(scores[-10:]) >= 0.95


def test_deployed_network_is_the_one_flown_and_scored():
    from skyharvest.agents.context import RunContext
    from skyharvest.agents.registry import make_method

    sc = scenario_from_dict(tiny_scenario_dict(battery=6.0), origin="tiny6")
    flown = {}
    for deployed in ("target", "online"):
        cfg = TrainConfig.from_dict({"map_dqn": {**TINY_MAP["map_dqn"], "deployed": deployed}})
        runner = make_method("map-dqn", RunContext(sc, 0, cfg))
        before = runner.evaluation_actions()
        with torch.no_grad():  # the online network changes, the target network does not
            for p in runner.agent.q.parameters():
                p.add_(torch.randn_like(p) * 10)
        flown[deployed] = (before, runner.evaluation_actions(), runner.greedy_chosen())
    before, after, online = flown["target"]
    assert after == before and online != before
    before, after, online = flown["online"]
    assert after == online != before


def test_state_keys_never_collide_at_full_and_empty_battery():
    # cell p at b = 1 and cell p + 1 at b = 0 are different states: the per-state key must keep them apart
    # (a key of p + b would merge them)
    net = _net()
    obs = torch.tensor([[0, 1.0], [1, 0.0], [4, 1.0], [5, 0.0], [5, 1.0]])
    feats = torch.cat([net.branches["local"](net.local_maps[obs[:, 0].long()]),
                       net.branches["global"](net.global_maps[obs[:, 0].long()])], dim=1)
    ref = net.head(net.first(torch.cat([feats, obs[:, 1:]], dim=1)))
    torch.testing.assert_close(net(obs), ref, rtol=1e-5, atol=1e-6)


def test_default_map_agent_on_a_small_lattice_pads_its_global_map():
    from skyharvest.agents.context import RunContext
    from skyharvest.agents.registry import make_method

    assert global_shape(4, 4, 3) == (3, 3) and global_shape(4, 4, 3, min_blocks=5) == (5, 5)
    assert global_shape(13, 17, 3, min_blocks=5) == (9, 11)  # the paper lattice is wide enough already
    sc = scenario_from_dict(tiny_scenario_dict(battery=6.0), origin="tiny6")
    runner = make_method("map-dqn", RunContext(sc, 0, TrainConfig()))  # default: two 3 x 3 valid convolutions
    maps = runner.encoder
    assert maps.global_.shape == (16, 5, 5, 5) and maps.local.shape == (16, 5, 9, 9)
    # cell (0, 0): the blocks two to its lower left lie wholly outside the map: pad values only
    np.testing.assert_array_equal(maps.global_[0, :, 0, 0], maps.pad)
    assert runner.agent.q(torch.tensor([[0.0, 1.0]])).shape == (1, 5)
    bad = TrainConfig.from_dict({"map_dqn": {"local_size": 3}})  # 3 cells cannot take two 3 x 3 convolutions
    with pytest.raises(SkyharvestError, match=r"\[map_dqn\].*local map of 3 x 3 cells is too small"):
        make_method("map-dqn", RunContext(sc, 0, bad))


def test_map_layers_read_the_uav_map_and_the_true_radio_map():
    from skyharvest.agents.map_obs import known_city
    from skyharvest.agents.context import RunContext
    from skyharvest.agents.registry import make_method

    sc = scenario_from_dict(tiny_scenario_dict(battery=6.0), origin="tiny6")
    assert known_city(sc) is sc.uav_city is sc.city
    assert len(sc.city.boxes) > 0
    ctx = RunContext(sc, 0, TrainConfig.from_dict(TINY_MAP))
    sc.__dict__["uav_city"] = City("no buildings", sc.city.size, np.zeros((0, 5)))  # the UAV's map, by hand
    maps = make_method("map-dqn", ctx).encoder
    truth, _ = map_layers(ctx.world, sc.city, maps.layers)
    b, r = maps.layers.index("buildings"), maps.layers.index("radio")
    assert truth[b].any() and not maps.maps[b].any()  # buildings: the UAV's map
    np.testing.assert_array_equal(maps.maps[r], truth[r])  # radio: the true world (perfect knowledge)
