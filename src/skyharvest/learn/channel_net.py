"""Training the learned radio channel psi_theta (paper eq. 16-17): ``train_channel`` fits the network of
``learned_channel`` (input [d, phi, w], output the mean gain in dB) to measurements of nodes at known
positions (the anchors; in the joint learner also unknown nodes once confidently placed, ``joint``), each
classified LoS / NLoS by the 3D map (exact ``LosIndex`` geometry), by the paper's negative log-likelihood

    L = log(sigma_LoS^2 / sigma_NLoS^2) sum w + sum w (g - psi)^2 / sigma_LoS^2 + sum (1 - w) (g - psi)^2 / sigma_NLoS^2

(eq. 16; ``nll_eq16``). The shadowing spreads sigma_z are known and the anchors' classes w are fixed by the
map, so the first term is a constant during channel learning: minimising L is minimising the
sigma-weighted squared error, which is what the optimiser sees. (In localization the classes depend on
the candidate position, and there the log-ratio term counts; see ``localize``.)

Design (measurements: docs/design.md#channel-training; ``benchmarks/bench_localization.py`` reruns them):

* Inputs are normalised: distance enters as log10(d) (``distance_feature="log"``), then log10(d) and phi
  are standardised with the training set's (weighted) mean and spread; w stays 0/1; the target is
  standardised too. The channel error is judged over the whole map (docs/model.md section 8), yet random flights
  see the anchors only over part of the distances a map link can have: the fit must extrapolate, and a
  network fed raw d does so far worse.
* Roughness penalty (``roughness``, default 1e-2): the training loss adds the mean squared second
  derivative of the normalised output with respect to the normalised log-distance, on ``collocation``
  log-spaced distances along the scenario's own link geometry (fixed UAV altitude and node height) over
  every distance a map link can have, per class. This is the smoothing-spline prior: where there are
  measurements they dominate; beyond them the curve continues straight in log-distance instead of
  bending at random (without it, the whole-map error of the network depends wildly on the flight seed).
* Full-batch L-BFGS (strong-Wolfe line search) in float64 on unique-input statistics (a sum of squares
  over the rows with one input is ss + n (mean - psi)^2, so loss and gradient equal those over the raw
  rows up to a constant). L-BFGS is restarted with a fresh history when its line search stalls at a relu
  kink. It reaches a lower objective than full-batch Adam, in less time.
* Initialisation: Glorot-uniform weights; the tanh layer's biases spread uniformly over [-2, 2] (the
  standardised input range) rather than zero, so the units' transitions tile the inputs instead of all
  sitting at the data mean: a much lower noise-free error. ``inits`` networks from different seeded
  initialisations can be trained, the lowest objective kept; with this initialisation a second start did
  not improve the worst case, so the default is one.
* Fine-tuned as the log grows (``WorldLearner``, ``warm_start``): the first fit starts from scratch; each
  later fit starts from the previous network *and its input/target normalisation* (so it starts from the
  very function learned before) and runs at most ``warm_iter`` L-BFGS iterations: much faster than a fit
  from scratch, at a similar median channel error (a larger worst case). ``warm_iter`` is 50: the
  objective is flat beyond, so more iterations move the curves little and cost several times more.
  ``warm_start=False`` retrains from scratch each time, so the channel is a function of (log, seed) alone.
* Deterministic for a seed: weights are initialised from a local ``torch.Generator``; the global torch RNG
  is seeded inside ``torch.random.fork_rng`` (so callers' RNG state is untouched) and training runs on
  one thread (``threads``), restored afterwards (more threads were much slower on a shared machine).
* Physically sane where the data are silent (on the same collocation points, both classes): the gain may
  not grow with distance (``monotone``: squared positive slopes penalised), NLoS may not lie above LoS
  (``ordering``), and each class is pulled towards a weak prior line (``priors.ChannelPrior``, with the
  precision of its stated level spread: one 10-15 dB "measurement" in all). Where a class has data these
  terms are negligible; where it has none (an anchor that only ever sees the UAV in NLoS) they define its
  curve until the joint learner brings the unknown nodes' own measurements of that class. No measurement
  at all is a ``LearningError``.

The network is never called inside the localization search: see ``gain_table``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from .._torch_eager import eager_optimizers, step
from ..errors import LearningError
from .channel_data import TrainingSet, anchor_training_set  # noqa: F401 (anchor_training_set re-exported)
from .gain_table import GainTable  # noqa: F401 (re-exported)
from .learned_channel import ChannelNetConfig, LearnedChannel, _Net
from .priors import X0, ChannelPrior


def nll_eq16(gain_db, psi_db, los, sigma_los: float, sigma_nlos: float) -> float:
    """The paper's eq. 16 over measurements: log-ratio term plus sigma-weighted squared errors."""
    g, psi = np.asarray(gain_db, dtype=float), np.asarray(psi_db, dtype=float)
    w = np.asarray(los, dtype=bool)
    r2 = (g - psi) ** 2
    return float(math.log(sigma_los**2 / sigma_nlos**2) * w.sum()
                 + (r2[w] / sigma_los**2).sum() + (r2[~w] / sigma_nlos**2).sum())


