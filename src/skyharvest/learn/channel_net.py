"""The learned radio channel psi_theta (paper eq. 14-17): a small network from link geometry to mean gain.

Input [d, phi, w] (3D distance, elevation phi = arcsin(ground / d), LoS flag w), hidden layers 60 tanh then
30 relu (configurable), output the mean gain in dB. It is trained on the anchors' measurements only, each
classified LoS / NLoS by the 3D map (exact ``LosIndex`` geometry), by the paper's negative log-likelihood

    L = log(sigma_LoS^2 / sigma_NLoS^2) sum w  +  sum w (g - psi)^2 / sigma_LoS^2  +  sum (1 - w) (g - psi)^2 / sigma_NLoS^2

(eq. 16; ``nll_eq16``). The shadowing spreads sigma_z are known and the anchors' classes w are fixed by the
map, so the first term is a constant during channel learning: minimising L is minimising the
sigma-weighted squared error, which is what the optimiser sees. (In localization the classes depend on
the candidate position, and there the log-ratio term counts; see ``localize``.)

Design, each choice measured (``benchmarks/bench_localization.py`` reruns the comparison):

* Inputs are normalised: distance enters as log10(d) (``distance_feature="log"``), then log10(d) and phi
  are standardised with the training set's (weighted) mean and spread; w stays 0/1; the target is
  standardised too. The channel error is judged over the whole map (docs/model.md section 8), yet random flights
  only see the anchors out to ~450 m while map links reach ~830 m: the fit must extrapolate, and a
  network fed raw d does so far worse.
* Roughness penalty (``roughness``, default 1e-2): the training loss adds the mean squared second
  derivative of the normalised output with respect to the normalised log-distance, on ``collocation``
  log-spaced distances along the scenario's own link geometry (fixed UAV altitude and node height) over
  every distance a map link can have, per class. This is the smoothing-spline prior: where there are
  measurements they dominate; beyond them the curve continues straight in log-distance instead of
  bending at random (the unpenalised network's whole-map RMSE swings between 0.2 and 3 dB with the
  flight seed). It is the only prior added to the paper's likelihood.
* Full-batch L-BFGS (strong-Wolfe line search) in float64 on unique-input statistics (a sum of squares
  over the rows with one input is ss + n (mean - psi)^2, so loss and gradient equal those over the raw
  rows up to a constant). L-BFGS is restarted with a fresh history when its line search stalls at a relu
  kink. It reaches a lower objective than full-batch Adam at a fraction of the time.
* Initialisation: Glorot-uniform weights; the tanh layer's biases spread uniformly over [-2, 2] (the
  standardised input range) rather than zero, which reaches 3-10x lower noise-free error. ``inits``
  networks from different seeded initialisations can be trained, the lowest objective kept; with this
  initialisation a second start did not lower the worst channel RMSE over 10 flight seeds, so the
  default is one.
* Fine-tuned as the log grows (``WorldLearner``, ``warm_start``): the first fit starts from scratch; each
  later fit starts from the previous network *and its input/target normalisation* (so it starts from the
  very function learned before) and runs at most ``warm_iter`` L-BFGS iterations. On the 5-flight
  benchmark logs the fifth fit took 0.37 s instead of 1.52 s, median RMSE 0.106 / 0.251 dB (LoS / NLoS)
  against 0.132 / 0.259 from scratch, worst 0.424 / 0.546 against 0.198 / 0.441
  (``benchmarks/bench_localization.py``). ``warm_start=False`` retrains from
  scratch each time, so the channel is a function of (log, seed) alone.
* Deterministic for a seed: weights are initialised from a local ``torch.Generator``; the global torch RNG
  is seeded inside ``torch.random.fork_rng`` (so callers' RNG state is untouched) and training runs on
  one thread (``threads``), restored afterwards. Two threads were measured 10x slower on the shared
  2-core machine.
* Fallback: if the anchors have measurements of one class only, the network is fitted to that class and
  used for both (``shared_class``); the localization likelihood then still separates the classes by their
  known sigmas. No anchor measurement at all is a ``LearningError``.

Speed trick for PSO: the UAV altitude and the node height are fixed, so d and phi are functions of the
ground distance alone; ``LearnedChannel.table`` evaluates the network once per class on a fine uniform
ground-distance grid (0.05 m by default) and ``GainTable`` interpolates linearly, exact at the grid
points and within ~1e-4 dB between them (tested), at a tiny fraction of a network call's cost.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..channel import link_geometry
from ..errors import LearningError

_ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "sigmoid": torch.nn.Sigmoid, "elu": torch.nn.ELU}


def nll_eq16(gain_db, psi_db, los, sigma_los: float, sigma_nlos: float) -> float:
    """The paper's eq. 16 over measurements: log-ratio term plus sigma-weighted squared errors."""
    g, psi = np.asarray(gain_db, dtype=float), np.asarray(psi_db, dtype=float)
    w = np.asarray(los, dtype=bool)
    r2 = (g - psi) ** 2
    return float(math.log(sigma_los**2 / sigma_nlos**2) * w.sum()
                 + (r2[w] / sigma_los**2).sum() + (r2[~w] / sigma_nlos**2).sum())


