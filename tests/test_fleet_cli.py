"""Fleets on the command line: the oracle's fleet JSON, fleet suites, and methods refused on the wrong kind of
scenario (docs/model.md section 15)."""

from __future__ import annotations

import json
import tomllib
from importlib import resources

import numpy as np
import pytest

from skyharvest.cli import main
from skyharvest.errors import SkyharvestError
from skyharvest.experiments.suite import draw_scenario, write_suite
from skyharvest.fleet import Fleet
from skyharvest.scenario import load_scenario, scenario_from_text


def _toml(d: dict) -> str:
    out = []
    for key in ("city", "channel"):
        out.append(f"[{key}]")
        for k, v in d[key].items():
            if isinstance(v, dict):
                out.append(f"{k} = {{ " + ", ".join(f"{a} = {json.dumps(b)}" for a, b in v.items()) + " }")
            else:
                out.append(f"{k} = {json.dumps(v)}")
    for u in d["uavs"]:
        out.append("[[uavs]]")
        out += [f"{k} = {json.dumps(v)}" for k, v in u.items()]
    for n in d["nodes"]:
        out.append("[[nodes]]")
        out += [f"{k} = {json.dumps(v)}" for k, v in n.items()]
    return "\n".join(out) + "\n"


def _paper_as_fleet() -> dict:
    text = (resources.files("skyharvest") / "data" / "scenarios" / "paper.toml").read_text()
    d = tomllib.loads(text)
    d["uavs"] = [d.pop("uav")]
    return d


def _two_uavs(tmp_path) -> str:
    d = _paper_as_fleet()
    # a 200 x 150 m corner of the paper's geometry: small enough for the exact joint DP
    d["city"] = {"generator": {"size": [200.0, 150.0], "block": [40.0, 60.0], "street": 20.0, "lots": [1, 1],
                               "seed": 3}}
    d["uavs"] = [{"start": [0.0, 0.0], "end": [150.0, 100.0], "altitude": 60.0, "step": 50.0, "battery": 7.0,
                  "samples_per_step": 3},
                 {"start": [50.0, 0.0], "end": [200.0, 150.0], "altitude": 60.0, "step": 50.0, "battery": 6.5,
                  "samples_per_step": 3}]
    d["nodes"] = [{"position": [10.0, 140.0], "known": True}, {"position": [190.0, 5.0]},
                  {"position": [100.0, 90.0]}]
    path = tmp_path / "two.toml"
    path.write_text(_toml(d))
    return str(path)


def test_oracle_json_of_a_one_entry_fleet_is_the_paper_oracle(tmp_path, capsys):
    """A one-entry [[uavs]] is today's scenario: the single-UAV JSON keys and the conformance value."""
    path = tmp_path / "paper1.toml"
    path.write_text(_toml(_paper_as_fleet()))
    assert not load_scenario(path).is_fleet
    assert main(["oracle", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"optimal_expected_data", "actions", "trajectory"}
    assert round(out["optimal_expected_data"], 4) == 130.8009


def test_oracle_json_of_a_fleet(tmp_path, capsys):
    path = _two_uavs(tmp_path)
    assert main(["oracle", path, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"best_expected_data", "upper_bound", "exact", "actions", "trajectories"}
    assert out["exact"] is True and len(out["actions"]) == 2
    assert out["upper_bound"] == pytest.approx(out["best_expected_data"], rel=1e-12)
    fleet = Fleet.from_scenario(load_scenario(path))
    flight = fleet.fly(out["actions"])
    # the printed actions are a whole, safe, separated joint flight worth what is printed
    assert flight.expected_data == pytest.approx(out["best_expected_data"], rel=1e-12)
    assert not any(any(o) for o in flight.overridden) and flight.conflicts == 0
    # each trajectory starts at its UAV's start and is one cell longer than its actions
    sc = load_scenario(path)
    for u, (acts, traj) in enumerate(zip(out["actions"], out["trajectories"])):
        assert len(traj) == len(acts) + 1 and traj[0] == list(sc.uavs[u].start) and traj[-1] == list(sc.uavs[u].end)


def test_oracle_text_and_plot_of_a_fleet(tmp_path, capsys):
    path = _two_uavs(tmp_path)
    png = tmp_path / "f.png"
    assert main(["oracle", path, "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "exact optimum" in text and "uav 0 (" in text and "uav 1 (" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("method, scenario, needle", [
    ("model-aided-dp", "fleet-paper", "is a fleet (3 UAVs); choose a fleet method"),
    ("fleet-model-aided-dp", "paper", "is a fleet method; builtin scenario paper has one UAV"),
])
def test_methods_refused_on_the_other_kind_of_scenario(method, scenario, needle, capsys):
    assert main(["train", scenario, "--method", method, "--real-episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_fleet_suite_is_a_deterministic_fleet_of_the_same_draws(tmp_path):
    a = write_suite(tmp_path / "a", 4, seed=5, uavs=3)
    b = write_suite(tmp_path / "b", 4, seed=5, uavs=3)
    for x, y in zip(a, b):
        assert x.toml == y.toml and x.city_json == y.city_json
    for i, s in enumerate(a):
        single = draw_scenario(5, i)
        sc = load_scenario(tmp_path / "a" / f"s5u3_{i:03d}.toml")
        assert len(sc.uavs) == 3 and sc.is_fleet
        one = scenario_from_text(single.toml.replace(f"s5_{i:03d}.city.json", str(tmp_path / "a" / f"s5u3_{i:03d}.city.json")))
        # UAV 0, the channel and the nodes are the one-UAV draw's
        assert sc.uavs[0] == one.uav and sc.spec.channel == one.spec.channel and sc.spec.nodes == one.spec.nodes
        starts = {(u.altitude, tuple(u.start)) for u in sc.uavs}
        assert len(starts) == 3  # no two UAVs at one altitude share a start
        lat0 = Fleet.from_scenario(sc).worlds[0].lattice
        for u in sc.uavs[1:]:
            assert np.abs(np.subtract(u.start, sc.uavs[0].start)).sum() / lat0.step <= 3 + 1e-9
    with pytest.raises(SkyharvestError, match=r"`uavs`: must be a whole number 1\.\.16 \(got 0\)"):
        write_suite(tmp_path / "c", 2, seed=5, uavs=0)


def test_sweep_refuses_a_method_of_the_other_kind_before_any_run(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "paper", "--methods", "fleet-model-aided-dp", "--seeds", "1", "--real-episodes", "1",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "fleet-model-aided-dp cannot run on paper (a one-UAV scenario)" in err and err.count("\n") == 1
    assert not out.exists()  # refused before anything is written


def test_builtin_fleets_are_what_the_docs_say():
    """fleet-paper: the paper's city, 3 UAVs at 55/60/65 m, 10 nodes with 3 anchors; fleet-city: 4 UAVs, two
    pairs sharing an altitude, 16 nodes with 4 anchors, 4 holding finite data (README, Fleets)."""
    fp = load_scenario("fleet-paper")
    assert [u.altitude for u in fp.uavs] == [55.0, 60.0, 65.0]
    assert len(fp.nodes_xy) == 10 and int(fp.known.sum()) == 3 and not np.isfinite(fp.data_caps).any()
    assert fp.city.size == load_scenario("paper").city.size and np.array_equal(fp.city.boxes, load_scenario("paper").city.boxes)
    fc = load_scenario("fleet-city")
    assert [u.altitude for u in fc.uavs] == [60.0, 70.0, 60.0, 70.0] and fc.is_fleet
    assert len(fc.nodes_xy) == 16 and int(fc.known.sum()) == 4 and int(np.isfinite(fc.data_caps).sum()) == 4