@contextlib.contextmanager
def _torch_session(seed: int, threads: int):
    """Seeded global RNG (restored afterwards) and a fixed thread count (restored afterwards)."""
    old_threads = torch.get_num_threads()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        torch.set_num_threads(threads)
        try:
            yield
        finally:
            torch.set_num_threads(old_threads)


def train_channel(data: TrainingSet, sigma_los: float, sigma_nlos: float,
                  config: ChannelNetConfig = ChannelNetConfig(), init: "LearnedChannel | None" = None,
                  prior: ChannelPrior = ChannelPrior()) -> LearnedChannel:
    """Fit psi_theta to classified measurements by the sigma-weighted squared error (eq. 16-17).

    ``config.inits`` networks are trained from different seeded initialisations and the one with the
    lowest training objective is kept. ``init``: fine-tune that channel instead (its weights and
    normalisation, ``config.warm_iter`` iterations), when it has the same architecture.
    """
    t0 = time.perf_counter()
    if not data.count.sum() > 0:
        raise LearningError("no measurement to learn the channel from")
    data = data.binned(config.bin_decades) if config.bin_decades > 0 else data.merged()
    d, phi, w, m, n = data.distance, data.elevation, data.los, data.mean, data.count
    if not (np.isfinite(d).all() and np.isfinite(phi).all() and np.isfinite(m).all() and (d > 0).all()):
        raise LearningError("measurements must have finite gains and positive distances")
    f0 = np.log10(d) if config.distance_feature == "log" else d
    feats = np.column_stack([f0, phi])
    wts = n / np.where(w, sigma_los**2, sigma_nlos**2)
    fmean = np.average(feats, axis=0, weights=wts)
    fscale = np.sqrt(np.average((feats - fmean) ** 2, axis=0, weights=wts))
    fscale = np.where(fscale > 1e-9 * np.maximum(np.abs(fmean), 1.0), fscale, 1.0)
    tmean = float(np.average(m, weights=wts))
    tscale = float(np.sqrt(np.average((m - tmean) ** 2, weights=wts)))
    tscale = tscale if tscale > 1e-9 * max(abs(tmean), 1.0) else 1.0
    warm = init is not None and all(
        getattr(init.config, k) == getattr(config, k) for k in ("hidden", "activations", "distance_feature", "line"))
    if warm:
        fmean, fscale = np.asarray(init.feature_mean, dtype=float), np.asarray(init.feature_scale, dtype=float)
        tmean, tscale = float(init.target_mean), float(init.target_scale)
    x = torch.from_numpy(np.column_stack([(feats - fmean) / fscale, w.astype(float), np.log10(d) - X0]))
    y = torch.from_numpy((m - tmean) / tscale)
    total = wts.sum()
    wt = torch.from_numpy(wts / total)
    # Collocation points along the scenario's own link geometry (log-spaced distances over the extent where
    # the channel will be queried), NLoS row then LoS row: the penalties are measured there.
    dmin, dmax, height = data.extent if data.extent is not None else (float(d.min()), float(d.max()), None)
    dc = np.geomspace(dmin, dmax, config.collocation)
    if height is not None:
        phic = np.arccos(np.clip(height / dc, -1.0, 1.0))
    else:
        order = np.argsort(d)
        phic = np.interp(dc, d[order], phi[order])
    f0c = np.log10(dc) if config.distance_feature == "log" else dc
    fc = (np.column_stack([f0c, phic]) - fmean) / fscale
    xc = torch.from_numpy(np.concatenate([np.column_stack([fc, np.full(len(dc), float(c)), np.log10(dc) - X0])
                                          for c in (0, 1)]))
    dz = np.diff(fc[:, 0])
    # The lines' Gaussian prior in normalised units: level (g100 - tmean) / tscale, slope s / tscale; its
    # -2 log density divided by total * tscale^2, as the data term is.
    pmean = np.array([[(prior.line(c)[0] - tmean) / tscale, prior.line(c)[1] / tscale] for c in (False, True)])
    psd = np.array([[prior.nlos_gain_100m_sd, prior.nlos_slope_db], [prior.los_gain_100m_sd, prior.los_slope_sd]])
    psd[0, 1] = prior.nlos_slope_sd
    pprec = 1.0 / (np.square(psd) * total)
    colloc = _Collocation(xc, torch.from_numpy(dz[1:]), torch.from_numpy(dz[:-1]), torch.from_numpy(dz),
                          torch.from_numpy(pmean), torch.from_numpy(pprec))
    line0 = _line_fit(x.numpy(), y.numpy(), wts * tscale**2, pmean, pprec * total * tscale**2) if config.line else None

    best_net, best_loss, iters_total = None, math.inf, 0
    with _torch_session(config.seed, config.threads):
        for r in range(1 if warm else config.inits):
            seed = int(np.random.SeedSequence([config.seed, r]).generate_state(1)[0])
            net = _Net(config, torch.Generator().manual_seed(seed))
            if warm:
                net.load_state_dict(init.net.state_dict())
            elif line0 is not None:
                with torch.no_grad():
                    net.line.copy_(torch.from_numpy(line0))
            loss_fn = _objective(net, x, y, wt, config, colloc)
            iters_total += _optimise(net, loss_fn, dataclasses.replace(config, max_iter=config.warm_iter) if warm
                                     else config)
            with torch.no_grad():
                final = float(loss_fn())
            if math.isfinite(final) and final < best_loss:
                best_net, best_loss = net, final
    if best_net is None:
        raise LearningError("channel training diverged (non-finite loss)")
    ch = LearnedChannel(best_net.eval(), config, fmean, fscale, tmean, tscale, float(sigma_los), float(sigma_nlos))
    # Full eq. 16 over the raw measurements: the constant terms (log ratio, within-cell scatter) added back.
    psi = ch.mean_gain_db(d, phi, w)
    sig2 = np.where(w, sigma_los**2, sigma_nlos**2)
    nll = float(math.log(sigma_los**2 / sigma_nlos**2) * n[w].sum() + ((data.ss + n * (m - psi) ** 2) / sig2).sum())
    ch.info = {"nll": nll, "objective": best_loss, "fit_rmse_db": float(np.sqrt((n * (m - psi) ** 2).sum() / n.sum())),
               "iterations": iters_total, "seconds": time.perf_counter() - t0, "rows": int(len(m)),
               "measurements": int(n.sum()), "los_measurements": int(n[w].sum()),
               "nlos_measurements": int(n[~w].sum()), "warm_start": bool(warm)}
    return ch


