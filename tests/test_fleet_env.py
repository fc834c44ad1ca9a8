"""The fleet's PettingZoo environment (skyharvest.fleet_env) against the fleet model, hand-worked numbers and
the single-UAV environment, on a non-square 200 m x 150 m map."""

import itertools

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from skyharvest import fleet_planner, mdp
from skyharvest.channel import rate_from_snr_db
from skyharvest.env import DataHarvestEnv
from skyharvest.fleet import Fleet
from skyharvest.fleet_env import FleetHarvestEnv
from skyharvest.scenario import scenario_from_dict

H, R, L, U, D = (int(a) for a in mdp.Action)


def fleet_dict(batteries=(4.0, 3.0), starts=((50.0, 50.0), (50.0, 100.0)), ends=((150.0, 50.0), (100.0, 100.0)),
               altitudes=(60.0, 60.0)):
    """Two UAVs on a 5 x 4 lattice of a 200 m x 150 m city (Lx != Ly), three nodes."""
    return {
        "city": {"generator": {"size": [200.0, 150.0], "block": [40.0, 40.0], "street": 20.0, "lots": [1, 1],
                               "seed": 1}},
        "uavs": [{"start": list(s), "end": list(e), "altitude": z, "step": 50.0, "battery": b, "samples_per_step": 4}
                 for s, e, z, b in zip(starts, ends, altitudes, batteries)],
        "channel": {"tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": 0.0,
                    "los": {"alpha": 2.27, "beta_db": -30.0, "sigma_db": 1.4142135623730951},
                    "nlos": {"alpha": 3.64, "beta_db": -35.0, "sigma_db": 2.23606797749979}},
        "nodes": [{"position": [10.0, 10.0], "known": True}, {"position": [190.0, 75.0]},
                  {"position": [70.0, 140.0]}],
    }


@pytest.fixture(scope="module")
def fleet():
    return Fleet.from_scenario(scenario_from_dict(fleet_dict(), origin="tiny fleet"))


@pytest.fixture(scope="module")
def plan(fleet):
    return fleet_planner.best_plan(fleet)


def fly_env(env, seqs, seed=None):
    """Fly one action list per UAV through the env; per step (rewards, terminations, infos, agents after)."""
    obs, _ = env.reset(seed=seed)
    steps, t = [], 0
    while env.agents:
        acts = {a: seqs[env.agent_index[a]][t] for a in env.agents}
        _, r, term, trunc, info = env.step(acts)
        steps.append((r, term, trunc, info, list(env.agents)))
        t += 1
    return steps


def test_parallel_api(fleet):
    for reward in ("sampled", "expected"):
        parallel_api_test(FleetHarvestEnv(fleet, reward=reward, seed=3), num_cycles=40)


def test_spaces_and_observation_layout_by_hand(fleet):
    env = FleetHarvestEnv(fleet, reward="expected")
    assert env.possible_agents == ["uav_0", "uav_1"]
    assert env.action_space("uav_1").n == 5
    box = env.observation_space("uav_0")
    assert box.shape == (8,) and box.dtype == np.float32 and box.low.min() == 0 and box.high.max() == 1
    obs, _ = env.reset()
    # UAV 0 at (50, 50), 8 half units of 8; UAV 1 at (50, 100), 6 of 6; map 200 x 150
    want = [50 / 200, 50 / 150, 1.0, 50 / 200, 100 / 150, 1.0]
    np.testing.assert_allclose(obs["uav_0"], want + [1, 0], atol=1e-7)
    np.testing.assert_allclose(obs["uav_1"], want + [0, 1], atol=1e-7)
    np.testing.assert_allclose(env.state(), want, atol=1e-7)
    obs, *_ = env.step({"uav_0": R, "uav_1": U})
    # UAV 0 -> (100, 50) with 6 of 8 half units; UAV 1 -> (50, 150) with 4 of 6
    want = [100 / 200, 50 / 150, 6 / 8, 50 / 200, 150 / 150, 4 / 6]
    np.testing.assert_allclose(obs["uav_0"], want + [1, 0], atol=1e-7)
    np.testing.assert_allclose(obs["uav_1"], want + [0, 1], atol=1e-7)
    assert all(box.contains(o) for o in obs.values())


def hand_step_data(fleet, ps, bs, acts):
    """sum_k max_u R_{u,k} / K from the worlds' per-point expected rates (not Fleet.step_rates)."""
    best = np.zeros(fleet.n_nodes)
    for u, w in enumerate(fleet.worlds):
        if bs[u] > 0:
            best = np.maximum(best, w.expected_rate[w.point_index[ps[u], acts[u]]].mean(axis=0))
    return best.sum() / fleet.n_nodes