@dataclass(frozen=True)
class ChannelNetConfig:
    hidden: tuple[int, ...] = (60, 30)
    activations: tuple[str, ...] = ("tanh", "relu")
    distance_feature: str = "log"  # "log": log10(d); "linear": d (both then standardised)
    optimizer: str = "lbfgs"  # "lbfgs" (full batch, strong Wolfe) or "adam" (full batch)
    max_iter: int = 600  # L-BFGS iterations (per initialisation), or Adam epochs
    lr: float | None = None  # default 1.0 for L-BFGS, 0.01 for Adam
    tolerance: float = 1e-12  # L-BFGS stops when the loss changes less than this
    history: int = 50  # L-BFGS memory
    inits: int = 1  # networks trained from different initialisations; the lowest objective is kept
    warm_start: bool = True  # later fits (WorldLearner) start from the previous network
    warm_iter: int = 150  # L-BFGS iterations of a warm-started fit
    roughness: float = 1e-2  # penalty on d^2 psi / d(log d)^2 over the scenario's distance extent
    collocation: int = 64  # points per class on which the roughness is measured
    seed: int = 0
    threads: int = 1

    def __post_init__(self):
        if len(self.hidden) != len(self.activations) or not self.hidden or min(self.hidden) < 1:
            raise ValueError("hidden and activations must be non-empty and of the same length")
        if any(a not in _ACTIVATIONS for a in self.activations):
            raise ValueError(f"activations must be among {sorted(_ACTIVATIONS)}")
        if self.distance_feature not in ("log", "linear"):
            raise ValueError("distance_feature must be 'log' or 'linear'")
        if self.optimizer not in ("lbfgs", "adam"):
            raise ValueError("optimizer must be 'lbfgs' or 'adam'")
        if min(self.max_iter, self.threads, self.inits, self.history, self.warm_iter) < 1:
            raise ValueError("max_iter, warm_iter, threads, inits and history must be >= 1")
        if self.roughness < 0 or self.collocation < 3:
            raise ValueError("roughness must be >= 0 and collocation >= 3")


@dataclass
class TrainingSet:
    """Anchor measurements reduced to unique (point, node) cells: geometry, class and Gaussian statistics."""

    distance: np.ndarray  # (R,) 3D distance
    elevation: np.ndarray  # (R,) phi
    los: np.ndarray  # (R,) bool, from the 3D map
    mean: np.ndarray  # (R,) mean measured gain at the cell
    count: np.ndarray  # (R,) measurements at the cell
    ss: np.ndarray  # (R,) sum of squared deviations from the mean
    extent: tuple[float, float, float] | None = None  # (d_min, d_max, height): where the channel is queried

    @property
    def n_measurements(self) -> int:
        return int(self.count.sum())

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

    @classmethod
    def from_measurements(cls, distance, elevation, los, gain_db) -> "TrainingSet":
        """One cell per measurement (count 1), e.g. for synthetic data."""
        g = np.asarray(gain_db, dtype=float).reshape(-1)
        return cls(np.asarray(distance, float).reshape(-1), np.asarray(elevation, float).reshape(-1),
                   np.asarray(los, bool).reshape(-1), g, np.ones_like(g), np.zeros_like(g))


def anchor_training_set(log, scenario) -> TrainingSet:
    """The anchors' measurements with their LoS flags from the 3D map (exact geometry)."""
    anchors = np.flatnonzero(scenario.known)
    points, count, mean, ss = log.point_statistics(anchors)
    if count.sum() == 0:
        raise LearningError("no measurement of any anchor node: fly at least one step before learning")
    uav = np.column_stack([points, np.full(len(points), scenario.uav.altitude)])
    nodes = np.column_stack([scenario.nodes_xy[anchors], np.full(len(anchors), scenario.node_height)])
    los = scenario.los_index.los_matrix(uav, nodes)  # (U, A)
    d, phi = link_geometry(uav[:, None, :], nodes[None, :, :])
    have = count > 0
    return TrainingSet(d[have], phi[have], los[have], mean[have], count[have], ss[have], query_extent(scenario))