def _line_fit(x: np.ndarray, y: np.ndarray, weight: np.ndarray, pmean: np.ndarray, pprec: np.ndarray) -> np.ndarray:
    """Posterior-mean line per class (Bayesian linear regression of y on log10(d) - 2): the start of the fit."""
    out = np.zeros((2, 2))
    for c in (0, 1):
        m = x[:, 2] == c
        X = np.column_stack([np.ones(int(m.sum())), x[m, 3]])
        A = (X * weight[m, None]).T @ X + np.diag(pprec[c])
        out[c] = np.linalg.solve(A, (X * weight[m, None]).T @ y[m] + pprec[c] * pmean[c])
    return out


@dataclass(frozen=True)
class _Collocation:
    x: torch.Tensor  # (2 * C, 4): NLoS rows then LoS rows
    h1: torch.Tensor  # (C - 2,) spacing ahead of each interior point
    h0: torch.Tensor  # (C - 2,) spacing behind
    h: torch.Tensor  # (C - 1,)
    line_mean: torch.Tensor  # (2, 2) prior mean of the lines, normalised
    line_prec: torch.Tensor  # (2, 2) prior precision of each line parameter, in loss units


def _objective(net, x, y, wt, config: ChannelNetConfig, colloc: _Collocation):
    """Normalised weighted squared error (eq. 16 without its constants), the lines' prior, and the
    residual, roughness, monotonicity and ordering penalties on the collocation points."""

    both = torch.cat([x, colloc.x])  # one pass of the network over the data and the collocation points
    n = len(x)

    def loss_fn():
        residual, line = net.parts(both)
        pred = residual + line
        loss = (wt * (pred[:n] - y) ** 2).sum()
        yc = pred[n:].reshape(2, -1)
        if config.line:
            loss = loss + (colloc.line_prec * (net.line - colloc.line_mean) ** 2).sum()
            if config.residual > 0:
                loss = loss + config.residual * (residual[n:] ** 2).mean()
        slope = (yc[:, 1:] - yc[:, :-1]) / colloc.h
        if config.roughness > 0:
            # second derivative on a non-uniform grid: 2 (s1 - s0) / (h1 + h0), s = slopes
            curv = 2.0 * (slope[:, 1:] - slope[:, :-1]) / (colloc.h1 + colloc.h0)
            loss = loss + config.roughness * (curv**2).mean()
        if config.monotone > 0:
            loss = loss + config.monotone * (torch.relu(slope) ** 2).mean()
        if config.ordering > 0:
            loss = loss + config.ordering * (torch.relu(yc[0] - yc[1]) ** 2).mean()
        return loss

    return loss_fn