def test_expected_rewards_sum_to_the_flight(fleet, plan):
    for seqs in (plan.actions, [[R, R, H, H, H, H], [U, R, D]]):
        flight = fleet.fly(seqs)
        assert not any(any(o) for o in flight.overridden)
        env = FleetHarvestEnv(fleet, penalty=0.7, reward="expected")
        steps = fly_env(env, seqs)
        total = sum(next(iter(info.values()))["data"] for _, _, _, info, _ in steps)  # one team datum a step
        assert total == pytest.approx(flight.expected_data, abs=1e-9)
        # every acting UAV gets the same team reward, the step's hand-computed fleet data
        ps, bs = fleet.start_state()
        for r, term, _, info, _ in steps:
            acts = [info[a]["action"] if a in info else H for a in env.possible_agents]
            want = hand_step_data(fleet, ps, bs, acts)
            for a in r:
                assert r[a] == pytest.approx(want, abs=1e-12) and info[a]["data"] == pytest.approx(want, abs=1e-12)
            _, _, _, ps, bs = fleet.step(ps, bs, acts)
    assert plan.best_expected_data > 0


def test_caps_follow_the_expected_stream(fleet, plan):
    caps = np.array([0.5, np.inf, 2.0])
    capped = Fleet(fleet.worlds, fleet.safeties, fleet.rates, caps)
    flight = capped.fly(plan.actions)
    steps = fly_env(FleetHarvestEnv(capped, reward="expected"), plan.actions)
    data = [next(iter(info.values()))["data"] for _, _, _, info, _ in steps]
    assert sum(data) == pytest.approx(flight.expected_data, abs=1e-9)
    assert sum(data) < fleet.fly(plan.actions).expected_data - 0.1  # the caps bind


def test_sampled_steps_from_their_measurements(fleet, plan):
    """Every step of sampled flights recomputed from its measurements: node k's slot to the UAV of largest
    EXPECTED rate (hand-computed from the worlds), its measured rate over the S points / K, capped by what
    the node still holds after the data realized so far."""
    caps = np.array([np.inf, 1.5, 0.8])
    disagree = 0
    flights = (plan.actions, [[U, D, R, R], [D, R, U]])  # the second: close expected rates at its steps 1, 2
    for f in (fleet, Fleet(fleet.worlds, fleet.safeties, fleet.rates, caps)):
        for seed, seqs in itertools.product(range(4), flights):
            env = FleetHarvestEnv(f, reward="sampled", seed=seed)
            env.reset()
            ps, bs = f.start_state()
            remaining = f.caps.copy()
            t = 0
            while env.agents:
                acts = [seqs[u][t] if bs[u] > 0 else H for u in range(2)]
                _, r, _, _, info = env.step({a: acts[env.agent_index[a]] for a in env.agents})
                expected = np.full((2, 3), -np.inf)
                measured = np.zeros((2, 3))
                for u, w in enumerate(f.worlds):
                    if bs[u] <= 0:
                        assert f"uav_{u}" not in info
                        continue
                    m = info[f"uav_{u}"]["measurements"]
                    assert m["gain_db"].shape == (4, 3) and m["uav_xy"].shape == (4, 2)
                    np.testing.assert_allclose(m["uav_xy"], w.step_points(ps[u], acts[u]))
                    expected[u] = w.expected_rate[w.point_index[ps[u], acts[u]]].mean(axis=0)
                    measured[u] = rate_from_snr_db(w.radio.snr_db(m["gain_db"])).mean(axis=0)
                winner = expected.argmax(axis=0)
                disagree += int((winner != measured.argmax(axis=0)).any() and (bs > 0).all())
                node = np.minimum(measured[winner, np.arange(3)] / 3, remaining)
                remaining = remaining - node
                for a in r:
                    assert r[a] == pytest.approx(node.sum(), abs=1e-12)
                _, _, _, ps, bs = f.step(ps, bs, acts)
                t += 1
        assert disagree > 0  # some measured winner differs from the expected one: the rule is tested
    assert remaining.min() == pytest.approx(0.0, abs=1e-12)  # a cap binds


def test_sampled_rewards_average_to_the_expected_data(fleet, plan):
    want = fleet.fly(plan.actions).expected_data
    totals = []
    env = FleetHarvestEnv(fleet, reward="sampled")
    for seed in range(300):
        steps = fly_env(env, plan.actions, seed=seed)
        totals.append(sum(next(iter(info.values()))["data"] for _, _, _, info, _ in steps))
    totals = np.array(totals)
    se = totals.std(ddof=1) / np.sqrt(len(totals))
    assert se > 0
    assert abs(totals.mean() - want) < 4 * se


