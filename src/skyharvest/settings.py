"""The settings tree: every training and learning hyperparameter, typed, with one strict parser.

``TrainConfig`` holds the sections ``dqn``, ``map_dqn``, ``model`` (model-aided methods) and ``learning``
(the world learner's flat table: channel network, localization, PSO, joint learning, channel prior; its
keys are listed by ``learn.learner.learning_fields``), plus a few top-level keys. Defaults are the
paper's where the paper gives them.

``parse_settings`` is the one way in: a TOML file (``load_settings``), a Python mapping, a sweep's
manifest all pass through it, so an unknown key or a wrong type anywhere is refused with one line naming
where it came from and the key, before any run folder is created or any world is built.
``settings_to_toml`` is the one way out (``skyharvest config``); ``to_dict`` gives the tree as plain
values and ``parse_settings(cfg.to_dict())`` returns ``cfg``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from ._io import toml_value
from ._strict import model_of, validated
from .errors import SkyharvestError

@dataclass(frozen=True)
class DQNConfig:
    hidden: tuple[int, ...] = (120, 120)  # paper: 2 hidden layers x 120 relu
    lr: float = 1e-3  # beta, Adam
    gamma: float = 0.99
    batch_size: int = 64  # M samples per gradient step
    buffer_size: int = 50_000
    target_sync: int = 5  # N_target, in episodes (paper: every N_target episodes, t counts episodes)
    eps_start: float = 1.0
    eps_final: float = 0.02
    kappa: float = 0.01  # eps = eps_final + (eps_start - eps_final) exp(-kappa t), t in episodes
    updates_per_step: int = 4  # gradient steps per (joint) environment step (measured: 4 learns much faster than 1)
    learning_starts: int = 256  # transitions in the buffers before the first gradient step
    grad_clip: float = 10.0
    double_dqn: bool = False  # the paper's DQN; True uses the online net to pick the bootstrap action
    tau: float = 0.0  # 0: hard target sync every target_sync episodes; > 0: soft update after each gradient step
    exploration: str = "epsilon"  # epsilon (greedy, the schedule above) | softmax (Boltzmann, `temperature`)
    temperature: float = 0.1  # softmax exploration: P(a) ~ exp(Q(s, a) / temperature)
    amsgrad: bool = False


@dataclass(frozen=True)
class MapDQNConfig(DQNConfig):
    """The map-based agent (Bayerlein et al. 2020): its map, its network and its DDQN settings.

    Their published values where they fit our MDP; departures (README, "map-based DQN") are marked.
    """

    layers: tuple[str, ...] = ("nfz", "buildings", "start", "end", "radio")  # agents/map_obs.py LAYERS
    local_map: bool = True
    local_size: int = 9  # departure: theirs 17 cells of 10 m; ours 9 cells of `step` (450 m on the paper map)
    global_map: bool = True
    global_scaling: int = 3  # g: average pooling in g x g blocks
    conv_layers: int = 2
    conv_kernels: int = 16
    conv_kernel_size: int = 3  # departure: theirs 5; our maps are 9-11 cells wide
    hidden: tuple[int, ...] = (256, 256, 256)
    lr: float = 1e-3  # departure: theirs 3e-5 for ~1e6 steps; ours learns in ~1e4 (3e-5 measured: plateau at 0.89)
    gamma: float = 0.95
    batch_size: int = 128
    buffer_size: int = 50_000
    updates_per_step: int = 1
    learning_starts: int = 128  # departure: they pre-fill half the replay memory (25,000 random steps)
    grad_clip: float = 0.0  # 0: none (theirs)
    double_dqn: bool = True
    tau: float = 0.005
    exploration: str = "softmax"
    temperature: float = 0.1
    amsgrad: bool = True
    deployed: str = "target"  # whose greedy policy is flown and scored: target (theirs: test episodes, saved model) | online


@dataclass(frozen=True)
class ModelAidedConfig:
    sim_episodes: int = 150  # I, simulated episodes per real episode (sim_schedule = "fixed")
    sim_schedule: str = "adaptive"  # "adaptive": train until the greedy flight is near the learned optimum
    sim_min_episodes: int = 32  # adaptive: at least this many simulated episodes per real episode
    sim_max_episodes: int = 2400  # adaptive: at most this many
    sim_tolerance: float = 0.005  # adaptive: stop when greedy >= (1 - tolerance) x the learned world's optimum
    sim_demonstrations: bool = True  # adaptive: the learned world's optimal flight joins the replay every batch
    gamma: float = 0.999  # model-aided DQN's discount, in place of dqn.gamma (the paper's 0.99): near 1, so that it
    # trains towards the undiscounted data the DP optimum and the score count (1: exactly; slower from scratch)
    sim_sync_steps: int = 64  # adaptive: also sync the target every this many gradient steps (0: N_target episodes)
    sim_parallel: int = 16  # simulated episodes stepped together (sim_updates_per_step gradient steps per joint step)
    sim_batch_size: int = 256  # M of the simulated phase's gradient steps (model-aided DQN; dqn.batch_size elsewhere)
    sim_updates_per_step: int = 1  # gradient steps per joint simulated step (measured: 1 x 256 trains as well as
    # 4 x 64, in about half the time: README, "Speed")
    sim_reward: str = "expected"  # rewards in the learned world: its expected data, or sampled shadowing
    relabel: bool = True  # recompute stored simulated rewards in each new learned world (expected rewards)
    first_flight: str = "greedy"  # Algorithm 1 flies the (untrained) greedy policy; or "random-safe"
    exploration: str = "thompson"  # real flights while uncertain: plan a posterior-sampled world; or "none"
    explore_uncertainty_m: float = 10.0  # explore while some node's posterior RMS distance exceeds this
    explore_channel_db: float = 3.0  # ... or some class's curve is uncertain by more than this at 100 m
    plan_samples: int = 16  # both model-aided methods plan / train in the posterior-expected world: step data
    # averaged over the most likely world and this many posterior draws (0: the most likely world alone)
    in_flight: str = "default"  # learn and replan during real flights: default (on for model-aided-mpc only) | on | off
    replan_every: int = 1  # in flight: update the learned world and replan every this many steps
    in_flight_later: str = "plan"  # once a between-flight world exists: fly its optimum (plan) | correct it in flight (ratio)
    in_flight_grid_m: float = 10.0  # in flight: step of the grid of candidate node positions (m)
    in_flight_model_error_db: float = 1.0  # in flight: added in quadrature to the learned shadowing (dB)
    in_flight_tempering: float = 1.0  # in flight: node likelihoods raised to 1 / this (>= 1; > 1 less confident)


@dataclass(frozen=True)
class TrainConfig:
    """Every training setting (``skyharvest config`` prints them as TOML); defaults are the paper's."""

    dqn: DQNConfig = field(default_factory=DQNConfig)
    map_dqn: MapDQNConfig = field(default_factory=MapDQNConfig)  # method map-dqn (map-dqn-mlp uses dqn)
    model: ModelAidedConfig = field(default_factory=ModelAidedConfig)
    obs_encoding: str = "onehot-battery"  # raw | onehot | onehot-battery (agents/features.py)
    learning: dict = field(default_factory=dict)  # WorldLearner settings (learn/), defaults when empty
    penalty: float | None = None  # lambda; None takes the scenario's [safety] penalty
    torch_threads: int = 1

    def to_dict(self) -> dict:
        """The whole tree as plain values (JSON/TOML-ready); ``parse_settings`` reads it back unchanged."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, where: str = "settings") -> "TrainConfig":
        """The strict parser (``parse_settings``): unknown keys and wrong types are refused."""
        return parse_settings(d, where)

    def validate(self) -> None:
        """Refuse settings no run could use; raises ValueError naming the key."""
        from .agents.map_obs import LAYERS

        m, g = self.model, self.map_dqn
        checks = _dqn_checks(self.dqn, "dqn") + _dqn_checks(g, "map_dqn") + [
            (len(g.layers) >= 1 and set(g.layers) <= set(LAYERS) and len(set(g.layers)) == len(g.layers),
             f"map_dqn.layers: distinct names from {', '.join(LAYERS)}"),
            (g.local_map or g.global_map, "map_dqn: needs local_map or global_map"),
            (g.local_size >= 1 and g.local_size % 2 == 1, "map_dqn.local_size: must be odd and >= 1"),
            (g.global_scaling >= 1 and g.global_scaling % 2 == 1, "map_dqn.global_scaling: must be odd and >= 1"),
            (g.deployed in ("online", "target"), "map_dqn.deployed: must be online or target"),
            (g.conv_layers >= 0 and g.conv_kernels >= 1 and g.conv_kernel_size >= 1,
             "map_dqn: needs conv_layers >= 0, conv_kernels >= 1, conv_kernel_size >= 1"),
            (m.sim_episodes >= 0, "model.sim_episodes: must be >= 0"), (m.sim_parallel >= 1, "model.sim_parallel: must be >= 1"),
            (m.sim_schedule in ("adaptive", "fixed"), "model.sim_schedule: must be adaptive or fixed"),
            (0 <= m.sim_min_episodes <= m.sim_max_episodes, "model: needs 0 <= sim_min_episodes <= sim_max_episodes"),
            (0 <= m.sim_tolerance < 1, "model.sim_tolerance: must be in [0, 1)"),
            (m.sim_sync_steps >= 0, "model.sim_sync_steps: must be >= 0"),
            (0 < m.gamma <= 1, "model.gamma: must be in (0, 1]"),
            (m.exploration in ("thompson", "none"), "model.exploration: must be thompson or none"),
            (m.plan_samples >= 0, "model.plan_samples: must be >= 0"),
            (m.in_flight in ("default", "on", "off"), "model.in_flight: must be default, on or off"),
            (m.replan_every >= 1, "model.replan_every: must be >= 1"),
            (m.in_flight_later in ("plan", "ratio"), "model.in_flight_later: must be plan or ratio"),
            (m.in_flight_grid_m > 0, "model.in_flight_grid_m: must be > 0"),
            (m.in_flight_model_error_db >= 0, "model.in_flight_model_error_db: must be >= 0"),
            (m.in_flight_tempering >= 1, "model.in_flight_tempering: must be >= 1"),
            (m.explore_uncertainty_m >= 0 and m.explore_channel_db >= 0,
             "model: explore_uncertainty_m and explore_channel_db must be >= 0"),
            (not (m.relabel and m.sim_reward == "sampled"), "model.relabel: needs sim_reward = expected"),
            (m.sim_reward in ("expected", "sampled"), "model.sim_reward: must be expected or sampled"),
            (m.first_flight in ("greedy", "random-safe"), "model.first_flight: must be greedy or random-safe"),
            (self.obs_encoding in ("raw", "onehot", "onehot-battery"), "obs_encoding: must be raw, onehot or onehot-battery"),
            (self.penalty is None or self.penalty > 0, "penalty: must be > 0"),
            (self.torch_threads >= 1, "torch_threads: must be >= 1"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)
        _check_limits(self)

def _dqn_checks(d: DQNConfig, where: str) -> list[tuple[bool, str]]:
    return [
        (all(h >= 1 for h in d.hidden), f"{where}.hidden: every layer needs >= 1 unit"),
        (d.lr > 0, f"{where}.lr: must be > 0"), (0 <= d.gamma <= 1, f"{where}.gamma: must be in [0, 1]"),
        (d.batch_size >= 1, f"{where}.batch_size: must be >= 1"),
        (d.buffer_size >= 1, f"{where}.buffer_size: must be >= 1"),
        (d.target_sync >= 1, f"{where}.target_sync: must be >= 1"),
        (0 <= d.eps_final <= d.eps_start <= 1, f"{where}: needs 0 <= eps_final <= eps_start <= 1"),
        (d.kappa >= 0, f"{where}.kappa: must be >= 0"),
        (d.updates_per_step >= 0, f"{where}.updates_per_step: must be >= 0"),
        (0 <= d.tau <= 1, f"{where}.tau: must be in [0, 1]"),
        (d.exploration in ("epsilon", "softmax"), f"{where}.exploration: must be epsilon or softmax"),
        (d.temperature > 0, f"{where}.temperature: must be > 0"),
    ]


def _limit_ranges():
    """Section -> key -> (low, high): the resource limits (limits.py) each setting is held to."""
    from . import limits as L

    it, rep = (0, L.MAX_ITERATIONS), (0, L.MAX_REPEATS)
    side = (1, int(L.MAX_LATTICE_CELLS ** 0.5))  # a map side in cells: never beyond a square lattice's
    dqn = {"hidden": (1, L.MAX_HIDDEN), "batch_size": (1, L.MAX_BATCH), "buffer_size": (1, L.MAX_BUFFER),
           "target_sync": it, "updates_per_step": it, "learning_starts": (0, L.MAX_BUFFER)}
    map_dqn = {**dqn, "local_size": side, "global_scaling": side, "conv_layers": (0, L.MAX_LAYERS),
               "conv_kernels": (1, L.MAX_HIDDEN), "conv_kernel_size": side}
    model = {"sim_episodes": it, "sim_min_episodes": it, "sim_max_episodes": it, "sim_sync_steps": it,
             "sim_parallel": (1, L.MAX_BATCH), "sim_batch_size": (1, L.MAX_BATCH), "sim_updates_per_step": it,
             "plan_samples": rep,
             "explore_uncertainty_m": (0, L.MAX_CITY_EXTENT_M), "explore_channel_db": (0, L.MAX_ABS_DB),
             "replan_every": (1, L.MAX_BATTERY_STEPS), "in_flight_grid_m": (L.MIN_LENGTH_M, L.MAX_CITY_EXTENT_M),
             "in_flight_model_error_db": (0, L.MAX_SIGMA_DB), "in_flight_tempering": (1, L.MAX_ITERATIONS)}
    top = {"torch_threads": (1, L.MAX_THREADS)}
    return {"dqn": dqn, "map_dqn": map_dqn, "model": model, "": top}


def _check_limits(cfg: "TrainConfig") -> None:
    """Refuse sizes beyond the resource limits (ValueError naming the key), before anything is allocated."""
    from . import limits
    from ._strict import check_ranges, dense_params

    values = {"dqn": asdict(cfg.dqn), "map_dqn": asdict(cfg.map_dqn), "model": asdict(cfg.model),
              "": {"torch_threads": cfg.torch_threads}}
    for where, ranges in _limit_ranges().items():
        check_ranges(values[where], ranges, where, lengths={"hidden": limits.MAX_LAYERS})
    for where in ("dqn", "map_dqn"):
        hidden = getattr(cfg, where).hidden
        n = dense_params([1, *hidden, 5])  # a lower bound: the input layer's width depends on the scenario
        if n > limits.MAX_NETWORK_PARAMS:
            raise ValueError(f"{where}.hidden: {list(hidden)} gives over {n:,} network weights "
                             f"(at most {limits.MAX_NETWORK_PARAMS:,})")
    g = cfg.map_dqn
    conv = g.conv_layers * (g.conv_kernels + 1) * g.conv_kernels * g.conv_kernel_size ** 2
    if conv > limits.MAX_NETWORK_PARAMS:
        raise ValueError(f"map_dqn.conv_kernels: {g.conv_layers} layers of {g.conv_kernels} kernels of "
                         f"{g.conv_kernel_size} x {g.conv_kernel_size} give over {conv:,} weights "
                         f"(at most {limits.MAX_NETWORK_PARAMS:,})")


_SECTIONS = {"dqn": DQNConfig, "map_dqn": MapDQNConfig, "model": ModelAidedConfig}
_TOP = frozenset({"dqn", "map_dqn", "model", "learning"})


def parse_settings(data, where: str = "settings") -> TrainConfig:
    """A ``TrainConfig`` from a mapping of sections (missing keys take their defaults).

    ``where`` names the source in messages (``config run.toml``); every problem is a ``SkyharvestError``
    of one line: ``<where>: <section>.<key>: <what is wrong>``.
    """
    if not isinstance(data, dict):
        raise SkyharvestError(f"{where}: settings must be a table (got {type(data).__name__})")
    data = dict(data)
    unknown = [k for k in data if k not in {f.name for f in fields(TrainConfig)}]
    if unknown:
        known = ", ".join(f.name for f in fields(TrainConfig))
        raise SkyharvestError(f"{where}: {unknown[0]}: unknown key or section (known: {known})")
    try:
        sections = {name: cls(**validated(model_of(cls), data.pop(name, {}), name)) for name, cls in _SECTIONS.items()}
        learning = _parse_learning(data.pop("learning", {}))
        top = validated(model_of(TrainConfig, _TOP), data, "")
        cfg = TrainConfig(**sections, learning=learning, **top)
        cfg.validate()
    except ValueError as exc:
        raise SkyharvestError(f"{where}: {exc}") from None
    return cfg


def _parse_learning(values) -> dict:
    """The ``[learning]`` table checked key by key and as a whole (the learner's own cross-checks)."""
    from .learn.learner import learning_config_from_dict, learning_model

    clean = validated(learning_model(), values, "learning")
    try:
        learning_config_from_dict(clean)  # the sections' own cross-checks (e.g. grid_step > 0)
    except SkyharvestError as exc:
        raise ValueError(str(exc)) from None
    return clean


def load_settings(path) -> TrainConfig:
    """Settings from a TOML file (sections dqn, map_dqn, model, learning), or the defaults for None."""
    import tomllib
    from pathlib import Path

    from ._io import read_text

    if path is None:
        return TrainConfig()
    if not Path(path).exists():
        raise SkyharvestError(f"config {path}: not found")
    if Path(path).is_dir():
        raise SkyharvestError(f"config {path}: is a directory, not a TOML file")
    try:  # a FIFO, device or oversized file is refused without blocking; deep nesting before tomllib recurses
        data = tomllib.loads(read_text(path, "settings file", nested=True))
    except SkyharvestError as exc:
        raise SkyharvestError(f"config {' '.join(str(exc).split())}") from None
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise SkyharvestError(f"config {path}: not readable TOML ({' '.join(str(exc).split())})") from None
    return parse_settings(data, where=f"config {path}")


def settings_to_toml(cfg: TrainConfig) -> str:
    """The whole tree as a TOML file ``load_settings`` reads back; unset learning keys as comments."""
    from .learn.learner import learning_fields

    lines = ["# skyharvest training settings (every key optional; defaults shown)"]
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if f.name in _TOP:
            continue
        lines.append(f"# {f.name} = <scenario's [safety] penalty>" if v is None else f"{f.name} = {toml_value(v)}")
    for section in _SECTIONS:
        lines.append(f"\n[{section}]")
        sub = getattr(cfg, section)
        lines += [f"{f.name} = {toml_value(getattr(sub, f.name))}" for f in fields(sub)]
    lines.append("\n[learning]  # channel network (learn/channel_net.py), localization and PSO (learn/localize.py)")
    for k, (section, default, _) in learning_fields().items():
        if k in cfg.learning:
            lines.append(f"{k} = {toml_value(cfg.learning[k])}")
        else:
            lines.append(f"# {k} = {'<none>' if default is None else toml_value(default)}  ({section})")
    return "\n".join(lines) + "\n"