def _optimise(net, loss_fn, config: ChannelNetConfig) -> int:
    """Full-batch training; returns the iterations used."""
    iters = 0
    eager_optimizers()
    if config.optimizer == "adam":
        opt = torch.optim.Adam(net.parameters(), lr=config.lr or 1e-2)
        for iters in range(1, config.max_iter + 1):
            opt.zero_grad()
            loss = loss_fn()
            loss.backward()
            step(opt)
        return iters
    # L-BFGS can stop early when its line search stalls at a relu kink; restart it (fresh history) until
    # the iteration budget is spent or a restart no longer lowers the loss.
    best = math.inf
    while iters < config.max_iter:
        budget = config.max_iter - iters
        opt = torch.optim.LBFGS(net.parameters(), lr=config.lr or 1.0, max_iter=budget, max_eval=2 * budget + 1,
                                history_size=config.history, tolerance_grad=1e-12, tolerance_change=config.tolerance,
                                line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = loss_fn()
            loss.backward()
            return loss

        step(opt, closure)
        iters += max(1, int(opt.state[opt._params[0]].get("n_iter", 0)))
        with torch.no_grad():
            now = float(loss_fn())
        if not math.isfinite(now) or (math.isfinite(best) and not now < best - 1e-9 * abs(best)):
            break
        best = now
    return iters
