"""VectorHarvest held to DataHarvestEnv transition by transition, and both to the from-scratch reference of docs/model.md.

Actions are drawn over all five (unsafe ones included), so the safety controller overrides and the
penalty is charged; the penalty is not 1, so a default sneaking in shows. In the sampled mode the
vector env and the reference share one random stream: (n, S, K) standard normals per joint step.
"""

import numpy as np
import pytest

import reference as ref
from skyharvest.env import DataHarvestEnv
from skyharvest.vector_env import VectorHarvest

PENALTY = 2.5


@pytest.fixture(scope="module")
def tiny_world(tiny):
    return tiny.world()


@pytest.fixture(params=["tiny", "paper"])
def scenario(request):
    return request.getfixturevalue(request.param)


@pytest.fixture
def world(request, scenario):
    return request.getfixturevalue(f"{request.node.callspec.params['scenario']}_world")


def _xy(world, p):
    return world.lattice.positions[p]


def _episodes(world, n, seed):
    """n action sequences long enough for any episode (a hover costs half a move)."""
    return np.random.default_rng(seed).integers(0, 5, (n, world.battery_half))


def test_expected_rewards_match_env_and_reference(scenario, world):
    n = 6
    acts = _episodes(world, n, 0)
    vec = VectorHarvest(world, n, penalty=PENALTY, reward="expected")
    envs = [DataHarvestEnv(world, penalty=PENALTY, reward="expected") for _ in range(n)]
    obs = vec.reset()
    for i, env in enumerate(envs):
        o, _ = env.reset(seed=i)
        np.testing.assert_array_equal(obs[i], o)
    active = np.ones(n, bool)
    overrides = hovers = 0
    for t in range(world.battery_half):
        if not active.any():
            break
        p0, b0 = vec.p.copy(), vec.b.copy()
        obs, r, term, a_exec, over = vec.step(acts[:, t], active)
        for i in range(n):
            if not active[i]:  # finished episodes stay put: reward 0, battery unchanged
                assert r[i] == 0.0 and vec.p[i] == p0[i] and vec.b[i] == b0[i] == 0
                continue
            o, re, te, tr, info = envs[i].step(acts[i, t])
            np.testing.assert_array_equal(obs[i], o)
            assert (a_exec[i], bool(over[i]), bool(term[i]), tr) == (info["action"], info["overridden"], te, False)
            assert r[i] == pytest.approx(re, rel=1e-12, abs=1e-12)
            # the reference, from docs/model.md alone
            xy = _xy(world, p0[i])
            want_a, want_over = ref.shield(scenario, xy, int(b0[i]), int(acts[i, t]))
            assert (a_exec[i], bool(over[i])) == (want_a, want_over)
            want = ref.step_expected_data(scenario, xy, want_a) - PENALTY * want_over
            assert r[i] == pytest.approx(want, rel=1e-9, abs=1e-9)
            np.testing.assert_allclose(_xy(world, vec.p[i]), ref.move(scenario, xy, want_a))
            assert vec.b[i] == b0[i] - (1 if want_a == 0 else 2)
            np.testing.assert_allclose(obs[i], [*(_xy(world, vec.p[i]) / scenario.city.size),
                                                vec.b[i] / world.battery_half], rtol=1e-6)
            overrides += bool(over[i])
            hovers += want_a == 0
        active &= ~term
    assert not active.any() and (vec.b == 0).all()
    assert (vec.p == world.lattice.end_index).all()
    assert overrides > 0 and hovers > 0  # the test really exercised the controller and the penalty


def test_sampled_rewards_match_env_on_one_stream(scenario, world):
    """n = 1: the vector env draws exactly what the real env draws, so the rewards agree step by step."""
    acts = _episodes(world, 1, 1)[0]
    vec = VectorHarvest(world, 1, penalty=PENALTY, reward="sampled", rng=np.random.default_rng(7))
    env = DataHarvestEnv(world, penalty=PENALTY, reward="sampled")
    env.reset(seed=0)
    env.np_random = np.random.default_rng(7)
    vec.reset()
    term, t, over_seen = False, 0, 0
    while not term:
        _, r, tv, a_exec, over = vec.step(acts[t:t + 1])
        _, re, term, _, info = env.step(acts[t])
        assert r[0] == pytest.approx(re, rel=1e-12, abs=1e-12) and a_exec[0] == info["action"]
        assert bool(tv[0]) == term
        over_seen += info["overridden"]
        t += 1
    assert over_seen > 0