def query_extent(scenario) -> tuple[float, float, float]:
    """(d_min, d_max, height) of every UAV-node link over the map at the scenario's altitude."""
    h = float(scenario.uav.altitude - scenario.node_height)
    lx, ly = scenario.city.size
    return h, float(math.sqrt(lx**2 + ly**2 + h**2)), h


class _Net(torch.nn.Module):
    def __init__(self, config: ChannelNetConfig, generator: torch.Generator):
        super().__init__()
        layers, width = [], 3
        for h, act in zip(config.hidden, config.activations):
            lin = torch.nn.Linear(width, h, dtype=torch.float64)
            _init_linear(lin, act, generator)
            layers += [lin, _ACTIVATIONS[act]()]
            width = h
        out = torch.nn.Linear(width, 1, dtype=torch.float64)
        _init_linear(out, "linear", generator)
        layers.append(out)
        self.body = torch.nn.Sequential(*layers)

    def forward(self, x):
        return self.body(x).squeeze(-1)


def _init_linear(lin: torch.nn.Linear, act: str, generator: torch.Generator) -> None:
    """Glorot-uniform weights with the activation's gain. Biases: zero, except the tanh layer's, drawn
    uniformly in [-2, 2] so its units' transitions tile the standardised input range (with zero biases
    they all sit at the data mean, and L-BFGS ends in poorer local minima: measured 3-10x higher
    noise-free error)."""
    gain = {"relu": math.sqrt(2.0), "elu": math.sqrt(2.0), "tanh": 5.0 / 3.0}.get(act, 1.0)
    fan_in, fan_out = lin.in_features, lin.out_features
    bound = gain * math.sqrt(6.0 / (fan_in + fan_out))
    with torch.no_grad():
        lin.weight.uniform_(-bound, bound, generator=generator)
        if act == "tanh":
            lin.bias.uniform_(-2.0, 2.0, generator=generator)
        else:
            lin.bias.zero_()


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


@dataclass
class GainTable:
    """Learned mean gain per class on a uniform ground-distance grid, linearly interpolated.

    Valid for one height difference (UAV altitude minus node height). ``values[0]`` is NLoS, ``values[1]``
    LoS; ground distances beyond the grid are clamped to its ends.
    """

    step: float
    values: np.ndarray  # (2, n)
    height: float

    @property
    def max_ground(self) -> float:
        return self.step * (self.values.shape[1] - 1)

    def _locate(self, ground):
        x = np.clip(np.asarray(ground, dtype=float) / self.step, 0.0, self.values.shape[1] - 1.0)
        i = np.minimum(x.astype(np.int64), self.values.shape[1] - 2)
        return i, x - i

    def both(self, ground) -> tuple[np.ndarray, np.ndarray]:
        """(psi_NLoS, psi_LoS) at ground distances (any shape), sharing the index computation."""
        i, t = self._locate(ground)
        v0, v1 = self.values[:, i], self.values[:, i + 1]
        out = v0 + t * (v1 - v0)
        return out[0], out[1]

    def __call__(self, ground, los) -> np.ndarray:
        nlos, los_v = self.both(ground)
        return np.where(np.asarray(los, dtype=bool), los_v, nlos)


