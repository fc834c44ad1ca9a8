"""In-flight learning (learn/in_flight.py) and replanning (agents/replanning.py), against references built
without them: scipy's multivariate normal for the likelihood, numpy least squares for the channel line, a
``World`` with the nodes placed by hand for the expected step data, and the DP optimum for a replanner
that is told the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st
from scipy.stats import multivariate_normal

from skyharvest import mdp
from skyharvest.agents.context import RunContext
from skyharvest.agents.replanning import Replanner
from skyharvest.errors import SkyharvestError
from skyharvest.geometry import los_reference
from skyharvest.learn.in_flight import SIGMA_PRIOR_DB, InFlightConfig, InFlightLearner
from skyharvest.learn.log import MeasurementLog
from skyharvest.learn.priors import ChannelPrior
from skyharvest.planner import optimal_plan
from skyharvest.scenario import scenario_from_dict
from skyharvest.settings import parse_settings

from conftest import tiny_scenario_dict


def _scenario(**kw):
    d = tiny_scenario_dict(**kw)
    d["city"]["generator"]["size"] = [200.0, 150.0]  # not square: a swapped axis moves every candidate
    d["nodes"] = [{"position": [10.0, 10.0], "known": True}, {"position": [190.0, 75.0]},
                  {"position": [70.0, 140.0]}]
    return scenario_from_dict(d, origin="in-flight test")


@pytest.fixture(scope="module")
def sc():
    return _scenario(battery=6.0, end=(150.0, 100.0))


def _learner(sc, **cfg):
    w = sc.world()
    return InFlightLearner(sc, w.points_xy, w.point_index, w.valid, ChannelPrior(), InFlightConfig(**cfg))


def _random_flights(sc, n, seed=0):
    """A log of n random safe real flights, and the list of its per-step row counts."""
    w = sc.world()
    ctx_rng = np.random.default_rng(seed)
    from skyharvest.safety import SafetyController

    safety = SafetyController(w.lattice, w.battery_half, 1.0)
    log, steps = MeasurementLog.for_scenario(sc), []
    for f in range(n):
        p, b = w.lattice.start_index, w.battery_half
        while b > 0:
            a = int(ctx_rng.choice(np.flatnonzero(safety.safe[p, b])))
            pts, g, _ = w.sample_step(p, a, ctx_rng)
            log.add_step(pts, g, flight=f + 1)
            steps.append(len(log))
            p, b = mdp.step(w.lattice, p, b, a)
    return log, steps


class _Prefix:
    """The first n rows of a log, as the learner reads it (``arrays`` and ``len``)."""

    def __init__(self, log, n):
        self.arrays = tuple(a[:n] for a in log.arrays)
        self.n = n

    def __len__(self):
        return self.n


def test_sums_do_not_depend_on_how_the_log_is_cut(sc):
    # catches: adding a chunk's rows in another order (a vectorised sum), or re-adding rows already added
    log, steps = _random_flights(sc, 2)
    a, b = _learner(sc), _learner(sc)
    for n in steps:
        a.add_log(_Prefix(log, n))
    b.add_log(log)
    assert a.rows == b.rows == len(log)
    assert np.array_equal(a.stats, b.stats) and np.array_equal(a.anchor_stats, b.anchor_stats)
    assert a.stats[..., 0].sum() == (~sc.known[log.node]).sum() * len(a.cand)  # every unknown row, every candidate


def _rows(sc, log, node, xy_node):
    """(class, x, g) of node ``node``'s rows for a node at xy_node: exact LoS (slab test) and distance."""
    m = log.node == node
    uav = np.column_stack([log.uav_xy[m], np.full(m.sum(), sc.uav.altitude)])
    at = np.tile([xy_node[0], xy_node[1], sc.node_height], (m.sum(), 1))
    los = los_reference(sc.uav_city.boxes, uav, at)
    d = np.linalg.norm(uav - at, axis=1)
    return los.astype(int), np.log10(d) - 2.0, log.gain_db[m]