def test_one_uav_fleet_samples_as_the_single_env(fleet):
    """A fleet of one UAV is the single-UAV MDP: same seed, same measurements and rewards as DataHarvestEnv."""
    one = Fleet.from_worlds([fleet.worlds[0]], [fleet.safeties[0]], np.full(3, np.inf))
    seq = [U, D, R, R]
    env = FleetHarvestEnv(one, reward="sampled", seed=11)
    single = DataHarvestEnv(fleet.worlds[0], penalty=1.0, reward="sampled")
    env.reset()
    single.reset(seed=11)
    for a in seq:
        _, r, term, _, info = env.step({"uav_0": a})
        _, r1, term1, _, info1 = single.step(a)
        assert r["uav_0"] == pytest.approx(r1, abs=1e-12) and term["uav_0"] == term1
        np.testing.assert_array_equal(info["uav_0"]["measurements"]["gain_db"], info1["measurements"]["gain_db"])
    assert not env.agents


def test_same_seed_same_trajectory(fleet):
    def run(seed):
        env = FleetHarvestEnv(fleet, reward="sampled", seed=seed)
        obs, _ = env.reset()
        out = []
        pick = np.random.default_rng(1)
        while env.agents:
            acts = {a: int(pick.integers(5)) for a in env.agents}
            obs, r, *_, info = env.step(acts)
            out.append((sorted(r.items()), [info[a]["action"] for a in sorted(info)],
                        np.concatenate([o for _, o in sorted(obs.items())])))
        return out

    a, b, c = run(7), run(7), run(8)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x[0] == y[0] and x[1] == y[1]
        np.testing.assert_array_equal(x[2], y[2])
    assert [x[0] for x in a] != [x[0] for x in c]


def test_smaller_battery_terminates_first(fleet):
    """UAV 1 (3 units) flies right to its end and hovers: 1 move + 4 hovers = 6 half units, done after step 5;
    UAV 0 (4 units) flies right twice and hovers 4 times: done after step 6."""
    env = FleetHarvestEnv(fleet, reward="expected")
    env.reset()
    seqs = [[R, R, H, H, H, H], [R, H, H, H, H]]
    steps = fly_env(env, seqs)
    assert len(steps) == 6
    for t, (r, term, trunc, info, after) in enumerate(steps, start=1):
        assert not any(trunc.values())
        assert set(r) == ({"uav_0", "uav_1"} if t <= 5 else {"uav_0"})
        assert term.get("uav_1", False) == (t == 5)
        assert term["uav_0"] == (t == 6)
        assert after == (["uav_0", "uav_1"] if t < 5 else ["uav_0"] if t == 5 else [])
        assert not any(i["overridden"] for i in info.values())
    # UAV 1 rests at its end (100, 100) with battery 0 in the state
    np.testing.assert_allclose(env.state()[3:], [100 / 200, 100 / 150, 0.0], atol=1e-7)
    np.testing.assert_allclose(env.state()[:3], [150 / 200, 50 / 150, 0.0], atol=1e-7)
    assert not env.safe_action_mask("uav_1").any()
    with pytest.raises(RuntimeError):
        env.step({})


def test_override_costs_only_the_overridden_uav(fleet):
    """UAV 1 moving down into (50, 50), which UAV 0 keeps by hovering, is overridden by separation."""
    env = FleetHarvestEnv(fleet, penalty=0.7, reward="expected")
    env.reset()
    _, r, _, _, info = env.step({"uav_0": H, "uav_1": D})
    assert not info["uav_0"]["overridden"] and info["uav_1"]["overridden"]
    assert info["uav_1"]["action"] != D
    assert r["uav_0"] - r["uav_1"] == pytest.approx(0.7, abs=1e-12)
    assert r["uav_0"] == pytest.approx(info["uav_0"]["data"])


def test_safe_action_mask_and_errors(fleet):
    env = FleetHarvestEnv(fleet, reward="expected")
    env.reset()
    assert env.safe_action_mask("uav_0").all()  # 8 half units, 2 moves from its end: anything goes
    env.step({"uav_0": L, "uav_1": H})
    # UAV 0 at (0, 50) with 6 half units, 3 moves from (150, 50): only RIGHT keeps the end reachable
    np.testing.assert_array_equal(env.safe_action_mask("uav_0"), [False, True, False, False, False])
    with pytest.raises(ValueError, match="actions"):
        env.step({"uav_0": H})
    with pytest.raises(ValueError, match="actions"):
        env.step({"uav_0": H, "uav_1": 7})
    with pytest.raises(ValueError, match="reward"):
        FleetHarvestEnv(fleet, reward="mean")
    with pytest.raises(ValueError, match="penalty"):
        FleetHarvestEnv(fleet, penalty=0.0)
