"""What the channel is learned from: measurements of nodes at known (or confidently estimated) positions,
each classified LoS / NLoS by the 3D map and reduced to unique (UAV point, node) cells.

Each cell also keeps which node and which UAV point it is (``node``, ``point``), so a cell's neighbours
along the flight are known: ``link_class`` treats the map's class as a prior and lets the data relabel it.

Anchors are the paper's training set (section IV-A1). The joint learner (``joint``) adds unknown nodes
at their estimated positions once they are placed confidently: their own measurements, LoS ones above
all, then carry the channel where the anchors see one class only or a narrow range of distances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..channel import link_geometry
from ..errors import LearningError


@dataclass
class TrainingSet:
    """Measurements reduced to unique (point, node) cells: geometry, class and Gaussian statistics."""

    distance: np.ndarray  # (R,) 3D distance
    elevation: np.ndarray  # (R,) phi
    los: np.ndarray  # (R,) bool, from the 3D map
    mean: np.ndarray  # (R,) mean measured gain at the cell
    count: np.ndarray  # (R,) measurements at the cell
    ss: np.ndarray  # (R,) sum of squared deviations from the mean
    extent: tuple[float, float, float] | None = None  # (d_min, d_max, height): where the channel is queried
    node: np.ndarray | None = None  # (R,) node index of each cell (None: unknown, e.g. synthetic or pooled sets)
    point: np.ndarray | None = None  # (R, 2) UAV (x, y) of each cell

    @property
    def n_measurements(self) -> int:
        return int(self.count.sum())

    def class_counts(self) -> tuple[int, int]:
        """Measurements (NLoS, LoS)."""
        return int(self.count[~self.los].sum()), int(self.count[self.los].sum())

    def merged(self) -> "TrainingSet":
        """Cells with the same network input (d, phi, w) pooled into one: the loss is unchanged, rows fewer."""
        keep = self.count > 0
        key = np.column_stack([self.distance[keep], self.elevation[keep], self.los[keep]])
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        n_i, m_i, ss_i = self.count[keep], self.mean[keep], self.ss[keep]
        n = np.bincount(inv, weights=n_i)
        mean = np.bincount(inv, weights=n_i * m_i) / n
        ss = np.bincount(inv, weights=ss_i + n_i * (m_i - mean[inv]) ** 2)
        return TrainingSet(uniq[:, 0], uniq[:, 1], uniq[:, 2].astype(bool), mean, n, ss, self.extent)

    def binned(self, decades: float) -> "TrainingSet":
        """Cells pooled per class into bins of ``decades`` in log10(d), at their weighted mean distance and
        elevation. At a fixed UAV altitude and node height, elevation is a function of distance, so the
        network's input is one-dimensional per class and the bins (a few hundred) replace thousands of
        cells; within a 0.001-decade bin a 40 dB/decade curve moves 0.04 dB."""
        keep = self.count > 0
        d, n, m = self.distance[keep], self.count[keep], self.mean[keep]
        x = np.log10(d)
        key = np.column_stack([self.los[keep], np.floor(x / decades)])
        _, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        cnt = np.bincount(inv, weights=n)
        mean = np.bincount(inv, weights=n * m) / cnt
        ss = np.bincount(inv, weights=self.ss[keep] + n * (m - mean[inv]) ** 2)
        dist = 10.0 ** (np.bincount(inv, weights=n * x) / cnt)
        elev = np.bincount(inv, weights=n * self.elevation[keep]) / cnt
        los = np.bincount(inv, weights=self.los[keep].astype(float)) / np.bincount(inv) > 0.5
        return TrainingSet(dist, elev, los, mean, cnt, ss, self.extent)

    @classmethod
    def from_measurements(cls, distance, elevation, los, gain_db) -> "TrainingSet":
        """One cell per measurement (count 1), e.g. for synthetic data."""
        g = np.asarray(gain_db, dtype=float).reshape(-1)
        return cls(np.asarray(distance, float).reshape(-1), np.asarray(elevation, float).reshape(-1),
                   np.asarray(los, bool).reshape(-1), g, np.ones_like(g), np.zeros_like(g))


def node_training_set(log, scenario, nodes, positions) -> TrainingSet:
    """Measurements of ``nodes`` taken to stand at ``positions`` (K', 2), LoS flags from the 3D map."""
    nodes = np.asarray(nodes, dtype=np.int64).reshape(-1)
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    points, count, mean, ss = log.point_statistics(nodes)
    uav = np.column_stack([points, np.full(len(points), scenario.uav.altitude)])
    xyz = np.column_stack([positions, np.full(len(positions), scenario.node_height)])
    los = scenario.uav_los_index.los_matrix(uav, xyz)  # (U, K'): the classes by the map the UAV knows
    d, phi = link_geometry(uav[:, None, :], xyz[None, :, :])
    have = count > 0
    node = np.broadcast_to(nodes[None, :], have.shape)[have]
    point = np.broadcast_to(points[:, None, :], (*have.shape, 2))[have]
    return TrainingSet(d[have], phi[have], los[have], mean[have], count[have], ss[have], query_extent(scenario),
                       node.copy(), point.copy())


def anchor_training_set(log, scenario) -> TrainingSet:
    """The anchors' measurements (the paper's training set)."""
    anchors = np.flatnonzero(scenario.known)
    data = node_training_set(log, scenario, anchors, scenario.nodes_xy[anchors])
    if data.count.sum() == 0:
        raise LearningError("no measurement of any anchor node: fly at least one step before learning")
    return data


def concatenate(*sets: TrainingSet) -> TrainingSet:
    keys = ("distance", "elevation", "los", "mean", "count", "ss")
    out = TrainingSet(*(np.concatenate([getattr(s, k) for s in sets]) for k in keys), sets[0].extent)
    if all(s.node is not None and s.point is not None for s in sets):  # cell identities only when all have them
        out.node = np.concatenate([s.node for s in sets])
        out.point = np.concatenate([s.point for s in sets])
    return out


def query_extent(scenario) -> tuple[float, float, float]:
    """(d_min, d_max, height) of every UAV-node link over the map at the scenario's altitude."""
    h = float(scenario.uav.altitude - scenario.node_height)
    lx, ly = scenario.city.size
    return h, float(math.sqrt(lx**2 + ly**2 + h**2)), h