@pytest.mark.parametrize("model_error, tempering", [(0.0, 1.0), (0.7, 2.5)])
def test_likelihood_is_the_marginal_gaussian_of_the_measurements(sc, model_error, tempering):
    # catches: a sign in X'r, the log-determinant left out, sigma not inflated by the model error, tempering ignored
    log, _ = _random_flights(sc, 1, seed=3)
    lr = _learner(sc, model_error_db=model_error, tempering=tempering)
    lr.add_log(log)
    line, cov, sigma = lr.channel()
    ll = lr.log_likelihood(line, cov, sigma)
    for row, k in enumerate(lr.unknown):
        for c in (0, len(lr.cand) // 2, len(lr.cand) - 1):
            z, x, g = _rows(sc, log, k, lr.cand[c])
            want = 0.0
            for cls in (0, 1):
                m = z == cls
                if m.any():
                    X = np.column_stack([np.ones(m.sum()), x[m]])
                    s2 = sigma[cls] ** 2 + model_error**2
                    want += multivariate_normal(X @ line[cls], s2 * np.eye(m.sum()) + X @ cov[cls] @ X.T).logpdf(g[m])
            assert ll[row, c] == pytest.approx(want / tempering, rel=1e-8, abs=1e-8)


def test_channel_is_the_prior_before_data_and_the_least_squares_line_after_much(sc):
    lr = _learner(sc)
    line, cov, sigma = lr.channel()
    p = ChannelPrior()
    assert np.allclose(line[1], p.line(True)) and np.allclose(line[0], p.line(False))
    assert np.allclose(sigma, SIGMA_PRIOR_DB)
    log, _ = _random_flights(sc, 40, seed=5)
    lr.add_log(log)
    line, _, sigma = lr.channel()
    z, x, g = _rows(sc, log, 0, sc.nodes_xy[0])  # the anchor
    for cls in (0, 1):
        m = z == cls
        if m.sum() < 50:
            continue
        X = np.column_stack([np.ones(m.sum()), x[m]])
        coef, *_ = np.linalg.lstsq(X, g[m], rcond=None)
        assert np.allclose(line[cls], coef, rtol=0.02, atol=0.3)
        resid = g[m] - X @ coef
        assert sigma[cls] == pytest.approx(resid.std(), rel=0.05)


def test_expected_step_data_of_a_certain_posterior_is_that_world(sc, monkeypatch):
    # catches: a wrong table bin (distance), classes swapped in the table, anchors left out, 1/K or 1/S missed
    from skyharvest.world import World

    log, _ = _random_flights(sc, 3, seed=7)
    lr = _learner(sc)
    lr.add_log(log)
    line, _, sigma = lr.channel()
    zero = np.zeros((2, 2, 2))
    monkeypatch.setattr(lr, "channel", lambda: (line, zero, sigma))
    picks = [5, len(lr.cand) - 3]
    post = np.zeros((len(lr.unknown), len(lr.cand)))
    post[np.arange(len(lr.unknown)), picks] = 1.0
    monkeypatch.setattr(lr, "posterior", lambda *a: post)
    step, _ = lr.update()

    class Line:
        def mean_gain_db(self, d, phi, los):
            z = np.asarray(los, int)
            return line[z, 0] + line[z, 1] * (np.log10(d) - 2.0)

        def sigma_db(self, los):
            return sigma[np.asarray(los, int)]

    nodes = sc.nodes_xy.copy()
    nodes[lr.unknown] = lr.cand[picks]
    want = World.from_scenario(sc, nodes_xy=nodes, channel=Line(), uav_map=True).step_data
    assert step.shape == want.shape == (sc.world().lattice.n, 5)
    assert np.allclose(step, want, rtol=2e-3, atol=1e-9)


def _ctx(sc, **model):
    return RunContext(sc, 0, parse_settings({"model": model}, "test"))


@pytest.mark.parametrize("every", [1, 3])
def test_replanning_told_the_truth_flies_the_optimum(sc, monkeypatch, every):
    # catches: reading the policy at the wrong (battery, position), or a replan that restarts from the start
    ctx = _ctx(sc, replan_every=every)
    truth = ctx.world.step_data
    calls = []
    rp = Replanner(ctx, lambda: MeasurementLog.for_scenario(sc))
    rp.learner = _learner(sc)
    monkeypatch.setattr(rp.learner, "update", lambda: (calls.append(1), (truth, None))[1])
    executed = []
    rp.fly(lambda *s: executed.append(s[5]["action"]))
    value = sum(truth[p, a] for p, a in zip(_cells(ctx.world, executed), executed))
    assert value == pytest.approx(ctx.optimum, rel=1e-12)
    assert value == pytest.approx(optimal_plan(ctx.world, ctx.safety).expected_data, rel=1e-12)
    assert len(calls) == 1 + (len(executed) - 1) // every  # before the flight, then every `every` steps


def test_after_a_flight_the_between_flight_world_is_planned_times_what_the_flight_changes(sc, monkeypatch):
    # catches: the ratio inverted, or the between-flight world ignored from the second flight on
    ctx = _ctx(sc, in_flight_later="ratio")
    truth = ctx.world.step_data
    rng = np.random.default_rng(0)
    takeoff = rng.random(truth.shape)
    seen = []
    rp = Replanner(ctx, lambda: MeasurementLog.for_scenario(sc), lambda: ctx.world)  # told the truth after a flight
    rp.learner = _learner(sc)
    # the in-flight world's level moves in flight by the same factor on every step (a channel level refitted):
    # the plan must stay the optimum; an additive correction would favour hovering
    # and the steps of the optimum's path gain in flight (a node found where the optimum goes): still the optimum
    plan = optimal_plan(ctx.world, ctx.safety).actions
    gain = np.ones_like(truth)
    gain[_cells(ctx.world, plan), plan] = 3.0

    def update():
        seen.append(1)
        return takeoff * (1.0 + 0.3 * len(seen)) * (gain if len(seen) > 1 else 1.0), None

    monkeypatch.setattr(rp.learner, "update", update)
    executed = []
    rp.fly(lambda *s: executed.append(s[5]["action"]))
    value = sum(truth[p, a] for p, a in zip(_cells(ctx.world, executed), executed))
    assert value == pytest.approx(ctx.optimum, rel=1e-12) and len(seen) == len(executed)


def test_after_a_flight_the_default_flies_the_between_flight_optimum(sc, monkeypatch):
    # catches: in_flight_later read as "ratio" (the in-flight world, here wrong, would steer the flight)
    ctx = _ctx(sc)
    truth = ctx.world.step_data
    rp = Replanner(ctx, lambda: MeasurementLog.for_scenario(sc), lambda: ctx.world)
    rp.learner = _learner(sc)
    rng = np.random.default_rng(1)
    monkeypatch.setattr(rp.learner, "update", lambda: (rng.random(truth.shape), None))  # a wrong world moving
    executed = []
    rp.fly(lambda *s: executed.append(s[5]["action"]))
    assert executed == optimal_plan(ctx.world, ctx.safety).actions
    rp.ctx = _ctx(sc, in_flight_later="ratio")
    rp.ctx.real_env, rp.ctx.world, rp.ctx.safety = ctx.real_env, ctx.world, ctx.safety
    again = []
    rp.fly(lambda *s: again.append(s[5]["action"]))
    assert again != executed  # the wrong in-flight world does steer a "ratio" flight


def _cells(world, actions):
    p, out = world.lattice.start_index, []
    for a in actions:
        out.append(p)
        p = int(world.lattice.neighbor[p, a])
    return out


@hsettings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), every=st.integers(1, 4), battery=st.sampled_from([4.0, 5.5, 7.0]))
def test_replanning_on_changing_worlds_never_breaks_the_battery_or_the_end(seed, every, battery):
    # every replan sees a new random world (as a learned world changes mid-flight): the flight must still end
    # at v_F with an empty battery and never need the safety controller
    sc = _scenario(battery=battery, end=(100.0, 100.0))
    ctx = _ctx(sc, replan_every=every)
    rng = np.random.default_rng(seed)
    rp = Replanner(ctx, lambda: MeasurementLog.for_scenario(sc))
    rp.learner = _learner(sc, grid_m=40.0)
    P = ctx.world.lattice.n
    rp.learner.update = lambda: (rng.random((P, 5)) * (rng.random((P, 5)) < 0.5), None)
    infos = []
    rp.fly(lambda *s: infos.append(s[5]))
    assert not any(i["overridden"] for i in infos)
    assert infos[-1]["battery"] == 0 and np.allclose(infos[-1]["position"], sc.uav.end)


