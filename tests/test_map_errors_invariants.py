"""Every clip, bound and invariant of the map-error generator (``map_errors.uav_map``), each reached on purpose.

The generator's rules, read from map_errors.py, and the test that makes each one bind:

1. round(missing * n) buildings left out, the others unchanged       -> test_missing_count_rounds_and_keeps_rows
2. heights + N(0, height_sd^2) clipped below at 1 m                  -> test_height_noise_is_clipped_at_both_ends
3. ... and above at altitude - 1 m (at least 1 m)                    -> same, and test_a_uav_below_2_m_clips_every_height_to_1_m
4. a building whose noisy height would cover an anchor keeps its true height
                                                                     -> test_a_building_never_grows_over_an_anchor
5. ... unless the true building already covers it (then noisy)       -> test_an_anchor_inside_a_true_building_is_not_protected
6. "covers" is strict: an anchor on a wall is not inside              -> test_an_anchor_on_a_wall_is_not_protected
7. round(added * n) phantoms, each a true building's footprint size  -> test_phantom_count_rounds_and_copies_true_sizes
8. phantom width clipped to the map's x extent, depth to its y extent -> test_a_phantom_wider_or_deeper_than_the_map_is_clipped_to_it
9. phantom placed inside the map, over the whole (non-square) map    -> test_phantoms_spread_over_the_whole_non_square_map
10. phantom height clipped to altitude - 1 m (at least 1 m)          -> test_phantom_height_stays_below_the_uav
11. a phantom over an anchor is redrawn                             -> test_a_phantom_over_an_anchor_is_redrawn
12. ... and dropped after PHANTOM_TRIES failures                     -> test_a_phantom_that_always_covers_an_anchor_is_dropped
13. "covers" looks at the anchor's height: a low phantom may stand under it
                                                                     -> test_a_phantom_lower_than_the_anchor_is_kept
14. the description counts what was drawn                           -> in 1, 7 and 12
15. no buildings: phantoms refused, the rest a no-op                 -> test_a_city_without_buildings

Each test names in a comment the one-line bugs it was checked to catch (planted in a scratch copy of src).
"""

import numpy as np
import pytest

from skyharvest.city import City
from skyharvest.errors import ScenarioError
from skyharvest.map_errors import MIN_HEIGHT_M, PHANTOM_TRIES, uav_map
from skyharvest.scenario_spec import MapErrorsSpec

SIZE = (90.0, 50.0)


def spec(**kw):
    return MapErrorsSpec(**kw)


def city(*boxes, size=SIZE):
    return City("asym", size, np.array(boxes, dtype=float).reshape(-1, 5))


def ten_boxes():
    """Ten disjoint 4 m x 3 m buildings, heights 5 ... 14 m, spread over the 90 x 50 map."""
    return city(*[(8.0 * k + 1, 2.0 + 4 * k, 8.0 * k + 5, 5.0 + 4 * k, 5.0 + k) for k in range(10)])


def draw(c, anchors=(), node_height=1.5, altitude=30.0, **kw):
    return uav_map(c, spec(**kw), np.array(anchors, dtype=float).reshape(-1, 2), node_height, altitude)


def test_missing_count_rounds_and_keeps_rows():
    # catches: map_errors.py `n_missing = int(round(spec.missing * n))` -> `int(spec.missing * n)`; `keep[...] =
    # False` -> `= True`
    c = ten_boxes()
    for missing, gone in ((0.29, 3), (0.04, 0), (0.06, 1), (1.0, 10)):
        m = draw(c, missing=missing, seed=3)
        assert len(m.boxes) == 10 - gone, missing
        assert all((c.boxes == row).all(axis=1).any() for row in m.boxes)  # the kept ones are untouched
        assert f"{gone} missing" in m.meta["description"]
    assert m.size == SIZE and m.name == "asym (UAV map)"


def test_height_noise_is_clipped_at_both_ends():
    # catches: `MIN_HEIGHT_M = 1.0` -> `0.0`; `top = max(MIN_HEIGHT_M, float(altitude) - 1.0)` -> `float(altitude)`;
    # the np.clip dropped; `boxes[:, HEIGHT] = np.where(protect, true[:, HEIGHT], noisy)` -> `true[:, HEIGHT]`
    c = ten_boxes()
    m = draw(c, height_sd=1000.0, seed=0, altitude=30.0)
    h = m.boxes[:, 4]
    np.testing.assert_array_equal(m.boxes[:, :4], c.boxes[:, :4])
    assert set(h) == {1.0, 29.0}  # sd 1000 m: every draw lands beyond a clip, both ends reached
    m = draw(c, height_sd=0.5, seed=0)
    assert 0 < np.abs(m.boxes[:, 4] - c.boxes[:, 4]).max() < 2.5  # unclipped noise of the asked size


