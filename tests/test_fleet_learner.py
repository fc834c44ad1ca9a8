"""The fleet's in-flight learner (learn/fleet_learner.py), against references built without it: the one-UAV
in-flight learner, sums worked by hand with numpy and the slab LoS oracle, ``World`` with the nodes placed by
hand, Gauss-Hermite rates of the prior line, and the true node positions of real (simulated) flights."""

from __future__ import annotations

import numpy as np
import pytest

from skyharvest import mdp
from skyharvest.channel import expected_rate_reference
from skyharvest.errors import LearningError
from skyharvest.fleet import Fleet, step_rates
from skyharvest.geometry import los_reference
from skyharvest.learn.fleet_learner import FleetLearner
from skyharvest.learn.in_flight import SIGMA_PRIOR_DB, InFlightLearner
from skyharvest.learn.log import MeasurementLog
from skyharvest.learn.priors import ChannelPrior
from skyharvest.scenario import load_scenario, scenario_from_dict
from skyharvest.world import World

from conftest import tiny_scenario_dict

ALTITUDES = (50.0, 80.0)


def _dict():
    d = tiny_scenario_dict(battery=6.0, end=(150.0, 100.0))
    d["city"]["generator"]["size"] = [200.0, 150.0]  # not square: a swapped axis moves every candidate
    d["nodes"] = [{"position": [10.0, 10.0], "known": True}, {"position": [190.0, 75.0]},
                  {"position": [70.0, 140.0]}, {"position": [185.0, 140.0], "known": True}]
    return d


@pytest.fixture(scope="module")
def solo():
    return scenario_from_dict(_dict(), origin="fleet learner test (one UAV)")


@pytest.fixture(scope="module")
def duo():
    """Two UAVs 30 m apart in altitude, other starts and batteries."""
    d = _dict()
    uav = d.pop("uav")
    d["uavs"] = [dict(uav, altitude=ALTITUDES[0]), dict(uav, altitude=ALTITUDES[1], start=[100.0, 50.0], battery=5.0)]
    return scenario_from_dict(d, origin="fleet learner test (two UAVs)")


def _fly(fleet, logs, flights, rng, first=0):
    """Random safe real flights of every UAV (each on its own), logged per UAV."""
    for f in range(first, first + flights):
        for u in range(fleet.n):
            w, s = fleet.worlds[u], fleet.safeties[u]
            p, b = w.lattice.start_index, w.battery_half
            while b > 0:
                a = int(rng.choice(np.flatnonzero(s.safe[p, b])))
                pts, g, _ = w.sample_step(p, a, rng)
                logs[u].add_step(pts, g, flight=f)
                p, b = mdp.step(w.lattice, p, b, a)


def _logs(sc, fleet, flights, seed):
    logs = [MeasurementLog.for_scenario(sc.for_uav(u)) for u in range(fleet.n)]
    _fly(fleet, logs, flights, np.random.default_rng(seed))
    return logs


def test_one_uav_fleet_is_the_in_flight_learner(solo):
    # catches: a per-node product that loses or double-counts a node, the 1/K left in R_{u,k}, another grid
    fleet = Fleet.from_scenario(solo)
    w = fleet.worlds[0]
    (log,) = _logs(solo, fleet, 2, seed=1)
    fl = FleetLearner(solo, fleet)
    one = InFlightLearner(solo, w.points_xy, w.point_index, w.valid)
    assert np.array_equal(fl.cand, one.cand) and fl.grid_m == one.grid_m
    for lr_log in (MeasurementLog.for_scenario(solo), log):  # the prior, then two flights
        fl.add_logs([lr_log])
        one.add_log(lr_log)
        (rates,), post = fl.update()
        step, post1 = one.update()
        K = len(solo.nodes_xy)
        assert rates.shape == (w.lattice.n, 5, K)
        assert np.allclose(rates.sum(axis=2) / K, step, rtol=0, atol=1e-12)
        assert np.array_equal(post, post1)
        assert np.allclose(fleet.with_rates([rates]).solo_step[0], step, rtol=0, atol=1e-12)
    assert np.isclose(step[w.valid].mean(), step.sum() / w.valid.sum()) and step[w.valid].min() > 0


def _hand_sums(sc, logs, node, at_xy, altitudes):
    """(2, 6) per class (0 NLoS, 1 LoS): count, x, x^2, g, g x, g^2 of ``node``'s rows of every log, the node
    at ``at_xy``, each row's x and class from its UAV's altitude ``altitudes[u]`` (slab-test LoS on the map)."""
    out = np.zeros((2, 6))
    h0 = sc.node_height
    for log, h in zip(logs, altitudes):
        m = log.node == node
        xy, g = log.uav_xy[m], log.gain_db[m]
        uav = np.column_stack([xy, np.full(len(xy), h)])
        at = np.tile([at_xy[0], at_xy[1], h0], (len(xy), 1))
        los = los_reference(sc.uav_city.boxes, uav, at).astype(int)
        x = 0.5 * np.log10(((xy - at_xy) ** 2).sum(axis=1) + (h - h0) ** 2) - 2.0
        for z in (0, 1):
            k = los == z
            out[z] += [k.sum(), x[k].sum(), (x[k] ** 2).sum(), g[k].sum(), (g[k] * x[k]).sum(), (g[k] ** 2).sum()]
    return out


