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
from skyharvest.learn.fleet_learner import FineConfig, FinePosterior, FleetLearner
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
    fl = FleetLearner(solo, fleet, fine=None)  # refinement off: exactly the one-UAV in-flight learner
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
    fl = FleetLearner(duo, fleet, fine=None)  # the coarse posterior given is the one used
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
    assert fl.fine_posteriors() == [None, None]  # spread over every cell: left coarse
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
    fl = FleetLearner(duo, Fleet.from_scenario(duo), fine=None)  # the coarse posterior given is the one used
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
    fine = fl.fine_posteriors()
    sums = [(lr.stats.copy(), lr.anchor_stats.copy()) for lr in fl.learners]
    medians = [float(np.median(e)) for e in errors]
    assert medians[0] > 150 and medians[1] < medians[0] and medians[2] < 60
    assert errors[2].mean() < errors[1].mean() < errors[0].mean()
    assert (fl.radius90()[fl.unknown] < 60).all()
    # the refinement beats the coarse grid's quantization: the truth is 1.25 m (each axis) off the fine lattice
    coarse = np.linalg.norm(fl.estimates(post)[fl.unknown] - truth, axis=1)
    assert sum(f is not None for f in fine) >= 5 and np.median(errors[2]) < 2.5 < np.median(coarse)
    fl.reset()
    fl._fine_cells.clear()  # nothing kept from the step-by-step run: the fine sums of a replay from scratch
    assert fl.rows == [0, 0, 0]
    fl.add_logs(logs)  # at once
    for lr, (stats, anchor) in zip(fl.learners, sums):
        assert np.array_equal(lr.stats, stats) and np.array_equal(lr.anchor_stats, anchor)
    again, post2 = fl.update()
    assert np.array_equal(post, post2) and all(np.array_equal(a, b) for a, b in zip(rates, again))
    for f, g in zip(fine, fl.fine_posteriors()):
        assert (f is None) == (g is None)
        if f is not None:
            assert f.cells == g.cells and np.array_equal(f.points, g.points) and np.array_equal(f.weights, g.weights)
    learned = fleet.with_rates(rates)
    assert [r.shape for r in learned.rates] == [r.shape for r in fleet.rates]


# ---- the fine refinement ---------------------------------------------------------------------------------
SHARP_NODES = [(101.0, 64.0), (128.0, 101.0)]  # 4.1 and 5 m from the nearest candidate of the 10 m grid, 1 m from
# the nearest point of the 2 m fine lattice (odd coordinates); the first 4 m from a building's wall


@pytest.fixture(scope="module")
def sharp():
    """The two-UAV scenario, near-noiseless (0.1 dB shadowing), the unknown nodes between coarse candidates."""
    d = _dict()
    uav = dict(d.pop("uav"), battery=10.0, samples_per_step=8)
    d["uavs"] = [dict(uav, altitude=ALTITUDES[0]), dict(uav, altitude=ALTITUDES[1], start=[100.0, 50.0], battery=9.0)]
    for z in ("los", "nlos"):
        d["channel"][z]["sigma_db"] = 0.1
    d["nodes"][1]["position"], d["nodes"][2]["position"] = map(list, SHARP_NODES)
    return scenario_from_dict(d, origin="fleet learner test (sharp)")


@pytest.fixture(scope="module")
def sharp_run(sharp):
    fleet = Fleet.from_scenario(sharp)
    logs = _logs(sharp, fleet, 3, seed=5)
    fl = FleetLearner(sharp, fleet)
    fl.add_logs(logs)
    rates, post = fl.update()
    return fleet, logs, fl, rates, post


