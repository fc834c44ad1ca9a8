"""The learned radio channel psi_theta: a small network from link geometry to mean gain.

Input [d, phi, w] (3D distance, elevation phi = arcsin(ground / d), LoS flag w), hidden layers 60 tanh then
30 relu (configurable, ``ChannelNetConfig``), output the mean gain in dB; with ``line`` (the default) the
output is a per-class log-distance line plus the network's residual. ``LearnedChannel`` is the trained
network as a ``Channel``: it applies the input and target normalisation it was fitted with, is saved and
rebuilt exactly (``state_dict``), and tabulates itself for the localization search (``table``).

Here is what the channel *is*; how it is fitted (the eq. 16 objective, penalties, L-BFGS, warm starts,
and why each choice) is ``channel_net`` (measurements: docs/design.md#channel-network).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import torch

from ..channel import link_geometry
from .gain_table import GainTable
from .priors import X0

_ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "sigmoid": torch.nn.Sigmoid, "elu": torch.nn.ELU}


@dataclass(frozen=True)
class ChannelNetConfig:
    hidden: tuple[int, ...] = (60, 30)
    activations: tuple[str, ...] = ("tanh", "relu")
    distance_feature: str = "log"  # "log": log10(d); "linear": d (both then standardised)
    optimizer: str = "lbfgs"  # "lbfgs" (full batch, strong Wolfe) or "adam" (full batch)
    max_iter: int = 600  # L-BFGS iterations (per initialisation), or Adam epochs
    lr: float | None = None  # default 1.0 for L-BFGS, 0.01 for Adam
    tolerance: float = 1e-12  # L-BFGS stops when the loss changes less than this
    history: int = 20  # L-BFGS memory (longer was slower per fit, same objective: docs/design.md#channel-network)
    inits: int = 1  # networks trained from different initialisations; the lowest objective is kept
    warm_start: bool = True  # later fits (WorldLearner) start from the previous network
    warm_iter: int = 50  # L-BFGS iterations of a warm-started fit
    roughness: float = 1e-2  # penalty on d^2 psi / d(log d)^2 over the scenario's distance extent
    monotone: float = 10.0  # penalty on a gain that grows with distance
    ordering: float = 10.0  # penalty on NLoS above LoS
    line: bool = True  # psi = per-class log-distance line (Gaussian prior) + network residual; False: network only
    residual: float = 1.0  # penalty on the residual's size on the collocation points (line = True)
    bin_decades: float = 0.001  # pool training cells per class into bins of log10(d) this wide; 0: no pooling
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
        if min(self.roughness, self.monotone, self.ordering, self.residual, self.bin_decades) < 0 or self.collocation < 3:
            raise ValueError("roughness, monotone, ordering and residual must be >= 0 and collocation >= 3")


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
        if config.line:  # the residual starts at exactly zero: the fit starts from the lines' closed form
            with torch.no_grad():
                out.weight.zero_()
        layers.append(out)
        self.body = torch.nn.Sequential(*layers)
        # Per class (row 0 NLoS, 1 LoS): level at 100 m and slope per decade, in normalised target units.
        self.line = torch.nn.Parameter(torch.zeros(2, 2, dtype=torch.float64), requires_grad=config.line)

    def parts(self, x):
        """(network residual, line) for x (..., 4): standardised distance feature and phi, LoS flag, log10(d) - 2."""
        w = x[..., 2:3]
        c = w * self.line[1] + (1.0 - w) * self.line[0]
        return self.body(x[..., :3]).squeeze(-1), c[..., 0] + c[..., 1] * x[..., 3]

    def forward(self, x):
        residual, line = self.parts(x)
        return residual + line


def _init_linear(lin: torch.nn.Linear, act: str, generator: torch.Generator) -> None:
    """Glorot-uniform weights with the activation's gain. Biases: zero, except the tanh layer's, drawn
    uniformly in [-2, 2] so its units' transitions tile the standardised input range (with zero biases
    they all sit at the data mean, and L-BFGS ends in poorer local minima, of much higher noise-free error;
    measurements: docs/design.md#channel-network)."""
    gain = {"relu": math.sqrt(2.0), "elu": math.sqrt(2.0), "tanh": 5.0 / 3.0}.get(act, 1.0)
    fan_in, fan_out = lin.in_features, lin.out_features
    bound = gain * math.sqrt(6.0 / (fan_in + fan_out))
    with torch.no_grad():
        lin.weight.uniform_(-bound, bound, generator=generator)
        if act == "tanh":
            lin.bias.uniform_(-2.0, 2.0, generator=generator)
        else:
            lin.bias.zero_()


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
    info: dict = field(default_factory=dict)
    # ``table`` results, shared by copies (``dataclasses.replace``: same net): a fit is tabulated by the
    # localizer in every round and by the posterior draws, 20,000 network rows each time
    tables: dict = field(default_factory=dict, repr=False, compare=False)

    def _features(self, distance, elevation, los) -> np.ndarray:
        d = np.asarray(distance, dtype=float)
        f0 = np.log10(d) if self.config.distance_feature == "log" else d
        w = np.asarray(los, dtype=float)
        x = np.stack(np.broadcast_arrays(f0, np.asarray(elevation, dtype=float), w, np.log10(d) - X0), axis=-1)
        x[..., :2] = (x[..., :2] - self.feature_mean) / self.feature_scale
        return x

    def mean_gain_db(self, distance, elevation, los) -> np.ndarray:
        x = self._features(distance, elevation, los)
        shape = x.shape[:-1]
        with torch.no_grad():
            y = self.net(torch.from_numpy(np.ascontiguousarray(x.reshape(-1, 4)))).numpy()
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
                "sigma_los": self.sigma_los, "sigma_nlos": self.sigma_nlos, "info": dict(self.info)}

    @classmethod
    def from_state_dict(cls, d: dict) -> "LearnedChannel":
        cfg = dict(d["config"])
        cfg["hidden"], cfg["activations"] = tuple(cfg["hidden"]), tuple(cfg["activations"])
        config = ChannelNetConfig(**cfg)
        net = _Net(config, torch.Generator().manual_seed(0))
        net.load_state_dict({k: torch.as_tensor(np.asarray(v)) for k, v in d["net"].items()})
        return cls(net.eval(), config, np.asarray(d["feature_mean"], dtype=float),
                   np.asarray(d["feature_scale"], dtype=float), float(d["target_mean"]), float(d["target_scale"]),
                   float(d["sigma_los"]), float(d["sigma_nlos"]), dict(d.get("info", {})))

    def table(self, height: float, max_ground: float, step: float = 0.05) -> GainTable:
        """Tabulate both classes for a fixed height difference on ground distances [0, max_ground] (cached)."""
        key = (float(height), float(max_ground), float(step), id(self.net), self.target_mean, self.target_scale,
               tuple(np.asarray(self.feature_mean, float)), tuple(np.asarray(self.feature_scale, float)))
        if key not in self.tables:
            table = self._table(height, max_ground, step)
            for a in (table.values, table.log_distance):
                a.setflags(write=False)  # shared: nobody may edit it in place
            self.tables[key] = table
        return self.tables[key]

    def _table(self, height: float, max_ground: float, step: float) -> GainTable:
        n = int(math.ceil(max_ground / step)) + 2
        ground = np.arange(n) * step
        uav = np.column_stack([ground, np.zeros(n), np.full(n, float(height))])
        d, phi = link_geometry(uav, np.zeros(3))
        values = np.stack([self.mean_gain_db(d, phi, np.zeros(n, bool)), self.mean_gain_db(d, phi, np.ones(n, bool))])
        return GainTable(step, values, float(height), np.log10(d))
