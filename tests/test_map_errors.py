"""Map errors: the UAV's map differs from the true city as specified, and only what the UAV infers uses it."""

import tomllib
from importlib import resources

import numpy as np
import pytest

from skyharvest.city import City
from skyharvest.geometry import los_reference
from skyharvest.learn.channel_net import anchor_training_set
from skyharvest.learn.pipeline import fly_random_safe, run_pipeline
from skyharvest.learn.learned_world import learned_world
from skyharvest.learn.log import MeasurementLog
from skyharvest.scenario import load_scenario, scenario_from_dict


def paper_dict(**map_errors) -> dict:
    d = tomllib.loads((resources.files("skyharvest") / "data" / "scenarios" / "paper.toml").read_text())
    if map_errors:
        d["map_errors"] = map_errors
    return d


def with_uav_city(scenario, boxes):
    """The same scenario, its UAV map replaced by hand-made boxes (to aim an error where a test needs it)."""
    sc = scenario_from_dict(paper_dict())
    sc.__dict__["uav_city"] = City("hand", sc.city.size, np.asarray(boxes, dtype=float))
    return sc


def test_without_map_errors_the_uav_knows_the_true_city(paper):
    assert paper.uav_city is paper.city and paper.uav_los_index is paper.los_index


def test_missing_buildings_are_a_subset_of_the_true_ones():
    sc = scenario_from_dict(paper_dict(missing=0.25, seed=4))
    true, known = sc.city.boxes, sc.uav_city.boxes
    assert len(known) == len(true) - round(0.25 * len(true))
    assert all((true == row).all(axis=1).any() for row in known)


def test_height_noise_keeps_footprints_and_has_the_asked_spread():
    sc = scenario_from_dict(paper_dict(height_sd=3.0, seed=1))
    true, known = sc.city.boxes, sc.uav_city.boxes
    np.testing.assert_array_equal(known[:, :4], true[:, :4])
    diff = known[:, 4] - true[:, 4]
    assert (diff != 0).mean() > 0.95
    assert abs(diff.mean()) < 3 * 3.0 / np.sqrt(len(diff)) and 2.4 < diff.std() < 3.6  # 186 draws of N(0, 9)
    assert known[:, 4].min() >= 1.0 and known[:, 4].max() <= sc.uav.altitude - 1.0


def test_phantom_buildings_copy_true_sizes_inside_the_map():
    sc = scenario_from_dict(paper_dict(added=0.2, seed=2))
    true, known = sc.city.boxes, sc.uav_city.boxes
    n_add = round(0.2 * len(true))
    assert len(known) == len(true) + n_add
    np.testing.assert_array_equal(known[: len(true)], true)
    sizes = {(round(b[2] - b[0], 9), round(b[3] - b[1], 9)) for b in true}
    for b in known[len(true):]:
        assert (round(b[2] - b[0], 9), round(b[3] - b[1], 9)) in sizes
        assert b[4] in true[:, 4]
        assert 0 <= b[0] and b[2] <= sc.city.size[0] and 0 <= b[1] and b[3] <= sc.city.size[1]


def test_no_anchor_is_ever_inside_the_uav_map():
    for seed in range(5):
        sc = scenario_from_dict(paper_dict(added=1.0, height_sd=10.0, seed=seed))
        anchors = sc.nodes_xy[sc.known]
        assert not sc.uav_city.inside_building(anchors, sc.node_height).any()


def test_an_anchor_above_a_low_roof_stays_above_it():
    d = paper_dict(height_sd=20.0, seed=0)
    d["city"] = {"file": "city.json"}
    d["channel"]["node_height"] = 2.0
    import json
    import tempfile
    from pathlib import Path

    folder = Path(tempfile.mkdtemp())
    (folder / "city.json").write_text(json.dumps({"name": "low", "size": [600.0, 800.0], "buildings": [
        {"x_min": 190.0, "y_min": 70.0, "x_max": 210.0, "y_max": 90.0, "height": 1.0},  # under anchor (200, 80)
        {"x_min": 400.0, "y_min": 400.0, "x_max": 420.0, "y_max": 420.0, "height": 30.0}]}))
    for seed in range(20):
        d["map_errors"]["seed"] = seed
        sc = scenario_from_dict(d, base=folder)
        assert sc.uav_city.boxes[0, 4] == 1.0 or sc.uav_city.boxes[0, 4] <= 2.0
        assert not sc.uav_city.inside_building(sc.nodes_xy[sc.known], 2.0).any()


