"""Fleet training runs (docs/model.md section 15): scored over the best-known joint plan, what each episode
flew, same seed same run, resume equals the unbroken run, refusals in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from skyharvest.agents import registry
from skyharvest.agents.train import train
from skyharvest.errors import SkyharvestError
from skyharvest.fleet import Fleet
from skyharvest.fleet_planner import joint_optimum
from skyharvest.scenario import scenario_from_dict
from skyharvest.settings import parse_settings

FLEET_METHODS = [s.name for s in registry.specs() if s.fleet]


def tiny_fleet():
    """Two UAVs at one altitude over a 200 x 150 m generated city (exact joint DP), three nodes, one anchor."""
    ch = {"tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": 0.0,
          "los": {"alpha": 2.27, "beta_db": -30.0, "sigma_db": 1.4142135623730951},
          "nlos": {"alpha": 3.64, "beta_db": -35.0, "sigma_db": 2.23606797749979}}
    return scenario_from_dict({
        "city": {"generator": {"size": [200.0, 150.0], "block": [40.0, 60.0], "street": 20.0, "lots": [1, 1],
                               "seed": 3}},
        "uavs": [{"start": [0.0, 0.0], "end": [150.0, 100.0], "altitude": 60.0, "step": 50.0, "battery": 7.0,
                  "samples_per_step": 3},
                 {"start": [50.0, 0.0], "end": [200.0, 150.0], "altitude": 60.0, "step": 50.0, "battery": 6.5,
                  "samples_per_step": 3}],
        "channel": ch,
        "nodes": [{"position": [10.0, 140.0], "known": True}, {"position": [190.0, 5.0]},
                  {"position": [100.0, 90.0]}]}, origin="tiny fleet")


def cfg(**model):
    return parse_settings({"dqn": {"hidden": [32, 32], "learning_starts": 16, "batch_size": 16},
                           "model": {"sim_schedule": "fixed", "sim_episodes": 16, **model}})


@pytest.fixture(scope="module")
def sc():
    return tiny_fleet()


def _curve(res):
    return [(c["score"], c["expected_data"], json.dumps(c["actions"]), json.dumps(c["flown_actions"]),
             c["flown_score"]) for c in res.curve]


def test_planning_curve_is_scored_over_the_exact_joint_optimum(sc):
    res = train(sc, "fleet-model-aided-dp", 0, 3, cfg())
    fleet = Fleet.from_scenario(sc)
    exact, _ = joint_optimum(fleet)
    assert res.exact and res.optimum == pytest.approx(exact, rel=1e-12) and res.upper_bound == pytest.approx(exact)
    for c in res.curve:
        assert len(c["actions"]) == 2 and len(c["flown_actions"]) == 2
        flight = fleet.fly(c["actions"])
        assert c["expected_data"] == pytest.approx(flight.expected_data, rel=1e-12)
        assert c["score"] == pytest.approx(c["expected_data"] / exact, rel=1e-12) and c["score"] <= 1 + 1e-9
        flown = fleet.fly(c["flown_actions"])
        # a plan is flown as planned: the flown flight is the previous plan, never overridden
        assert not any(any(o) for o in flown.overridden) and flown.conflicts == 0
        assert c["flown_score"] == pytest.approx(flown.expected_data / exact, rel=1e-12)
    # from the second episode on the flight flown is the plan scored after the episode before
    for prev, c in zip(res.curve, res.curve[1:]):
        assert c["flown_actions"] == prev["actions"]


def test_planning_learns_where_the_unknown_nodes_are(sc):
    res = train(sc, "fleet-model-aided-dp", 1, 3, cfg())
    first, last = res.curve[0]["localization_error_m"], res.curve[-1]["localization_error_m"]
    assert len(last) == 2 and max(last) < 30.0 and np.median(last) <= np.median(first) + 1e-9
    assert res.curve[-1]["score"] >= 0.9


@pytest.mark.parametrize("method", FLEET_METHODS)
def test_same_seed_same_run_and_resume_equals_unbroken(sc, method, tmp_path):
    a = train(sc, method, 4, 3, cfg())
    b = train(sc, method, 4, 3, cfg())
    assert _curve(a) == _curve(b)
    out = tmp_path / "run"
    train(sc, method, 4, 3, cfg(), out=out, stop_after=1)
    assert (out / "checkpoint.pt").exists() and not (out / "result.json").exists()
    c = train(sc, method, 4, 3, cfg(), out=out, resume=True)
    assert _curve(c) == _curve(a)
    saved = json.loads((out / "result.json").read_text())
    assert saved["fleet"] is True and saved["exact"] is True and len(saved["curve"]) == 3
    with pytest.raises(SkyharvestError, match=r"checkpoint was made with another seed; use another `out`"):
        train(sc, method, 5, 3, cfg(), out=out, resume=True)


def test_fleet_runs_refuse_what_they_do_not_read(sc, tmp_path):
    with pytest.raises(SkyharvestError, match=r"^`measurements`: fleet methods do not read a prior campaign$"):
        train(sc, "fleet-model-aided-dp", 0, 1, cfg(), measurements=tmp_path / "x.csv")
    with pytest.raises(SkyharvestError, match=r"is a fleet \(2 UAVs\); choose a fleet method \(fleet-"):
        train(sc, "model-aided-dp", 0, 1, cfg())
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(SkyharvestError, match=r"refused, not a data-only fleet checkpoint"):
        train(sc, "fleet-model-aided-dp", 0, 2, cfg(), out=tmp_path / "bad", resume=True)


def test_in_flight_learner_settings_reach_the_fleet_learner(sc):
    """model.in_flight_grid_m is the fleet learner's candidate grid (one setting, both learners)."""
    from skyharvest.agents.fleet_train import FleetRunContext, FleetWorldModel

    fine = FleetWorldModel(FleetRunContext(sc, 0, cfg(in_flight_grid_m=10.0))).learner
    coarse = FleetWorldModel(FleetRunContext(sc, 0, cfg(in_flight_grid_m=25.0))).learner
    assert fine.grid_m == 10.0 and coarse.grid_m == 25.0
