"""Learning the channel and the unknown nodes jointly (paper eq. 17, solved by alternation).

The paper splits its joint problem: learn the channel from the anchors, then localize the unknown nodes
with it. That holds only when the anchors see the UAV in both LoS and NLoS over a good range of
distances. Anchors beside a tall building may never see it in LoS, and then the LoS curve is a guess and
every unknown node lands in the wrong place. The unknown nodes' own measurements carry the missing
curve once their positions are roughly known, so the learner alternates:

1. fit the channel network on the labelled nodes (at first the anchors), with the physical priors of
   ``channel_net`` for whatever those data do not cover;
2. localize every unknown node with that channel, integrating out an affine correction of each class's
   curve whose spread is what the labelled data leave open (``priors.CorrectionPrior``, ``localize``);
3. add the nodes placed confidently (posterior RMS distance <= ``confident_m``) at their estimates to the
   labelled set (their measurements classified by the 3D map at the estimate) and refit the channel
   (warm-started), then localize again;

until the confident set stops changing and no estimate moves more than ``tol_m``, or ``rounds``
localizations are done. ``joint=False`` is the paper's recipe (anchors only, eq. 18 exactly, one round).

When the truth is not in the model class (a ray-traced channel: reflections and diffraction make the NLoS
gain depend on where a link is, not only on its distance), the labelled data scatter around the learned
curves by more than the shadowing; localization then weighs each class by its effective spread
sqrt(sigma^2 + b^2), b estimated from the labelled cells (``residual``, ``misfit_sigma``). For the
segmented truth b is about 0 and nothing changes; the learned world keeps the known sigmas.

Across real episodes (``WorldLearner``) the previous result seeds the next: its confident nodes join the
first channel fit, each node's search starts from its previous estimate while that is still where the
coarse scan points, and the scan grid's LoS to earlier measurement points is kept (``GridLos``). In steady
state an update is then one warm channel fit and one localization round.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from .channel_data import anchor_training_set, concatenate, node_training_set
from .channel_net import ChannelNetConfig, LearnedChannel
from .link_class import LinkClassConfig, train_with_link_classes
from .localize import GridLos, Localizer, LocalizeConfig, NodeEstimate
from .priors import ChannelPrior, CorrectionPrior
from .residual import residual_correlation, with_misfit_sigmas


@dataclass(frozen=True)
class JointConfig:
    joint: bool = True  # False: the paper's anchors-only recipe
    joint_rounds: int = 3  # localizations at most
    confident_m: float = 5.0  # posterior RMS distance under which an unknown node joins the channel fit
    joint_tol_m: float = 0.5  # stop when no estimate moves more than this (and the confident set is unchanged)
    misfit_sigma: bool = True  # localize with sigma widened by the labelled data's misfit beyond the shadowing
    # -- link classes: the map's LoS/NLoS class of a measurement cell is a prior, the data decide (link_class) --
    class_em_rounds: int = 3  # EM rounds (relabel the cells, refit the channel); 0: the map's classes as the truth
    class_prior_error: float = 0.2  # prior probability that the map's class of a link is wrong, in (0, 0.5)
    class_coupling: float = 2.2  # log-odds a unanimous neighbourhood (same node, nearby UAV points) adds; 0: none
    class_radius_m: float = 10.0  # UAV points this close (same node) are neighbours

    def __post_init__(self):
        if self.joint_rounds < 1 or self.confident_m < 0 or self.joint_tol_m < 0:
            raise ValueError("joint_rounds must be >= 1, confident_m and joint_tol_m >= 0")
        self.link_classes()  # validates the class_* settings (ValueError naming the setting)

    def link_classes(self) -> LinkClassConfig:
        return LinkClassConfig(self.class_em_rounds, self.class_prior_error, self.class_coupling, self.class_radius_m)


@dataclass
class JointFit:
    channel: LearnedChannel
    estimates: list[NodeEstimate]
    correction: CorrectionPrior | None  # the channel's remaining uncertainty (None: anchors-only recipe)
    info: dict = field(default_factory=dict)


def learn_jointly(log, scenario, channel_config: ChannelNetConfig = ChannelNetConfig(),
                  localize_config: LocalizeConfig = LocalizeConfig(), joint: JointConfig = JointConfig(),
                  prior: ChannelPrior = ChannelPrior(), seed: int = 0, init: LearnedChannel | None = None,
                  previous: list[NodeEstimate] | None = None, labelled_before: list[int] | None = None,
                  grid_los: GridLos | None = None) -> JointFit:
    """The learned channel, every unknown node's estimate with its posterior, and the channel's uncertainty.

    ``init``: the channel to fine-tune; ``previous``: the estimates of an earlier log of the same run and
    ``labelled_before`` the nodes its channel was fitted on; ``grid_los``: the scan grid's LoS cache.
    """
    t0 = time.perf_counter()
    sl, sn = scenario.channel.los.sigma_db, scenario.channel.nlos.sigma_db
    localizer = Localizer(log, scenario, localize_config, seed, grid_los=grid_los)
    anchors = anchor_training_set(log, scenario)
    if not joint.joint:
        # -- link classes (link_class): fit, then relabel the cells and refit (class_em_rounds > 0) --
        channel, anchors, classes = train_with_link_classes(anchors, sl, sn, channel_config, init, prior,
                                                            joint.link_classes())
        return JointFit(channel, localizer.run(channel), None,
                        {"rounds": 1, "labelled": [], "seconds": time.perf_counter() - t0,
                         "relabelled_share": classes["relabelled_share"], "classes": classes})
    def pick(estimates, before):
        # hysteresis: a labelled node stays labelled up to twice the threshold, so a node whose uncertainty
        # hovers at the threshold does not cost a refit every time
        return [e for e in estimates if e.uncertainty_m is not None
                and e.uncertainty_m <= joint.confident_m * (2.0 if e.node in before else 1.0)]

    confident = pick(previous or [], set(labelled_before or []))
    starts = {e.node: e.position for e in confident}
    labelled: list[int] | None = None
    channel, rounds, estimates, fits = init, 0, None, []
    while rounds < joint.joint_rounds:
        nodes = [e.node for e in confident]
        if nodes == labelled:
            break  # the channel was fitted on exactly these nodes already
        labelled = nodes
        data = anchors if not confident else concatenate(
            anchors, node_training_set(log, scenario, nodes, [e.position for e in confident]))
        # -- link classes (link_class): fit, then relabel the cells and refit (class_em_rounds > 0); the
        # relabelled data are what the misfit and the correction below are computed from --
        channel, data, classes = train_with_link_classes(data, sl, sn, channel_config, channel, prior,
                                                         joint.link_classes())
        fits.append({"labelled": [int(k) for k in nodes], "warm_start": channel.info["warm_start"],
                     "iterations": channel.info["iterations"], "classes": classes})
        searched = with_misfit_sigmas(channel, data) if joint.misfit_sigma else channel
        if joint.misfit_sigma:
            fits[-1]["misfit_db"] = searched.info["misfit_db"]
        correction = CorrectionPrior.from_data(data, searched.sigma_los, searched.sigma_nlos, prior)
        overcount = residual_correlation(data, searched, localize_config.model_error_radius_m)
        fits[-1]["model_tempering"] = overcount
        new = localizer.run(searched, correction, previous=starts, model_tempering=overcount)
        rounds += 1
        moved = math.inf if estimates is None else max(math.dist(a.position, b.position)
                                                        for a, b in zip(estimates, new))
        estimates = new
        confident = pick(estimates, set(labelled))
        starts = {e.node: e.position for e in confident}
        if moved <= joint.joint_tol_m:
            break
    info = {"rounds": rounds, "labelled": [int(k) for k in labelled], "fits": fits, "seconds": time.perf_counter() - t0,
            "correction_sd_100m_db": {"los": correction.sd_at(100.0, True), "nlos": correction.sd_at(100.0, False)},
            "relabelled_share": fits[-1]["classes"]["relabelled_share"], "classes": fits[-1]["classes"]}
    return JointFit(channel, estimates, correction, info)