def test_in_flight_setting_switches_the_flight():
    from skyharvest.agents.registry import make_method

    sc = _scenario()
    on = lambda name, **m: make_method(name, _ctx(sc, **m)).replanner is not None  # noqa: E731
    assert on("model-aided-mpc") and not on("model-aided-dp") and not on("model-aided")
    assert not on("model-aided-mpc", in_flight="off")
    assert on("model-aided-dp", in_flight="on") and on("model-aided", in_flight="on")


def test_in_flight_settings_reach_the_learner(sc):
    ctx = _ctx(sc, in_flight_grid_m=25.0, in_flight_model_error_db=0.5, in_flight_tempering=3.0)
    rp = Replanner(ctx, lambda: None)
    assert rp.config == InFlightConfig(25.0, 0.5, 3.0)
    lr = rp._build()
    gaps = np.diff(np.unique(lr.cand[:, 0]))
    assert lr.grid_m == 25.0 and np.allclose(gaps % 25.0, 0.0)
    # the model error and the tempering reach the likelihood: against the defaults' learner on the same log
    log, _ = _random_flights(sc, 1, seed=2)
    base = Replanner(_ctx(sc, in_flight_grid_m=25.0), lambda: None)._build()
    for learner in (lr, base):
        learner.add_log(log)
    ch = base.channel()
    ll, ll0 = lr.log_likelihood(*ch), base.log_likelihood(*ch)
    assert not np.allclose(ll * 3.0, ll0)  # model error 0.5 dB, not 1 dB
    lr.config = InFlightConfig(25.0, 1.0, 3.0)
    assert np.allclose(lr.log_likelihood(*ch) * 3.0, ll0, rtol=1e-12)  # then only the tempering differs