def test_a_uav_below_2_m_clips_every_height_to_1_m():
    # catches: `top = max(MIN_HEIGHT_M, float(altitude) - 1.0)` -> `float(altitude) - 1.0` (np.clip with
    # min > max returns the max: 0.5 m); phantom `max(MIN_HEIGHT_M, altitude - 1.0)` -> `altitude - 1.0`
    c = ten_boxes()
    m = draw(c, height_sd=3.0, added=0.2, seed=1, altitude=1.5, node_height=0.0)
    assert len(m.boxes) == 12 and (m.boxes[:, 4] == MIN_HEIGHT_M).all()


def _anchor_free_height(c, **kw):
    return draw(c, **kw).boxes[:, 4]


def test_a_building_never_grows_over_an_anchor():
    # catches: the `protect` mask dropped (`np.where(protect, ...)` -> `noisy`); `_covers(trial, ...)` ->
    # `_covers(true, ...)`; `z < boxes[:, None, HEIGHT]` -> `z > ...`
    low = city((20.0, 10.0, 40.0, 20.0, 1.0), (60.0, 30.0, 70.0, 45.0, 1.0))
    grown = 0
    for seed in range(12):
        free = _anchor_free_height(low, height_sd=10.0, seed=seed)
        m = draw(low, anchors=[(30.0, 15.0)], node_height=2.0, height_sd=10.0, seed=seed)
        assert m.boxes[0, 4] == (1.0 if free[0] > 2.0 else free[0])  # would cover the anchor: true height kept
        assert m.boxes[1, 4] == free[1]  # the other building is noisy as drawn
        grown += free[0] > 2.0
    assert 3 <= grown <= 9  # both branches reached


def test_an_anchor_inside_a_true_building_is_not_protected():
    # catches: `protect = _covers(trial, ...) & ~_covers(true, ...)` -> `_covers(trial, ...)` (the true height kept)
    tall = city((20.0, 10.0, 40.0, 20.0, 25.0))
    for seed in range(4):
        free = _anchor_free_height(tall, height_sd=3.0, seed=seed)
        m = draw(tall, anchors=[(30.0, 15.0)], node_height=2.0, height_sd=3.0, seed=seed)
        assert m.boxes[0, 4] == free[0] != 25.0


def test_an_anchor_on_a_wall_is_not_protected():
    # catches: _covers `xy[None, :, 0] > boxes[:, None, X_MIN]` -> `>=` (an anchor on the wall counted inside)
    low = city((20.0, 10.0, 40.0, 20.0, 1.0))
    changed = 0
    for seed in range(8):
        free = _anchor_free_height(low, height_sd=10.0, seed=seed)
        m = draw(low, anchors=[(20.0, 15.0)], node_height=2.0, height_sd=10.0, seed=seed)
        assert m.boxes[0, 4] == free[0]
        changed += free[0] > 2.0
    assert changed >= 2


def test_phantom_count_rounds_and_copies_true_sizes():
    # catches: `n_added = int(round(spec.added * n))` -> `int(spec.added * n)`; `t = true[rng.integers(n)]` ->
    # `true[0]` (the height is then always 5 m: caught only if a drawn height differs, see the assert on heights)
    c = ten_boxes()
    m = draw(c, added=0.27, seed=5)
    assert len(m.boxes) == 13 and "3 added" in m.meta["description"]
    np.testing.assert_array_equal(m.boxes[:10], c.boxes)
    for b in m.boxes[10:]:
        assert (b[2] - b[0], b[3] - b[1]) == pytest.approx((4.0, 3.0))
        assert b[4] in c.boxes[:, 4]
    assert len(set(m.boxes[10:, 4])) > 1  # copied from different true buildings