@dataclass
class LearnedChannel:
    """psi_theta* as a ``Channel``: mean gain from (d, phi, LoS) in numpy; the known sigmas for shadowing."""

    net: _Net
    config: ChannelNetConfig
    feature_mean: np.ndarray  # (2,) of the distance feature and phi
    feature_scale: np.ndarray  # (2,)
    target_mean: float
    target_scale: float
    sigma_los: float
    sigma_nlos: float
    shared_class: bool | None = None  # None: both classes learned; else the only class the anchors had
    info: dict = field(default_factory=dict)

    def _features(self, distance, elevation, los) -> np.ndarray:
        d = np.asarray(distance, dtype=float)
        f0 = np.log10(d) if self.config.distance_feature == "log" else d
        w = np.asarray(los, dtype=float) if self.shared_class is None else np.full(d.shape, float(self.shared_class))
        x = np.stack(np.broadcast_arrays(f0, np.asarray(elevation, dtype=float), w), axis=-1)
        x[..., :2] = (x[..., :2] - self.feature_mean) / self.feature_scale
        return x

    def mean_gain_db(self, distance, elevation, los) -> np.ndarray:
        x = self._features(distance, elevation, los)
        shape = x.shape[:-1]
        with torch.no_grad():
            y = self.net(torch.from_numpy(np.ascontiguousarray(x.reshape(-1, 3)))).numpy()
        return (self.target_mean + self.target_scale * y).reshape(shape)

    def sigma_db(self, los) -> np.ndarray:
        return np.where(np.asarray(los, dtype=bool), self.sigma_los, self.sigma_nlos)

    def state_dict(self) -> dict:
        """Everything needed to rebuild this channel exactly (numpy arrays and plain values)."""
        return {"config": dataclasses.asdict(self.config),
                "net": {k: v.detach().numpy().copy() for k, v in self.net.state_dict().items()},
                "feature_mean": np.asarray(self.feature_mean, dtype=float).copy(),
                "feature_scale": np.asarray(self.feature_scale, dtype=float).copy(),
                "target_mean": float(self.target_mean), "target_scale": float(self.target_scale),
                "sigma_los": self.sigma_los, "sigma_nlos": self.sigma_nlos, "shared_class": self.shared_class,
                "info": dict(self.info)}

    @classmethod
    def from_state_dict(cls, d: dict) -> "LearnedChannel":
        cfg = dict(d["config"])
        cfg["hidden"], cfg["activations"] = tuple(cfg["hidden"]), tuple(cfg["activations"])
        config = ChannelNetConfig(**cfg)
        net = _Net(config, torch.Generator().manual_seed(0))
        net.load_state_dict({k: torch.as_tensor(np.asarray(v)) for k, v in d["net"].items()})
        return cls(net.eval(), config, np.asarray(d["feature_mean"], dtype=float),
                   np.asarray(d["feature_scale"], dtype=float), float(d["target_mean"]), float(d["target_scale"]),
                   float(d["sigma_los"]), float(d["sigma_nlos"]), d["shared_class"], dict(d.get("info", {})))

    def table(self, height: float, max_ground: float, step: float = 0.05) -> GainTable:
        """Tabulate both classes for a fixed height difference on ground distances [0, max_ground]."""
        n = int(math.ceil(max_ground / step)) + 2
        ground = np.arange(n) * step
        uav = np.column_stack([ground, np.zeros(n), np.full(n, float(height))])
        d, phi = link_geometry(uav, np.zeros(3))
        values = np.stack([self.mean_gain_db(d, phi, np.zeros(n, bool)), self.mean_gain_db(d, phi, np.ones(n, bool))])
        return GainTable(step, values, float(height))