def test_sampled_rewards_match_the_reference_on_a_shared_stream(scenario, world):
    n = 4
    acts = _episodes(world, n, 2)
    vec = VectorHarvest(world, n, penalty=PENALTY, reward="sampled", rng=np.random.default_rng(11))
    stream = np.random.default_rng(11)
    S, K = scenario.uav.samples_per_step, len(scenario.nodes_xy)
    vec.reset()
    active = np.ones(n, bool)
    classes = set()
    t = 0
    while active.any():
        p0, b0 = vec.p.copy(), vec.b.copy()
        _, r, term, a_exec, over = vec.step(acts[:, t], active)
        z = stream.standard_normal((n, S, K))
        for i in np.flatnonzero(active):
            xy = _xy(world, p0[i])
            a, o = ref.shield(scenario, xy, int(b0[i]), int(acts[i, t]))
            assert (a_exec[i], bool(over[i])) == (a, o)
            want = ref.step_sampled_data(scenario, xy, a, z[i]) - PENALTY * o
            assert r[i] == pytest.approx(want, rel=1e-9, abs=1e-9), (t, i)
            classes |= set(ref.links(scenario, ref.step_points(scenario, xy, a))[2].ravel().tolist())
        assert (r[~active] == 0).all()
        active &= ~term
        t += 1
    assert classes == {True, False}  # both sigmas were drawn with


def test_sampled_rewards_average_to_the_expected_ones(paper, paper_world):
    """Distribution check independent of the stream layout: the mean of C over draws is E[C]."""
    n = 4000
    vec = VectorHarvest(paper_world, n, penalty=PENALTY, reward="sampled", rng=np.random.default_rng(3))
    vec.reset()
    a = np.full(n, 1)  # one move right from the start: safe, sample points along the segment
    _, r, *_ = vec.step(a)
    want = ref.step_expected_data(paper, paper.uav.start, 1)
    assert abs(r.mean() - want) < 4 * r.std() / np.sqrt(n)
    assert r.std() > 0


def test_masked_reset_restarts_only_the_masked_episodes(tiny, tiny_world):
    vec = VectorHarvest(tiny_world, 3, penalty=PENALTY)
    vec.reset()
    vec.step(np.array([1, 3, 0]))
    moved_p, moved_b = vec.p.copy(), vec.b.copy()
    obs = vec.reset(np.array([False, True, False]))
    start, full = tiny_world.lattice.start_index, tiny_world.battery_half
    assert vec.p.tolist() == [moved_p[0], start, moved_p[2]] and vec.b.tolist() == [moved_b[0], full, moved_b[2]]
    np.testing.assert_allclose(obs[1], [*(np.asarray(tiny.uav.start) / tiny.city.size), 1.0])
    assert (moved_b < full).all() and moved_p[0] != start


def test_active_may_be_given_as_zeros_and_ones(tiny_world):
    """A 0/1 mask means the same as a bool one (~ on an int array would activate every episode), and
    whole-number float actions the same as ints."""
    a, b = VectorHarvest(tiny_world, 3, penalty=PENALTY), VectorHarvest(tiny_world, 3, penalty=PENALTY)
    a.reset(), b.reset()
    acts = np.array([2, 0, 3])  # left twice from x = 50: the second leaves the map and is overridden
    for _ in range(2):
        ra = a.step(acts, np.array([True, False, True]))
        rb = b.step(acts.astype(float), np.array([1, 0, 1]))
        for x, y in zip(ra, rb):
            np.testing.assert_array_equal(x, y)
    assert ra[4][0] and ra[3][0] != 2  # overridden: the controller flew another action
    assert a.b[1] == tiny_world.battery_half and ra[1][1] == 0.0


def test_reward_mode_and_shapes():
    with pytest.raises(ValueError, match="reward"):
        VectorHarvest(None, 1, reward="mean")