def test_seeded_and_each_error_drawn_from_its_own_stream():
    a = scenario_from_dict(paper_dict(height_sd=2.0, missing=0.1, added=0.1, seed=5)).uav_city.boxes
    b = scenario_from_dict(paper_dict(height_sd=2.0, missing=0.1, added=0.1, seed=5)).uav_city.boxes
    c = scenario_from_dict(paper_dict(height_sd=2.0, missing=0.1, added=0.1, seed=6)).uav_city.boxes
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)
    # the height noise of the buildings kept does not depend on how many others are missing
    full = scenario_from_dict(paper_dict(height_sd=2.0, seed=5))
    part = scenario_from_dict(paper_dict(height_sd=2.0, missing=0.1, seed=5))
    true = full.city.boxes
    matched = 0
    for row in part.uav_city.boxes:
        same = np.flatnonzero((true[:, :4] == row[:4]).all(axis=1))
        if len(same) == 1:  # the EURECOM city has a few boxes sharing a footprint: skip those
            assert row[4] == full.uav_city.boxes[same[0], 4]
            matched += 1
    assert matched > 100


def test_the_truth_ignores_map_errors(paper_world):
    sc = scenario_from_dict(paper_dict(height_sd=5.0, missing=0.2, added=0.2, seed=0))
    w = sc.world()
    np.testing.assert_array_equal(w.los, paper_world.los)
    np.testing.assert_array_equal(w.mean_gain_db, paper_world.mean_gain_db)
    assert w.city is sc.city


def test_learner_and_learned_world_classify_by_the_uav_map(paper):
    """A phantom slab across the map's south makes the UAV believe links LoS truly are NLoS and vice versa."""
    sc = with_uav_city(paper, np.vstack([paper.city.boxes[40:], [[150.0, 120.0, 260.0, 140.0, 35.0]]]))
    log = MeasurementLog.for_scenario(sc)
    fly_random_safe(sc.world(), log, 2, seed=0)
    data = anchor_training_set(log, sc)
    anchors = np.flatnonzero(sc.known)
    pts, count, _, _ = log.point_statistics(anchors)
    uav = np.column_stack([pts, np.full(len(pts), sc.uav.altitude)])
    nodes = np.column_stack([sc.nodes_xy[anchors], np.full(len(anchors), sc.node_height)])
    believed = los_reference(sc.uav_city.boxes, uav[:, None, :], nodes[None, :, :])  # brute force, UAV map
    truth = los_reference(sc.city.boxes, uav[:, None, :], nodes[None, :, :])
    have = count > 0
    np.testing.assert_array_equal(data.los, believed[have])
    assert (believed[have] != truth[have]).sum() > 20
    est = [type("E", (), {"node": k, "position": sc.nodes_xy[k]})() for k in np.flatnonzero(~sc.known)]
    lw = learned_world(sc, _TrueCurve(paper), est)
    upts = np.column_stack([lw.points_xy, np.full(len(lw.points_xy), sc.uav.altitude)])
    unodes = np.column_stack([sc.nodes_xy, np.full(len(sc.nodes_xy), sc.node_height)])
    np.testing.assert_array_equal(lw.los, los_reference(sc.uav_city.boxes, upts[:, None, :], unodes[None, :, :]))
    assert lw.city is sc.uav_city


class _TrueCurve:
    """The true segmented curves as a 'learned' channel (only mean_gain_db and sigma_db are used)."""

    def __init__(self, scenario):
        self.ch = scenario.channel

    def mean_gain_db(self, d, phi, los):
        return self.ch.mean_gain_db(d, phi, los)

    def sigma_db(self, los):
        return self.ch.sigma_db(los)


def test_localizer_never_places_a_node_inside_a_building_of_the_uav_map(paper):
    """Node 4 (195, 250) under a phantom building: the UAV cannot believe it is there, so its estimate lies
    outside the phantom (without it, node 4 is found within a metre or so: tests of learn/, README)."""
    phantom = [180.0, 235.0, 210.0, 265.0, 20.0]
    sc = with_uav_city(paper, np.vstack([paper.city.boxes, [phantom]]))
    est = {e.node: e for e in run_pipeline(sc, flights=3, seed=0).estimates}
    x, y = est[4].position
    assert not (phantom[0] < x < phantom[2] and phantom[1] < y < phantom[3])
    assert est[4].error_m >= 10.0  # at least the distance to the phantom's nearest wall


@pytest.mark.parametrize("scenario", ["paper", "paper-raytraced"])
def test_map_errors_combine_with_either_channel(scenario):
    sc = load_scenario(scenario)
    assert sc.uav_city is sc.city