def test_refinement_locates_a_node_between_coarse_grid_points(sharp, sharp_run):
    # catches: a fine grid that is not scored (the coarse answer returned), fine sums of the wrong node or at the
    # wrong altitude, a fine point's class from its coarse cell's centre
    fleet, logs, fl, rates, post = sharp_run
    assert fl.grid_m == 10.0
    truth = np.array(SHARP_NODES)
    assert np.linalg.norm(fl.cand[:, None] - truth[None], axis=2).min(axis=0) == pytest.approx([np.hypot(4, 1), 5.0])
    fine = fl.fine_posteriors()
    assert all(isinstance(f, FinePosterior) for f in fine)
    err = np.linalg.norm(fl.estimates()[fl.unknown] - truth, axis=1)
    coarse = np.linalg.norm(fl.estimates(post)[fl.unknown] - truth, axis=1)
    assert (err < fl.grid_m / 4).all()  # no coarse candidate is nearer than 0.41 grid_m
    assert (coarse > fl.grid_m / 4).all()  # the same rows on the coarse grid alone
    assert (fl.radius90()[fl.unknown] < fl.grid_m / 4).all()
    # the fine sums: every UAV's rows of the node at the fine point, each at its own altitude and class
    for row, (k, f) in enumerate(zip(fl.unknown, fine)):
        key = f.cells[int(f.cell_of[np.argmax(f.weights)])]
        sums = fl._cell_sums(fl._cell(key), row)
        pts = f.points[f.cell_of == f.cells.index(key)]
        for i in (0, len(pts) // 2, len(pts) - 1):
            assert np.allclose(sums[i], _hand_sums(sharp, logs, k, pts[i], ALTITUDES), rtol=1e-11, atol=1e-9)


def test_fine_posterior_sums_to_one_inside_its_cells(sharp, sharp_run):
    # catches: weights not normalised, points outside the cells they claim or inside a building, a fine lattice
    # that does not cover its cell, cells far from the coarse support
    fleet, logs, fl, rates, post = sharp_run
    g, h = fl.grid_m, fl.grid_m / 5
    boxes = sharp.uav_city.boxes
    for row, f in enumerate(fl.fine_posteriors()):
        assert f.weights.sum() == pytest.approx(1.0, abs=1e-12) and (f.weights >= 0).all()
        ij = np.floor(f.points / g).astype(int)
        assert [tuple(c) for c in ij] == [f.cells[i] for i in f.cell_of]  # each point inside its own cell
        # every point of a cell off the buildings: the cell's 5 x 5 points at (i + 0.1 + 0.2 a) g
        for i, (a, b) in enumerate(f.cells):
            sub = np.arange(5) * h + h / 2
            want = np.array([(a * g + x, b * g + y) for x in sub for y in sub])
            wx, wy = want[:, None, 0], want[:, None, 1]
            inside = ((wx > boxes[:, 0]) & (wx < boxes[:, 2]) & (wy > boxes[:, 1]) & (wy < boxes[:, 3])
                      & (boxes[:, 4] > sharp.node_height)).any(axis=1)
            assert np.allclose(np.sort(f.points[f.cell_of == i], axis=0), np.sort(want[~inside], axis=0))
        # the cells: the coarse support (>= 1e-3 of the top candidate) and the 4 best local maxima of the coarse
        # likelihood (brute force: no better candidate among the 8 grid neighbours), grown by <= `expand` rings
        ll = fl.log_likelihood(*fl.channel())[row]
        near = np.linalg.norm(fl.cand[:, None] - fl.cand[None], axis=2) < 1.5 * g
        maxima = np.flatnonzero([(ll[i] >= ll[near[i]]).all() for i in range(len(ll))])
        basins = maxima[np.argsort(-ll[maxima], kind="stable")][:FineConfig().basins + 1]
        top = np.vstack([fl.cand[post[row] >= 1e-3 * post[row].max()], fl.cand[basins]])
        core = np.unique(np.floor(top / g).astype(int), axis=0)
        ring = np.abs(np.array(f.cells)[:, None, :] - core[None]).max(axis=2).min(axis=1)
        assert (ring <= FineConfig().expand).all() and (ring == 0).sum() == len(core)
        est = fl.estimates()[fl.unknown[row]]
        assert np.allclose(est, (f.weights[:, None] * f.points).sum(axis=0))


def test_refinement_off_is_the_coarse_update(sharp, sharp_run):
    # catches: the switch leaving the refinement on, refinement touching the anchors or the channel, the
    # refined nodes' columns unchanged
    fleet, logs, fl, rates, post = sharp_run
    off = FleetLearner(sharp, fleet, config=fl.config, fine=None)
    off.add_logs(logs)
    coarse, post0 = off.update()
    assert np.array_equal(post0, post) and off.fine_posteriors() == [None, None]
    assert np.array_equal(off.estimates(), fl.estimates(post))
    for u in range(fleet.n):  # the coarse update: the in-flight learner's rates on the pooled posterior
        assert np.array_equal(coarse[u], off.learners[u].node_rates(*off.channel(), post))
        a = fl.known
        assert np.array_equal(rates[u][..., a], coarse[u][..., a])
        assert not np.allclose(rates[u][..., ~a], coarse[u][..., ~a], rtol=1e-3)


def test_a_certain_fine_posterior_gives_the_rates_of_that_world(sharp, sharp_run, monkeypatch):
    # catches: a fine point's rate-table index of another point or of its cell's centre, the wrong UAV's
    # sample points, a swapped axis
    fleet, logs, fl, _, _ = sharp_run
    line, _, sigma = fl.channel()
    post = fl.posterior(*fl.channel())
    monkeypatch.setattr(fl, "channel", lambda *a: (line, np.zeros((2, 2, 2)), sigma))
    monkeypatch.setattr(fl, "posterior", lambda *a: post)
    fine, picks = fl.fine_posteriors(), []
    for f, t in zip(fine, SHARP_NODES):  # all mass on the fine point nearest (-3, 1) m off the truth
        j = int(np.argmin(np.linalg.norm(f.points - (np.array(t) + [-3.0, 1.0]), axis=1)))
        f.weights = np.eye(len(f.points))[j]
        picks.append(f.points[j])
    assert np.linalg.norm(fl.cand[:, None] - np.array(picks)[None], axis=2).min() > 2  # no coarse candidate
    monkeypatch.setattr(fl, "_refine", lambda *a: fine)
    rates, _ = fl.update()
    nodes = sharp.nodes_xy.copy()
    nodes[fl.unknown] = picks
    for u in range(fleet.n):
        want = step_rates(World.from_scenario(sharp.for_uav(u), nodes_xy=nodes, channel=_Line(line, sigma),
                                              uav_map=True))
        assert np.allclose(rates[u], want, rtol=2e-3, atol=1e-9)
    assert np.allclose(fl.estimates()[fl.unknown], picks)


def test_fine_config_is_checked(duo):
    with pytest.raises(LearningError, match="fine: needs integers sub"):
        FineConfig(sub=0)
    with pytest.raises(LearningError, match="fine: a FineConfig or None"):
        FleetLearner(duo, Fleet.from_scenario(duo), fine=True)
