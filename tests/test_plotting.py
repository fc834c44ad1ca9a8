"""Fig. 2 labels: hover counts at nearby points never overlap (nor a node label), and each reads as its own
point's label: the placement logic on its own, and on a drawn figure measured by matplotlib."""

import itertools

import numpy as np
import pytest

from skyharvest.plotting import HOVER_LABEL, LABEL_GAP, place_labels, text_extent, world_figure


def _boxes(anchors, sizes, offsets, scale=1.0):
    return [(ax + dx * scale, ay + dy * scale - h, ax + dx * scale + w, ay + dy * scale)
            for (ax, ay), (w, h), (dx, dy) in zip(anchors, sizes, offsets)]


def _disjoint(boxes) -> bool:
    return all(not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])
               for a, b in itertools.combinations(boxes, 2))


def _dist(box, p):
    return np.hypot(max(box[0] - p[0], 0, p[0] - box[2]), max(box[1] - p[1], 0, p[1] - box[3]))


@pytest.mark.parametrize("anchors", [
    [(100, 100), (130, 100), (160, 100), (190, 100)],  # a row of adjacent cells, 30 px apart
    [(100, 100), (100, 130), (130, 100), (130, 130)],  # a 2 x 2 block
    [(100, 100)] * 5,  # the same point five times: labels must stack
])
def test_placed_labels_never_overlap(anchors):
    sizes = [(63, 13)] * len(anchors)
    offsets, leader = place_labels(anchors, sizes)
    boxes = _boxes(anchors, sizes, offsets)
    assert _disjoint(boxes)
    distinct = len(set(anchors)) == len(anchors)
    for i, (b, far) in enumerate(zip(boxes, leader)):
        if distinct and not far:  # a label without a leader line is nearest to its own point
            assert all(_dist(b, anchors[i]) < _dist(b, a) for j, a in enumerate(anchors) if j != i)


def test_isolated_label_keeps_its_place_and_obstacles_and_frame_are_avoided():
    offsets, leader = place_labels([(100, 100)], [(60, 12)])
    assert offsets == [LABEL_GAP] and leader == [False]  # below right, as before
    # the below-right spot is taken by an obstacle: the next candidate (above right)
    (dx, dy), = place_labels([(100, 100)], [(60, 12)], obstacles=[(105, 80, 200, 95)])[0]
    assert (dx, dy) == (8.0, 20.0)
    # next to the frame's right edge: the label goes to the left of its point
    (dx, dy), = place_labels([(190, 100)], [(60, 12)], frame=(0, 0, 200, 200))[0]
    assert dx == -8.0 - 60


def test_offsets_are_points_scaled_to_pixels():
    # at 2 px per point, boxes computed from the offsets (in points) must still be disjoint in pixels
    anchors, sizes = [(100, 100), (160, 100)], [(126, 26)] * 2
    offsets, _ = place_labels(anchors, sizes, points_to_px=2.0)
    assert _disjoint(_boxes(anchors, sizes, offsets, scale=2.0))


def test_figure_hover_labels_at_adjacent_cells_do_not_overlap(paper_world):
    # hovers at (150, 250) x1, (200, 250) x17, (200, 300) x2 and (250, 300) x1: four adjacent cells,
    # u5 at (195, 250) right next to them (the default places "hover x1" over "hover x17")
    path = [(100, 100), (150, 100), (150, 150), (150, 200), (150, 250), (150, 250), (200, 250)]
    path += [(200, 250)] * 17 + [(200, 300)] * 3 + [(250, 300)] * 2 + [(250, 350), (300, 350), (300, 400)]
    fig = world_figure(paper_world, np.array(path, dtype=float), title="adjacent hovers")
    ax = fig.axes[0]
    renderer = fig.canvas.get_renderer()
    labels = [t for t in ax.texts if t.get_gid() == HOVER_LABEL]
    assert sorted(t.get_text() for t in labels) == ["hover x1", "hover x1", "hover x17", "hover x2"]
    boxes = [text_extent(t, renderer) for t in labels]
    assert _disjoint(boxes)
    others = [text_extent(t, renderer) for t in ax.texts if t.get_gid() == "node-label"]  # u1..u6
    assert len(others) == 6 and _disjoint(boxes + [others[4]])  # none over u5's label
    frame = ax.get_window_extent(renderer).extents
    anchors = ax.transData.transform(np.array([t.xy for t in labels]))
    for i, (t, b) in enumerate(zip(labels, boxes)):
        assert frame[0] <= b[0] and b[2] <= frame[2] and frame[1] <= b[1] and b[3] <= frame[3]
        if not t.arrow_patch.get_visible():
            assert all(_dist(b, anchors[i]) < _dist(b, a) for j, a in enumerate(anchors) if j != i)