def test_grid_is_coarsened_to_the_table_limit(sc, monkeypatch):
    from skyharvest import limits

    fine = _learner(sc, grid_m=5.0)
    monkeypatch.setattr(limits, "MAX_IN_FLIGHT_ENTRIES", len(fine.cand) * len(fine.points_xy) // 3)
    coarse = _learner(sc, grid_m=5.0)
    assert coarse.grid_m > 5.0 and len(coarse.cand) * len(coarse.points_xy) <= limits.MAX_IN_FLIGHT_ENTRIES


@pytest.mark.parametrize("key, value, message", [
    ("in_flight", "sometimes", "model.in_flight: must be default, on or off"),
    ("in_flight_later", "always", "model.in_flight_later: must be plan or ratio"),
    ("replan_every", 0, "model.replan_every"),
    ("in_flight_grid_m", 0.0, "model.in_flight_grid_m"),
    ("in_flight_model_error_db", -1.0, "model.in_flight_model_error_db"),
    ("in_flight_tempering", 0.5, "model.in_flight_tempering"),
])
def test_bad_in_flight_settings_are_refused_in_one_line(key, value, message):
    from skyharvest.agents.train import train

    with pytest.raises(SkyharvestError) as e:
        train(_scenario(), "model-aided-mpc", 0, 1, parse_settings({"model": {key: value}}, "test"))
    assert message in str(e.value) and "\n" not in str(e.value)


def test_log_shorter_than_what_was_added_is_refused(sc):
    log, steps = _random_flights(sc, 1)
    lr = _learner(sc)
    lr.add_log(log)
    with pytest.raises(Exception, match="shorter"):
        lr.add_log(_Prefix(log, steps[0]))
    assert math.isfinite(float(lr.stats.sum()))