@pytest.mark.parametrize("box, x_range, y_range", [
    ((-20.0, 5.0, 100.0, 20.0, 10.0), (0.0, 90.0), None),   # 120 m wide on a 90 m map: x spans the map
    ((5.0, -10.0, 15.0, 70.0, 10.0), None, (0.0, 50.0)),    # 80 m deep on a 50 m map: y spans the map
])
def test_a_phantom_wider_or_deeper_than_the_map_is_clipped_to_it(box, x_range, y_range):
    # catches: `w, d = min(t[X_MAX] - t[X_MIN], lx), min(t[Y_MAX] - t[Y_MIN], ly)` -> without the min (x0 drawn from
    # uniform(0, negative)), or `min(..., ly)` for the width / `min(..., lx)` for the depth (axes swapped)
    for seed in range(3):
        p = draw(city(box), added=1.0, seed=seed).boxes[1]
        assert 0.0 <= p[0] and p[2] <= 90.0 and 0.0 <= p[1] and p[3] <= 50.0
        if x_range:
            assert (p[0], p[2]) == x_range and p[3] - p[1] == pytest.approx(15.0)
        else:
            assert (p[1], p[3]) == y_range and p[2] - p[0] == pytest.approx(10.0)


def test_phantoms_spread_over_the_whole_non_square_map():
    # catches: `x0, y0 = rng.uniform(0.0, lx - w), rng.uniform(0.0, ly - d)` -> `rng.uniform(0.0, ly - w)` for x0
    # (phantoms crowd into x < 50) or `rng.uniform(0.0, lx - d)` for y0 (phantoms leave the map through y = 50)
    c = ten_boxes()
    ph = np.concatenate([draw(c, added=1.0, seed=s).boxes[10:] for s in range(4)])
    assert len(ph) == 40
    assert (ph[:, 0] >= 0).all() and (ph[:, 2] <= 90).all() and (ph[:, 1] >= 0).all() and (ph[:, 3] <= 50).all()
    assert ph[:, 2].max() > 70 and ph[:, 0].min() < 20 and ph[:, 3].max() > 40  # the whole extent is used


def test_phantom_height_stays_below_the_uav():
    # catches: `min(t[HEIGHT], max(MIN_HEIGHT_M, altitude - 1.0))` -> `t[HEIGHT]` or `min(t[HEIGHT], altitude)`
    c = city((10.0, 10.0, 20.0, 20.0, 50.0))
    assert draw(c, added=1.0, altitude=30.0, seed=0).boxes[1, 4] == 29.0
    assert draw(c, added=1.0, altitude=80.0, seed=0).boxes[1, 4] == 50.0


def test_a_phantom_over_an_anchor_is_redrawn():
    # catches: the anchor check dropped (`if not _covers(...)` -> `if True`); an 80 x 40 phantom on the 90 x 50 map covers the anchor (5, 25) exactly when x0 < 5 (half the draws)
    c = city((5.0, 5.0, 85.0, 45.0, 10.0))
    x0 = np.array([draw(c, anchors=[(5.0, 25.0)], added=1.0, seed=s).boxes[1, 0] for s in range(16)])
    free = np.array([draw(c, added=1.0, seed=s).boxes[1, 0] for s in range(16)])
    assert (free < 5.0).sum() >= 4  # without the anchor, many first draws would cover it
    assert (x0 >= 5.0).all() and (x0 <= 10.0).all()


def test_a_phantom_that_always_covers_an_anchor_is_dropped():
    # catches: a phantom appended after PHANTOM_TRIES failures (`else: phantoms.append(box)` on the loop),
    # description counting `n_added` instead of the phantoms placed
    c = city((5.0, 5.0, 85.0, 45.0, 10.0))  # any placement covers (45, 25)
    m = draw(c, anchors=[(45.0, 25.0)], added=1.0, seed=0)
    np.testing.assert_array_equal(m.boxes, c.boxes)
    assert "0 added" in m.meta["description"]
    assert PHANTOM_TRIES == 100


def test_a_phantom_lower_than_the_anchor_is_kept():
    # catches: `_covers(box[None], anchors_xy, node_height)` -> `_covers(box[None], anchors_xy, 0.0)` (height ignored)
    c = city((5.0, 5.0, 85.0, 45.0, 1.0))
    m = draw(c, anchors=[(45.0, 25.0)], node_height=2.0, added=1.0, seed=0)
    assert len(m.boxes) == 2 and m.boxes[1, 4] == 1.0 and "1 added" in m.meta["description"]


def test_a_city_without_buildings():
    # catches: the `spec.added > 0 and n == 0` guard dropped (rng.integers(0) raises a ValueError traceback)
    empty = city()
    with pytest.raises(ScenarioError, match="map_errors.added"):
        draw(empty, added=0.5)
    m = draw(empty, missing=0.5, height_sd=2.0)
    assert len(m.boxes) == 0
