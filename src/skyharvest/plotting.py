"""Figures in the style of the paper's Fig. 2: the city, the nodes, and a trajectory with hover counts."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.text import Text  # noqa: E402
from matplotlib.transforms import offset_copy  # noqa: E402

from ._io import atomic_write  # noqa: E402


def draw_city(ax, city, cmap: str = "Greys", colorbar: bool = True):
    """Buildings as rectangles shaded by height."""
    b = city.boxes
    rects = [Rectangle((x0, y0), x1 - x0, y1 - y0) for x0, y0, x1, y1, _ in b]
    # The colour map's lightest quarter is cut so that 5 m roofs stay visible on white streets, while
    # the colour bar still starts at 0 m.
    import matplotlib as mpl
    from matplotlib.colors import ListedColormap

    base = mpl.colormaps[cmap]
    pc = PatchCollection(rects, cmap=ListedColormap(base(np.linspace(0.26, 1.0, 256))), edgecolor="none",
                         alpha=0.85)
    pc.set_array(b[:, 4])
    pc.set_clim(0.0, max(city.max_height, 1.0))
    ax.add_collection(pc)
    lx, ly = city.size
    ax.set_xlim(0, lx)
    ax.set_ylim(0, ly)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if colorbar:
        ax.figure.colorbar(pc, ax=ax, shrink=0.7, label="building height [m]")
    return pc


def draw_nodes(ax, nodes_xy, known, estimates=None):
    """True nodes (anchors as triangles), and optionally estimated unknown nodes linked to the truth."""
    nodes_xy, known = np.asarray(nodes_xy), np.asarray(known, dtype=bool)
    ax.scatter(*nodes_xy[known].T, marker="^", s=90, c="tab:blue", edgecolors="k", zorder=5, label="anchor node")
    ax.scatter(*nodes_xy[~known].T, marker="o", s=70, c="tab:orange", edgecolors="k", zorder=5,
               label="unknown node (true)")
    for k, (x, y) in enumerate(nodes_xy):
        ax.annotate(f"u{k + 1}", (x, y), textcoords="offset points", xytext=(6, 6), fontsize=9, zorder=6,
                    gid="node-label")
    if estimates is not None:
        est = np.asarray(estimates)
        ax.scatter(*est[~known].T, marker="x", s=70, c="tab:red", zorder=6, label="unknown node (estimate)")
        for (x0, y0), (x1, y1) in zip(nodes_xy[~known], est[~known]):
            ax.plot([x0, x1], [y0, y1], c="tab:red", lw=0.8, ls=":", zorder=5)


def draw_trajectory(ax, trajectory, label="trajectory", color="tab:green"):
    """The flown path with arrows, and the number of hover steps written at each hover position."""
    t = np.asarray(trajectory, dtype=float)
    ax.plot(t[:, 0], t[:, 1], "-", c=color, lw=2, zorder=4, label=label)
    moves = np.any(t[1:] != t[:-1], axis=1)
    for (x0, y0), (x1, y1) in zip(t[:-1][moves], t[1:][moves]):
        ax.annotate("", (x1, y1), (x0, y0), arrowprops=dict(arrowstyle="->", color=color, lw=1.5), zorder=4)
    hovers: dict[tuple, int] = {}
    for a, b in zip(t[:-1], t[1:]):
        if np.all(a == b):
            hovers[tuple(a)] = hovers.get(tuple(a), 0) + 1
    for (x, y), n in hovers.items():
        ax.scatter([x], [y], s=160, facecolors="none", edgecolors=color, lw=2, zorder=5)
        # the leader line back to the point is shown only when the label had to move away (place_hover_labels)
        ax.annotate(f"hover x{n}", (x, y), textcoords="offset points", xytext=LABEL_GAP, color=color, fontsize=9,
                    fontweight="bold", zorder=6, ha="left", va="top", gid=HOVER_LABEL,
                    arrowprops=dict(arrowstyle="-", color=color, lw=0.8, shrinkA=1, shrinkB=7))
    ax.scatter(*t[0], marker="s", s=90, c="limegreen", edgecolors="k", zorder=6, label="start $v_I$")
    ax.scatter(*t[-1], marker="*", s=200, c="crimson", edgecolors="k", zorder=6, label="end $v_F$")
    place_hover_labels(ax)


HOVER_LABEL = "hover-label"
LABEL_GAP = (8.0, -8.0)  # points from the hover position to the label's nearest corner (below right)


def label_candidates(width: float, height: float, rings: int = 12, gap: float = 8.0, pad: float = 2.0):
    """Offsets (points) of a label's top-left corner from its point, nearest first: below right, above right,
    below left, above left, then the same one label height further out, and so on (a vertical stack)."""
    out = []
    for k in range(rings):
        below, above = -gap - k * (height + pad), gap + height + k * (height + pad)
        out += [(gap, below), (gap, above), (-gap - width, below), (-gap - width, above)]
    return out


def place_labels(anchors, sizes, obstacles=(), frame=None, points_to_px: float = 1.0):
    """Greedy placement of point labels; display units (pixels) in, offsets in points out.

    Each label, in order, takes the first of its ``label_candidates`` whose box meets no label placed
    before it and no obstacle, stays inside ``frame`` (if given), and is nearer to its own point than to
    any other labelled point (so it reads as that point's label). If no candidate does, it takes the first
    one that meets no other label, and is marked for a leader line. anchors (n, 2): the labelled points;
    sizes (n, 2): label widths and heights; obstacles, frame: boxes (x0, y0, x1, y1). The box of offset
    (dx, dy) is [ax + dx, ax + dx + w] x [ay + dy - h, ay + dy] (the offset is the top-left corner).
    Returns (offsets, leader) with leader[i] True where label i sits away from its point.
    """
    anchors, sizes = np.asarray(anchors, float).reshape(-1, 2), np.asarray(sizes, float).reshape(-1, 2)
    fixed, placed, offsets, leader = [tuple(b) for b in obstacles], [], [], []
    for i, ((axp, ayp), (w, h)) in enumerate(zip(anchors, sizes)):
        others = np.delete(anchors, i, axis=0)
        chosen = fallback = None
        for rank, (dx, dy) in enumerate(label_candidates(w / points_to_px, h / points_to_px)):
            x0, y1 = axp + dx * points_to_px, ayp + dy * points_to_px
            b = (x0, y1 - h, x0 + w, y1)
            if any(_overlap(b, q) for q in placed):
                continue
            if fallback is None:
                fallback = (dx, dy), b
            clear = not any(_overlap(b, q) for q in fixed) and (frame is None or _inside(b, frame))
            if clear and all(_distance(b, (axp, ayp)) < _distance(b, o) for o in others):
                chosen = (dx, dy), b, rank >= 4  # beyond the first ring: away from the point
                break
        if chosen is None:
            chosen = (*fallback, True)
        offsets.append(chosen[0])
        placed.append(chosen[1])
        leader.append(bool(chosen[2]))
    return offsets, leader


def _distance(box, point) -> float:
    """Euclidean distance from a point to a box (0 inside)."""
    dx = max(box[0] - point[0], 0.0, point[0] - box[2])
    dy = max(box[1] - point[1], 0.0, point[1] - box[3])
    return math.hypot(dx, dy)


def _overlap(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _inside(a, frame) -> bool:
    return a[0] >= frame[0] and a[1] >= frame[1] and a[2] <= frame[2] and a[3] <= frame[3]


def text_extent(t, renderer) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) in pixels of a text's letters alone (an annotation's leader line excluded)."""
    return tuple(Text.get_window_extent(t, renderer).extents)


def place_hover_labels(ax) -> None:
    """Move the hover labels of ``ax`` so that no two overlap, nor a node label or the legend.

    Positions are in display space, so call it again after the layout changes (``world_figure`` does,
    after ``tight_layout``); the saved PNG keeps the geometry, since offsets are in points.
    """
    labels = [t for t in ax.texts if t.get_gid() == HOVER_LABEL]
    if not labels:
        return
    fig = ax.figure
    renderer = fig.canvas.get_renderer()
    obstacles = [text_extent(t, renderer) for t in ax.texts if t.get_gid() != HOVER_LABEL and t.get_text()]
    legend = ax.get_legend()
    if legend is not None:
        obstacles.append(legend.get_window_extent(renderer).extents)
    anchors = ax.transData.transform(np.array([t.xy for t in labels], dtype=float))
    sizes = [(e[2] - e[0], e[3] - e[1]) for e in (text_extent(t, renderer) for t in labels)]
    # the hover circles (radius about 7 points) are obstacles too: a label never hides another hover
    r = 7.0 * fig.dpi / 72.0
    obstacles += [(x - r, y - r, x + r, y + r) for x, y in anchors]
    offsets, leader = place_labels(anchors, sizes, obstacles, ax.get_window_extent(renderer).extents,
                                   fig.dpi / 72.0)
    for t, off, far in zip(labels, offsets, leader):
        t.xyann = off
        t.arrow_patch.set_visible(far)


def world_figure(world, trajectory=None, estimates=None, title: str | None = None, true_nodes=None):
    fig, ax = plt.subplots(figsize=(6.5, 8))
    draw_city(ax, world.city)
    draw_nodes(ax, world.nodes_xy if true_nodes is None else true_nodes, world.known, estimates)
    if trajectory is not None:
        draw_trajectory(ax, trajectory)
    ax.set_title(title or world.name)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    place_hover_labels(ax)  # the layout moved the points: place the labels again
    return fig


FLEET_COLORS = ("tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:red")


def fleet_figure(fleet, trajectories, estimates=None, title: str | None = None, true_nodes=None):
    """The city, the nodes and each UAV's trajectory in its own colour (docs/model.md section 15)."""
    world = fleet.worlds[0]
    fig, ax = plt.subplots(figsize=(6.5, 8))
    draw_city(ax, world.city)
    draw_nodes(ax, world.nodes_xy if true_nodes is None else true_nodes, world.known, estimates)
    for u, traj in enumerate(trajectories):
        w = fleet.worlds[u]
        draw_trajectory(ax, traj, label=f"UAV {u} ({w.altitude:g} m)", color=FLEET_COLORS[u % len(FLEET_COLORS)])
    ax.set_title(title or "fleet", fontsize=10)
    # every UAV draws its own start and end markers: one legend entry each, below the map (not over a trajectory)
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    below = offset_copy(ax.transAxes, fig=fig, y=-34, units="points")  # clear of the tick labels and x label
    ax.legend(unique.values(), unique.keys(), loc="upper center", bbox_to_anchor=(0.5, 0.0), bbox_transform=below,
              ncol=2, fontsize=8, framealpha=0.9)
    fig.tight_layout()
    place_hover_labels(ax)
    return fig


def save_figure(fig, path: str | Path, *, overwrite: bool = False, dpi: int = 130) -> Path:
    """Write a PNG atomically; an existing file is kept unless ``overwrite``."""
    try:
        return atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=dpi), overwrite=overwrite)
    finally:
        plt.close(fig)
