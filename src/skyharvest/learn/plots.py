"""Figures of the learning step: the learned channel against the truth, and the localized nodes on the map.

The map panel reuses ``plotting.draw_city`` / ``draw_nodes``; files are written with
``plotting.save_figure`` (atomic PNG).
"""

from __future__ import annotations

import numpy as np

from ..channel import link_geometry
from ..plotting import draw_city, draw_nodes, plt
from .channel_net import anchor_training_set
from .learned_world import estimated_positions


def draw_channel(ax, scenario, log, channel, max_points: int = 4000):
    """(a) Anchors' measurements (by map class) against 3D distance, with learned and true mean gain."""
    data = anchor_training_set(log, scenario)
    # every anchor measurement, not just cell means: rebuild the rows from the log
    anchors = np.flatnonzero(scenario.known)
    uav_xy, node, gain = log.select(anchors)
    uav = np.column_stack([uav_xy, np.full(len(uav_xy), scenario.uav.altitude)])
    nodes = np.column_stack([scenario.nodes_xy[node], np.full(len(node), scenario.node_height)])
    los = scenario.uav_los_index.los(uav, nodes)  # the classes the learner used
    d, _ = link_geometry(uav, nodes)
    if len(d) > max_points:  # thin evenly, deterministically
        keep = np.linspace(0, len(d) - 1, max_points).astype(int)
        d, gain, los = d[keep], gain[keep], los[keep]
    ax.scatter(d[los], gain[los], s=6, alpha=0.35, c="tab:blue", label="LoS measurements")
    ax.scatter(d[~los], gain[~los], s=6, alpha=0.35, c="tab:red", label="NLoS measurements")
    h = scenario.uav.altitude - scenario.node_height
    lx, ly = scenario.city.size
    ground = np.linspace(0.0, float(np.hypot(lx, ly)), 600)
    dd, phi = link_geometry(np.column_stack([ground, np.zeros_like(ground), np.full_like(ground, h)]), np.zeros(3))
    true = scenario.channel
    for flag, color, name in ((True, "tab:blue", "LoS"), (False, "tab:red", "NLoS")):
        w = np.full(len(dd), flag)
        ax.plot(dd, channel.mean_gain_db(dd, phi, w), c=color, lw=2, label=f"learned {name}")
        if hasattr(true, "mean_gain_db"):  # a ray-traced truth has no curve of d
            ax.plot(dd, true.mean_gain_db(dd, phi, w), c="k", lw=1.2, ls="--" if flag else ":", label=f"true {name}")
    span = data.distance.max()
    ax.axvline(span, c="0.5", lw=0.8, ls="-.", label="largest anchor distance")
    ax.set_xscale("log")
    ax.set_xlabel("3D distance d [m]")
    ax.set_ylabel("channel gain [dB]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")


def draw_localization(ax, scenario, estimates, log=None):
    """(b) The city with true nodes, estimated unknown nodes and (optionally) the measurement points."""
    draw_city(ax, scenario.city)
    if log is not None and len(log):
        pts = np.unique(log.uav_xy, axis=0)
        ax.scatter(pts[:, 0], pts[:, 1], s=3, c="tab:green", alpha=0.5, zorder=3, label="measurement points")
    draw_nodes(ax, scenario.nodes_xy, scenario.known, estimated_positions(scenario, estimates))
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)


def localization_figure(scenario, log, channel, estimates, report=None):
    """One figure, two panels: (a) the learned channel, (b) the map with true and estimated nodes."""
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(14, 7.5), gridspec_kw={"width_ratios": [1.15, 1]})
    draw_channel(ax0, scenario, log, channel)
    draw_localization(ax1, scenario, estimates, log)
    if report is not None:
        r = report.channel_rmse_db
        fmt = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
        ax0.set_title(f"(a) learned channel: RMSE LoS {fmt(r['los'])} dB, NLoS {fmt(r['nlos'])} dB")
        errs = report.errors_m
        worst = f"{np.nanmax(errs):.2f}" if len(errs) else "n/a"
        ax1.set_title(f"(b) localization: {report.flights} flights, worst error {worst} m")
    else:
        ax0.set_title("(a) learned channel")
        ax1.set_title("(b) localization")
    fig.tight_layout()
    return fig
