"""A link's LoS/NLoS class as a latent variable: the UAV's 3D map gives its prior, the data decide.

The channel is learned from measurement cells (unique (UAV point, node) pairs, ``channel_data``), each
classified LoS or NLoS by the map the UAV knows. When that map is wrong (``[map_errors]``: missing,
phantom or mis-sized buildings) a share of the cells carry the wrong class (8-46 % of the labelled
measurements on the ray-traced paper scenario with mid map errors, 5 random flights, seeds 0-2: mostly
links mapped NLoS behind a phantom or too-tall building that are LoS and sit on the LoS curve), and the
fit pulls each class's curve towards the other's.

Here a cell's class z is a two-class mixture's latent label:

* prior P(LoS) = 1 - eps where the map says LoS and eps where it says NLoS (eps = ``class_prior_error``);
* likelihood of the cell's n measurements (mean m, within-cell sum of squares ss) under class z's learned
  curve psi_z and spread: the shadowing sigma_z of each measurement plus the class's misfit b_z (the spread
  of cell means the curve does not explain, ``residual.misfit_sigmas``; about 0 for a segmented truth,
  ~10 dB in ray-traced NLoS), so

      -2 log p(cell | z) = ss / sigma_z^2 + (n - 1) log sigma_z^2 + (m - psi_z)^2 / v_z + log v_z + const,
      v_z = sigma_z^2 / n + b_z^2

  (with b_z = 0 this is the paper's (ss + n (m - psi_z)^2) / sigma_z^2 + n log sigma_z^2 up to a constant);
* optionally (``class_coupling`` J > 0) neighbouring cells of the same node (UAV points within
  ``class_radius_m``) share evidence, as an Ising prior solved by mean field: a cell's log-odds gain J times
  the mean of its neighbours' 2 P(LoS) - 1, so a run of cells behind one phantom building is relabelled
  together while one cell's noise is not. With J = 0 each cell stands alone.

EM by hard labels (``fit_link_classes``): fit the channel on the map's classes, then ``class_em_rounds``
times: label each cell by its posterior (> 0.5: LoS), stop if no label changes, else refit the channel
(warm-started, ``warm_iter`` iterations) on the new labels and re-estimate b_z. Guards against one class
eating the other: the channel keeps its penalty on NLoS above LoS (``channel_net``), and a cell's data
never count against its map class when they lie beyond that class's own curve (a cell above the LoS curve is
never relabelled NLoS, one below the NLoS curve never LoS), whatever the spreads; otherwise a cell changes
class only when its data outweigh the prior (Bayes). ``class_em_rounds = 0`` is the map taken as the truth
(the channel exactly as before).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .channel_data import TrainingSet
from .channel_net import train_channel
from .residual import misfit_sigmas

MEAN_FIELD_SWEEPS = 50
MEAN_FIELD_DAMPING = 0.5


@dataclasses.dataclass(frozen=True)
class LinkClassConfig:
    """The ``class_*`` settings of ``joint.JointConfig`` (the ``[learning]`` keys in brackets)."""

    rounds: int = 3  # [class_em_rounds] EM rounds (relabel, refit); 0: the map's classes are taken as the truth
    prior_error: float = 0.2  # [class_prior_error] P(the map's class of a link is wrong), in (0, 0.5)
    coupling: float = 2.2  # [class_coupling] log-odds a unanimous neighbourhood adds to a cell; 0: cells alone
    radius_m: float = 10.0  # [class_radius_m] neighbours: cells of one node whose UAV points are this close

    def __post_init__(self):
        if isinstance(self.rounds, bool) or not isinstance(self.rounds, int) or self.rounds < 0:
            raise ValueError(f"class_em_rounds must be a whole number >= 0 (got {self.rounds!r})")
        if not 0.0 < self.prior_error < 0.5:
            raise ValueError(f"class_prior_error must be in (0, 0.5) (got {self.prior_error!r})")
        if not 0.0 <= self.coupling < math.inf:
            raise ValueError(f"class_coupling must be finite and >= 0 (got {self.coupling!r})")
        if not 0.0 < self.radius_m < math.inf:
            raise ValueError(f"class_radius_m must be finite and > 0 (got {self.radius_m!r})")


def class_log_likelihoods(data: TrainingSet, channel, misfit: dict[bool, float] | None = None):
    """(ll_los, ll_nlos, psi_los, psi_nlos) per cell: log p(cell | class) up to a common constant, and the curves."""
    n = np.maximum(np.asarray(data.count, float), 1e-12)
    m, ss = np.asarray(data.mean, float), np.asarray(data.ss, float)
    out = []
    psis = []
    for cls, sigma in ((True, channel.sigma_los), (False, channel.sigma_nlos)):
        psi = np.asarray(channel.mean_gain_db(data.distance, data.elevation, np.full(len(m), cls)), float)
        s2 = float(sigma) ** 2
        b2 = float((misfit or {}).get(cls, 0.0)) ** 2
        v = s2 / n + b2
        out.append(-0.5 * (ss / s2 + (n - 1.0) * math.log(s2) + (m - psi) ** 2 / v + np.log(v)))
        psis.append(psi)
    return out[0], out[1], psis[0], psis[1]


def neighbours(data: TrainingSet, radius_m: float):
    """(i, j) index pairs (both orders, i != j) of cells of the same node with UAV points within ``radius_m``."""
    if data.node is None or data.point is None or radius_m <= 0 or len(data.count) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    from scipy.spatial import cKDTree

    ii, jj = [], []
    node = np.asarray(data.node)
    for k in np.unique(node):
        idx = np.flatnonzero(node == k)
        if len(idx) < 2:
            continue
        pairs = cKDTree(np.asarray(data.point, float)[idx]).query_pairs(radius_m, output_type="ndarray")
        if len(pairs):
            ii += [idx[pairs[:, 0]], idx[pairs[:, 1]]]
            jj += [idx[pairs[:, 1]], idx[pairs[:, 0]]]
    if not ii:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(ii), np.concatenate(jj)


def los_posterior(data: TrainingSet, map_los, channel, config: LinkClassConfig, misfit=None, pairs=None):
    """P(LoS) of every cell given its map class ``map_los`` (the prior), its data and the channel."""
    map_los = np.asarray(map_los, bool)
    ll_los, ll_nlos, psi_los, psi_nlos = class_log_likelihoods(data, channel, misfit)
    evidence = ll_los - ll_nlos
    m = np.asarray(data.mean, float)
    # data beyond the map class's own curve never count against it
    evidence = np.where(map_los & (m >= psi_los), np.maximum(evidence, 0.0), evidence)
    evidence = np.where(~map_los & (m <= psi_nlos), np.minimum(evidence, 0.0), evidence)
    eps = config.prior_error
    prior = np.where(map_los, math.log((1.0 - eps) / eps), math.log(eps / (1.0 - eps)))
    a = prior + evidence
    q = _sigmoid(a)
    if config.coupling > 0:
        i, j = pairs if pairs is not None else neighbours(data, config.radius_m)
        if len(i):
            deg = np.bincount(i, minlength=len(a)).astype(float)
            has = deg > 0
            for _ in range(MEAN_FIELD_SWEEPS):
                field = np.bincount(i, weights=2.0 * q[j] - 1.0, minlength=len(a))
                field[has] /= deg[has]
                new = _sigmoid(a + config.coupling * field)
                if np.max(np.abs(new - q)) < 1e-6:
                    q = new
                    break
                q = MEAN_FIELD_DAMPING * q + (1.0 - MEAN_FIELD_DAMPING) * new
    return q


def _sigmoid(a):
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(a, float)))


def class_summary(map_los, learned_los, count) -> dict:
    """Relabelled share (count-weighted) and per class counts of measurements and cells, map vs learned."""
    map_los, learned_los = np.asarray(map_los, bool), np.asarray(learned_los, bool)
    n = np.asarray(count, float)
    total = float(n.sum())
    changed = map_los != learned_los
    return {"relabelled_share": float(n[changed].sum() / total) if total > 0 else 0.0,
            "relabelled_cells": int(changed.sum()),
            "to_nlos": int(round(n[map_los & ~learned_los].sum())),  # measurements mapped LoS, learned NLoS
            "to_los": int(round(n[~map_los & learned_los].sum())),
            "map": {"los": int(round(n[map_los].sum())), "nlos": int(round(n[~map_los].sum()))},
            "learned": {"los": int(round(n[learned_los].sum())), "nlos": int(round(n[~learned_los].sum()))}}


def fit_link_classes(data: TrainingSet, channel, train, config: LinkClassConfig):
    """EM over the cells' classes, from ``channel`` (already fitted on the map's classes of ``data``).

    ``train(data, init)`` refits the channel on relabelled data, warm-started from ``init``. Returns
    (channel, data with the learned classes, info); with ``config.rounds == 0``: (channel, data, info) as given.
    """
    map_los = np.asarray(data.los, bool).copy()
    labels, refits = map_los, 0
    pairs = neighbours(data, config.radius_m) if config.coupling > 0 else None
    for _ in range(config.rounds):
        misfit = misfit_sigmas(dataclasses.replace(data, los=labels), channel)
        new = los_posterior(data, map_los, channel, config, misfit, pairs) > 0.5
        if np.array_equal(new, labels):
            break
        labels = new
        channel = train(dataclasses.replace(data, los=labels), channel)
        refits += 1
    out = dataclasses.replace(data, los=labels)
    info = {**class_summary(map_los, labels, data.count), "em_refits": refits}
    return channel, out, info


def train_with_link_classes(data: TrainingSet, sigma_los: float, sigma_nlos: float, channel_config, init, prior,
                            config: LinkClassConfig):
    """``train_channel`` on the map's classes, then (``config.rounds`` > 0) EM over the classes; returns
    (channel, data with the learned classes, summary). With ``rounds == 0`` the channel is ``train_channel``'s."""
    channel = train_channel(data, sigma_los, sigma_nlos, channel_config, init=init, prior=prior)
    if config.rounds == 0:
        return channel, data, {**class_summary(data.los, data.los, data.count), "em_refits": 0}
    return fit_link_classes(data, channel, lambda d, warm: train_channel(d, sigma_los, sigma_nlos, channel_config,
                                                                        init=warm, prior=prior), config)


def class_disagreement(data: TrainingSet, los, other_los) -> float:
    """Share of measurements (count-weighted) whose class ``los`` differs from ``other_los`` (e.g. the true city's)."""
    n = np.asarray(data.count, float)
    diff = np.asarray(los, bool) != np.asarray(other_los, bool)
    return float(n[diff].sum() / n.sum()) if n.sum() > 0 else 0.0


def true_classes(data: TrainingSet, scenario) -> np.ndarray:
    """For benchmarks: each cell's class in the *true* city, for the node's *true* position (what made the data)."""
    if data.node is None or data.point is None:
        raise ValueError("the training set does not record its cells' nodes and points")
    uav = np.column_stack([data.point, np.full(len(data.count), scenario.uav.altitude)])
    xyz = np.column_stack([np.asarray(scenario.nodes_xy, float)[data.node],
                           np.full(len(data.count), scenario.node_height)])
    return np.asarray(scenario.los_index.los(uav, xyz), bool)
