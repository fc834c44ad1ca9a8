"""Figures in the style of the paper's Fig. 2: the city, the nodes, and a trajectory with hover counts."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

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
        ax.annotate(f"u{k + 1}", (x, y), textcoords="offset points", xytext=(6, 6), fontsize=9, zorder=6)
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
        ax.annotate(f"hover x{n}", (x, y), textcoords="offset points", xytext=(8, -14), color=color,
                    fontsize=9, fontweight="bold", zorder=6)
    ax.scatter(*t[0], marker="s", s=90, c="limegreen", edgecolors="k", zorder=6, label="start $v_I$")
    ax.scatter(*t[-1], marker="*", s=200, c="crimson", edgecolors="k", zorder=6, label="end $v_F$")


def world_figure(world, trajectory=None, estimates=None, title: str | None = None, true_nodes=None):
    fig, ax = plt.subplots(figsize=(6.5, 8))
    draw_city(ax, world.city)
    draw_nodes(ax, world.nodes_xy if true_nodes is None else true_nodes, world.known, estimates)
    if trajectory is not None:
        draw_trajectory(ax, trajectory)
    ax.set_title(title or world.name)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    return fig


def save_figure(fig, path: str | Path, *, overwrite: bool = False, dpi: int = 130) -> Path:
    """Write a PNG atomically; an existing file is kept unless ``overwrite``."""
    try:
        return atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=dpi), overwrite=overwrite)
    finally:
        plt.close(fig)