def test_a_lone_hover_is_labelled_below_right_without_a_leader(paper_world):
    path = [(100, 100), (150, 100)] + [(150, 100)] * 3
    fig = world_figure(paper_world, np.array(path, dtype=float))
    (label,) = [t for t in fig.axes[0].texts if t.get_gid() == HOVER_LABEL]
    assert label.get_text() == "hover x3" and tuple(label.xyann) == LABEL_GAP
    assert not label.arrow_patch.get_visible()


def test_at_the_frame_edge_the_label_goes_below_left_first():
    """label_candidates: the ring's order is below right, above right, below left, above left; a point
    10 px from the frame's right edge (the right-hand spots leave the frame) is labelled below left: the
    box's right edge 8 points left of the point, its top 8 below it, i.e. the offset (-8 - 60, -8)."""
    offsets, leader = place_labels([(190, 100)], [(60, 12)], frame=(0, 0, 200, 200))
    assert offsets == [(-8.0 - 60, -8.0)] and leader == [False]


def test_a_label_that_just_reaches_the_frame_edge_is_inside_it():
    """_inside is closed: a below-right box ending exactly on the frame's right edge (x1 = 132 + 8 + 60 =
    200) or its bottom edge stays where it is."""
    assert place_labels([(132, 100)], [(60, 12)], frame=(0, 0, 200, 200))[0] == [LABEL_GAP]
    assert place_labels([(100, 20)], [(60, 12)], frame=(0, 0, 200, 200))[0] == [LABEL_GAP]  # y0 = 20 - 8 - 12 = 0


def test_learned_channel_panel_curves_and_thinned_measurements(paper):
    """learn/plots.draw_channel: the learned and true curves of each class over ground distances 0 ..
    the map's diagonal (3D distance h .. hypot(diagonal, h)), the LoS curve with the LoS parameters
    (beta - 10 alpha log10 d, here with the true channel as the "learned" one), and the anchors'
    measurements thinned evenly to max_points, the first and the last kept."""
    from skyharvest.learn.log import MeasurementLog
    from skyharvest.learn.plots import draw_channel
    from skyharvest.plotting import plt

    rng = np.random.default_rng(0)
    log = MeasurementLog.for_scenario(paper)
    K = len(paper.nodes_xy)
    for _ in range(4):
        log.add_step(rng.uniform(0.0, 600.0, (10, 2)), rng.normal(-90.0, 5.0, (10, K)), flight=0)
    fig, ax = plt.subplots()
    try:
        draw_channel(ax, paper, log, paper.channel, max_points=7)
        lines = {ln.get_label(): ln for ln in ax.lines}
        h = paper.uav.altitude - paper.node_height
        for name, seg in (("LoS", paper.spec.channel.los), ("NLoS", paper.spec.channel.nlos)):
            d, g = lines[f"learned {name}"].get_xydata().T
            assert d[0] == pytest.approx(h) and d[-1] == pytest.approx(np.hypot(np.hypot(600.0, 800.0), h))
            np.testing.assert_allclose(g, seg.beta_db - 10.0 * seg.alpha * np.log10(d))
            np.testing.assert_allclose(lines[f"true {name}"].get_ydata(), g)
        _, _, gain = log.select(np.flatnonzero(paper.known))
        shown = np.concatenate([c.get_offsets()[:, 1] for c in ax.collections[:2]])
        assert len(shown) == 7 and {gain[0], gain[-1]} <= set(shown.tolist())
    finally:
        plt.close(fig)