def train_channel(data: TrainingSet, sigma_los: float, sigma_nlos: float,
                  config: ChannelNetConfig = ChannelNetConfig(), init: "LearnedChannel | None" = None) -> LearnedChannel:
    """Fit psi_theta to classified anchor measurements by the sigma-weighted squared error (eq. 16-17).

    ``config.inits`` networks are trained from different seeded initialisations and the one with the
    lowest training objective is kept. ``init``: fine-tune that channel instead (its weights and
    normalisation, ``config.warm_iter`` iterations), when it has the same architecture and classes.
    """
    t0 = time.perf_counter()
    data = data.merged()
    if not data.count.sum() > 0:
        raise LearningError("no anchor measurement to learn the channel from")
    d, phi, w, m, n = data.distance, data.elevation, data.los, data.mean, data.count
    if not (np.isfinite(d).all() and np.isfinite(phi).all() and np.isfinite(m).all() and (d > 0).all()):
        raise LearningError("anchor measurements must have finite gains and positive distances")
    shared = bool(w[0]) if (w.all() or not w.any()) else None  # one class only: documented fallback
    f0 = np.log10(d) if config.distance_feature == "log" else d
    feats = np.column_stack([f0, phi])
    wts = n / np.where(w, sigma_los**2, sigma_nlos**2)
    fmean = np.average(feats, axis=0, weights=wts)
    fscale = np.sqrt(np.average((feats - fmean) ** 2, axis=0, weights=wts))
    fscale = np.where(fscale > 1e-9 * np.maximum(np.abs(fmean), 1.0), fscale, 1.0)
    tmean = float(np.average(m, weights=wts))
    tscale = float(np.sqrt(np.average((m - tmean) ** 2, weights=wts)))
    tscale = tscale if tscale > 1e-9 * max(abs(tmean), 1.0) else 1.0
    warm = init is not None and init.shared_class == shared and all(
        getattr(init.config, k) == getattr(config, k) for k in ("hidden", "activations", "distance_feature"))
    if warm:
        fmean, fscale = np.asarray(init.feature_mean, dtype=float), np.asarray(init.feature_scale, dtype=float)
        tmean, tscale = float(init.target_mean), float(init.target_scale)
    wflag = w.astype(float) if shared is None else np.full(len(w), float(shared))
    x = torch.from_numpy(np.column_stack([(feats - fmean) / fscale, wflag]))
    y = torch.from_numpy((m - tmean) / tscale)
    wt = torch.from_numpy(wts / wts.sum())
    rough = None
    if config.roughness > 0:
        # Collocation points along the scenario's own link geometry (log-spaced distances over the extent
        # where the channel will be queried), one row per class.
        dmin, dmax, height = data.extent if data.extent is not None else (float(d.min()), float(d.max()), None)
        dc = np.geomspace(dmin, dmax, config.collocation)
        if height is not None:
            phic = np.arccos(np.clip(height / dc, -1.0, 1.0))
        else:
            order = np.argsort(d)
            phic = np.interp(dc, d[order], phi[order])
        f0c = np.log10(dc) if config.distance_feature == "log" else dc
        fc = (np.column_stack([f0c, phic]) - fmean) / fscale
        classes = [shared] if shared is not None else [False, True]
        xc = torch.from_numpy(np.concatenate([np.column_stack([fc, np.full(len(dc), float(c))]) for c in classes]))
        dz = np.diff(fc[:, 0])
        rough = (xc, len(classes), torch.from_numpy(dz[1:]), torch.from_numpy(dz[:-1]))

    best_net, best_loss, iters_total = None, math.inf, 0
    with _torch_session(config.seed, config.threads):
        for r in range(1 if warm else config.inits):
            seed = int(np.random.SeedSequence([config.seed, r]).generate_state(1)[0])
            net = _Net(config, torch.Generator().manual_seed(seed))
            if warm:
                net.load_state_dict(init.net.state_dict())
            loss_fn = _objective(net, x, y, wt, config.roughness, rough)
            iters_total += _optimise(net, loss_fn, dataclasses.replace(config, max_iter=config.warm_iter) if warm
                                     else config)
            with torch.no_grad():
                final = float(loss_fn())
            if math.isfinite(final) and final < best_loss:
                best_net, best_loss = net, final
    if best_net is None:
        raise LearningError("channel training diverged (non-finite loss)")
    ch = LearnedChannel(best_net.eval(), config, fmean, fscale, tmean, tscale, float(sigma_los), float(sigma_nlos),
                        shared)
    # Full eq. 16 over the raw measurements: the constant terms (log ratio, within-cell scatter) added back.
    psi = ch.mean_gain_db(d, phi, w)
    sig2 = np.where(w, sigma_los**2, sigma_nlos**2)
    nll = float(math.log(sigma_los**2 / sigma_nlos**2) * n[w].sum() + ((data.ss + n * (m - psi) ** 2) / sig2).sum())
    ch.info = {"nll": nll, "objective": best_loss, "fit_rmse_db": float(np.sqrt((n * (m - psi) ** 2).sum() / n.sum())),
               "iterations": iters_total, "seconds": time.perf_counter() - t0, "rows": int(len(m)),
               "measurements": int(n.sum()), "los_measurements": int(n[w].sum()),
               "nlos_measurements": int(n[~w].sum()), "shared_class": shared, "warm_start": bool(warm)}
    return ch


def _objective(net, x, y, wt, roughness: float, rough):
    """Normalised weighted squared error (eq. 16 without its constants) plus the roughness penalty."""

    def loss_fn():
        loss = (wt * (net(x) - y) ** 2).sum()
        if rough is not None:
            xc, nclass, h1, h0 = rough
            yc = net(xc).reshape(nclass, -1)
            # second derivative on a non-uniform grid: 2 (s1 - s0) / (h1 + h0), s = slopes
            s1 = (yc[:, 2:] - yc[:, 1:-1]) / h1
            s0 = (yc[:, 1:-1] - yc[:, :-2]) / h0
            curv = 2.0 * (s1 - s0) / (h1 + h0)
            loss = loss + roughness * (curv**2).mean()
        return loss

    return loss_fn


def _optimise(net, loss_fn, config: ChannelNetConfig) -> int:
    """Full-batch training; returns the iterations used."""
    iters = 0
    if config.optimizer == "adam":
        opt = torch.optim.Adam(net.parameters(), lr=config.lr or 1e-2)
        for iters in range(1, config.max_iter + 1):
            opt.zero_grad()
            loss = loss_fn()
            loss.backward()
            opt.step()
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

        opt.step(closure)
        iters += max(1, int(opt.state[opt._params[0]].get("n_iter", 0)))
        with torch.no_grad():
            now = float(loss_fn())
        if not math.isfinite(now) or (math.isfinite(best) and not now < best - 1e-9 * abs(best)):
            break
        best = now
    return iters