def test_pooled_sums_are_every_uavs_rows_at_its_own_altitude(duo):
    # catches: the first UAV's altitude used for every UAV's rows, a UAV's rows left out or added twice, an
    # anchor's row placed at another anchor, a candidate's class told at the wrong altitude
    fleet = Fleet.from_scenario(duo)
    logs = _logs(duo, fleet, 1, seed=2)
    fl = FleetLearner(duo, fleet)
    fl.add_logs(logs)
    anchor, stats = fl.pooled_sums()
    want = sum(_hand_sums(duo, logs, k, duo.nodes_xy[k], ALTITUDES) for k in np.flatnonzero(duo.known))
    assert anchor[:, 0].sum() == sum((np.isin(g.node, np.flatnonzero(duo.known))).sum() for g in logs)
    assert np.allclose(anchor, want, rtol=1e-11, atol=1e-9)
    assert anchor[0, 0] > 0 and anchor[1, 0] > 0  # both classes seen: the class split is checked too
    wrong = sum(_hand_sums(duo, logs, k, duo.nodes_xy[k], (ALTITUDES[0],) * 2) for k in np.flatnonzero(duo.known))
    assert not np.allclose(anchor, wrong, rtol=1e-6)  # the test tells the altitudes apart
    for row, k in enumerate(fl.unknown):
        for c in (0, len(fl.cand) // 3, len(fl.cand) - 1):
            assert np.allclose(stats[row, c], _hand_sums(duo, logs, k, fl.cand[c], ALTITUDES), rtol=1e-11, atol=1e-9)


class _Line:
    """The learner's channel as a ``World`` channel: the line at x = log10 d - 2 per class, no model error."""

    def __init__(self, line, sigma):
        self.line, self.sigma = line, sigma

    def mean_gain_db(self, d, phi, los):
        z = np.asarray(los, int)
        return self.line[z, 0] + self.line[z, 1] * (np.log10(d) - 2.0)

    def sigma_db(self, los):
        return self.sigma[np.asarray(los, int)]


def test_a_certain_posterior_gives_each_uav_the_rates_of_that_world(duo, monkeypatch):
    # catches: nodes' columns permuted (which a sum over nodes cannot see), one UAV's table used for another,
    # anchors not at their known positions
    fleet = Fleet.from_scenario(duo)
    fl = FleetLearner(duo, fleet)
    fl.add_logs(_logs(duo, fleet, 1, seed=3))
    line, _, sigma = fl.channel()
    monkeypatch.setattr(fl, "channel", lambda *a: (line, np.zeros((2, 2, 2)), sigma))
    picks = [7, len(fl.cand) - 4]
    post = np.zeros((len(fl.unknown), len(fl.cand)))
    post[np.arange(len(fl.unknown)), picks] = 1.0
    monkeypatch.setattr(fl, "posterior", lambda *a: post)
    rates, _ = fl.update()
    nodes = duo.nodes_xy.copy()
    nodes[fl.unknown] = fl.cand[picks]
    for u in range(fleet.n):
        want = step_rates(World.from_scenario(duo.for_uav(u), nodes_xy=nodes, channel=_Line(line, sigma), uav_map=True))
        assert rates[u].shape == want.shape == (fleet.worlds[u].lattice.n, 5, len(nodes))
        assert np.allclose(rates[u], want, rtol=2e-3, atol=1e-9)
    assert not np.allclose(rates[0], rates[1], rtol=1e-2)  # 30 m of altitude differ
    assert np.allclose(fl.estimates(), nodes) and np.allclose(fl.estimates()[fl.known], duo.nodes_xy[fl.known])


def test_no_rows_is_the_prior_world(duo):
    # catches: an empty learner's nan (0/0 in a posterior or a line), a prior other than the published ranges
    fleet = Fleet.from_scenario(duo)
    fl = FleetLearner(duo, fleet)
    rates, post = fl.update()
    C, K = len(fl.cand), len(duo.nodes_xy)
    assert np.allclose(post, 1.0 / C)
    p = ChannelPrior()
    floor = np.diag([p.floor_level_db**2, p.floor_slope_db**2])

    def prior_rate(uav_xyz, at_xyz):  # Gauss-Hermite rate of the prior line, its spread integrated
        los = los_reference(duo.uav_city.boxes, uav_xyz, at_xyz).astype(int)
        x = np.log10(np.linalg.norm(uav_xyz - at_xyz, axis=-1)) - 2.0
        out = np.zeros(len(x))
        for z in (0, 1):
            m0, cov = np.array(p.line(bool(z))), np.linalg.inv(p.precision(bool(z))) + floor
            X = np.column_stack([np.ones(len(x)), x])
            var = SIGMA_PRIOR_DB**2 + np.einsum("ni,ij,nj->n", X, cov, X)
            out = np.where(los == z, expected_rate_reference(X @ m0, np.sqrt(var), duo.radio), out)
        return out

    for u, (r, w) in enumerate(zip(rates, fleet.worlds)):
        assert r.shape == (w.lattice.n, 5, K) and np.isfinite(r).all() and (r >= 0).all()
        assert (r[~w.valid] == 0).all() and (r[w.valid] > 0).all()
        for p_, a in [(0, 2), (w.lattice.n // 2, 0), (w.lattice.n - 1, 4)]:
            if not w.valid[p_, a]:
                continue
            pts = w.points_xy[w.point_index[p_, a]]
            uav = np.column_stack([pts, np.full(len(pts), ALTITUDES[u])])
            for k in range(K):
                if duo.known[k]:
                    at = np.tile([*duo.nodes_xy[k], duo.node_height], (len(pts), 1))
                    want = prior_rate(uav, at).mean()
                else:  # uniform over the candidates
                    at = np.column_stack([fl.cand, np.full(C, duo.node_height)])
                    want = np.mean([prior_rate(np.tile(q, (C, 1)), at).mean() for q in uav])
                assert r[p_, a, k] == pytest.approx(want, rel=2e-3)
    assert np.allclose(fl.estimates()[fl.unknown], fl.cand.mean(axis=0))
    r90 = fl.radius90()
    assert (r90[fl.known] == 0).all() and (r90[fl.unknown] > 40).all()


def test_logs_of_other_uavs_are_refused(duo):
    fleet = Fleet.from_scenario(duo)
    fl = FleetLearner(duo, fleet)
    logs = _logs(duo, fleet, 1, seed=4)
    with pytest.raises(LearningError, match=r"logs: one measurement log per UAV \(2\)"):
        fl.add_logs(logs[:1])
    with pytest.raises(LearningError, match=r"logs\[0\]: fingerprint"):
        fl.add_logs(logs[::-1])  # UAV 1's rows would be placed at UAV 0's altitude
    assert fl.rows == [0, 0]


def test_estimates_and_radius_of_a_two_point_posterior(duo, monkeypatch):
    # catches: a mean over the wrong axis or of swapped coordinates, the radius around the wrong centre or
    # of another mass than 90 %
    fl = FleetLearner(duo, Fleet.from_scenario(duo))
    a, b = 0, len(fl.cand) - 1
    post = np.zeros((len(fl.unknown), len(fl.cand)))
    post[0, a], post[0, b] = 0.6, 0.4
    post[1, a], post[1, b] = 0.95, 0.05
    monkeypatch.setattr(fl, "posterior", lambda *args: post)
    est, r90 = fl.estimates(), fl.radius90()
    k0, k1 = fl.unknown
    assert np.allclose(est[k0], 0.6 * fl.cand[a] + 0.4 * fl.cand[b])
    assert np.allclose(est[k1], 0.95 * fl.cand[a] + 0.05 * fl.cand[b])
    D, cell = np.linalg.norm(fl.cand[b] - fl.cand[a]), fl.grid_m / np.sqrt(2)  # a cell's corner from its centre
    assert D > 100
    assert abs(r90[k0] - 0.6 * D) <= cell  # 90 % needs the far point (60 % would not)
    assert abs(r90[k1] - 0.05 * D) <= cell  # the 95 % point alone, 5 % of the way off the mean


def test_fleet_paper_flights_localize_the_nodes_and_chunks_do_not_matter():
    # catches: sums that depend on how the logs were cut, a fleet that learns nothing from its UAVs' rows
    sc = load_scenario("fleet-paper")
    fleet = Fleet.from_scenario(sc)
    fl = FleetLearner(sc, fleet)
    truth = sc.nodes_xy[fl.unknown]
    err = lambda: np.linalg.norm(fl.estimates()[fl.unknown] - truth, axis=1)  # noqa: E731
    errors = [err()]
    logs = [MeasurementLog.for_scenario(sc.for_uav(u)) for u in range(fleet.n)]
    rng = np.random.default_rng(0)
    for f in range(2):
        _fly(fleet, logs, 1, rng, first=f)
        fl.add_logs(logs)  # after each flight: the logs in two chunks
        errors.append(err())
    rates, post = fl.update()
    sums = [(lr.stats.copy(), lr.anchor_stats.copy()) for lr in fl.learners]
    medians = [float(np.median(e)) for e in errors]
    assert medians[0] > 150 and medians[1] < medians[0] and medians[2] < 60
    assert errors[2].mean() < errors[1].mean() < errors[0].mean()
    assert (fl.radius90()[fl.unknown] < 60).all()
    fl.reset()
    assert fl.rows == [0, 0, 0]
    fl.add_logs(logs)  # at once
    for lr, (stats, anchor) in zip(fl.learners, sums):
        assert np.array_equal(lr.stats, stats) and np.array_equal(lr.anchor_stats, anchor)
    again, post2 = fl.update()
    assert np.array_equal(post, post2) and all(np.array_equal(a, b) for a, b in zip(rates, again))
    learned = fleet.with_rates(rates)
    assert [r.shape for r in learned.rates] == [r.shape for r in fleet.rates]
