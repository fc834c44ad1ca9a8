"""Every hyperparameter in one place, with the paper's values where the paper gives them."""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, field, fields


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


@dataclass(frozen=True)
class ModelAidedConfig:
    sim_episodes: int = 150  # I, simulated episodes per real episode (sim_schedule = "fixed")
    sim_schedule: str = "adaptive"  # "adaptive": train until the greedy flight is near the learned optimum
    sim_min_episodes: int = 32  # adaptive: at least this many simulated episodes per real episode
    sim_max_episodes: int = 2400  # adaptive: at most this many
    sim_tolerance: float = 0.005  # adaptive: stop when greedy >= (1 - tolerance) x the learned world's optimum
    sim_parallel: int = 16  # simulated episodes stepped together (one gradient step per joint step)
    sim_reward: str = "expected"  # rewards in the learned world: its expected data, or sampled shadowing
    relabel: bool = True  # recompute stored simulated rewards in each new learned world (expected rewards)
    first_flight: str = "greedy"  # Algorithm 1 flies the (untrained) greedy policy; or "random-safe"
    exploration: str = "thompson"  # real flights while uncertain: plan a posterior-sampled world; or "none"
    explore_uncertainty_m: float = 10.0  # explore while some node's posterior RMS distance exceeds this
    explore_channel_db: float = 3.0  # ... or some class's curve is uncertain by more than this at 100 m


@dataclass(frozen=True)
class TrainConfig:
    """Every training setting (``skyharvest config`` prints them as TOML); defaults are the paper's."""

    dqn: DQNConfig = field(default_factory=DQNConfig)
    model: ModelAidedConfig = field(default_factory=ModelAidedConfig)
    obs_encoding: str = "onehot-battery"  # raw | onehot | onehot-battery (agents/features.py)
    learning: dict = field(default_factory=dict)  # WorldLearner settings (learn/), defaults when empty
    penalty: float | None = None  # lambda; None takes the scenario's [safety] penalty
    torch_threads: int = 1

    def to_dict(self) -> dict:
        return asdict(self)

    def validate(self) -> None:
        """Refuse settings no run could use; raises ValueError naming the key."""
        d, m = self.dqn, self.model
        checks = [
            (all(h >= 1 for h in d.hidden), "dqn.hidden: every layer needs >= 1 unit"),
            (d.lr > 0, "dqn.lr: must be > 0"), (0 <= d.gamma <= 1, "dqn.gamma: must be in [0, 1]"),
            (d.batch_size >= 1, "dqn.batch_size: must be >= 1"), (d.buffer_size >= 1, "dqn.buffer_size: must be >= 1"),
            (d.target_sync >= 1, "dqn.target_sync: must be >= 1"),
            (0 <= d.eps_final <= d.eps_start <= 1, "dqn: needs 0 <= eps_final <= eps_start <= 1"),
            (d.kappa >= 0, "dqn.kappa: must be >= 0"), (d.updates_per_step >= 0, "dqn.updates_per_step: must be >= 0"),
            (m.sim_episodes >= 0, "model.sim_episodes: must be >= 0"), (m.sim_parallel >= 1, "model.sim_parallel: must be >= 1"),
            (m.sim_schedule in ("adaptive", "fixed"), "model.sim_schedule: must be adaptive or fixed"),
            (0 <= m.sim_min_episodes <= m.sim_max_episodes, "model: needs 0 <= sim_min_episodes <= sim_max_episodes"),
            (0 <= m.sim_tolerance < 1, "model.sim_tolerance: must be in [0, 1)"),
            (m.exploration in ("thompson", "none"), "model.exploration: must be thompson or none"),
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

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        dqn = DQNConfig(**{k: tuple(v) if k == "hidden" else v for k, v in d.pop("dqn", {}).items()})
        model = ModelAidedConfig(**d.pop("model", {}))
        d["learning"] = dict(d.get("learning", {}))
        names = {f.name for f in fields(cls)}
        return cls(dqn=dqn, model=model, **{k: v for k, v in d.items() if k in names})


def _check_section(cls, values: dict, where: str) -> dict:
    """Keys must be fields of ``cls``; values must have the type of the field's default."""
    from ..errors import SkyharvestError

    if not isinstance(values, dict):
        raise SkyharvestError(f"{where}: must be a table")
    known = {f.name: f for f in fields(cls)}
    out = {}
    for k, v in values.items():
        if k not in known:
            raise SkyharvestError(f"{where}.{k}: unknown key (known: {', '.join(known)})")
        f = known[k]
        default = f.default if f.default is not MISSING else f.default_factory()
        ok = (isinstance(v, bool) == isinstance(default, bool)) and (
            isinstance(v, type(default)) or (isinstance(default, float) and isinstance(v, int))
            or (isinstance(default, tuple) and isinstance(v, list) and all(isinstance(x, int) for x in v))
            or (isinstance(default, dict) and isinstance(v, dict)) or (default is None and isinstance(v, (int, float))))
        if not ok:
            raise SkyharvestError(f"{where}.{k}: must be {type(default).__name__} (got {v!r})")
        out[k] = tuple(v) if isinstance(default, tuple) else (float(v) if isinstance(default, float) else v)
    return out


def train_config_from_mapping(data: dict, where: str = "config") -> TrainConfig:
    from ..errors import SkyharvestError

    data = dict(data)
    dqn = DQNConfig(**_check_section(DQNConfig, data.pop("dqn", {}), f"{where}: dqn"))
    model = ModelAidedConfig(**_check_section(ModelAidedConfig, data.pop("model", {}), f"{where}: model"))
    learning = data.pop("learning", {})
    if not isinstance(learning, dict):
        raise SkyharvestError(f"{where}: learning: must be a table")
    top = _check_section(TrainConfig, data, where) if data else {}
    try:
        cfg = TrainConfig(dqn=dqn, model=model, learning=dict(learning), **top)
        cfg.validate()
    except (TypeError, ValueError) as exc:
        raise SkyharvestError(f"{where}: {exc}") from None
    return cfg


def load_train_config(path) -> TrainConfig:
    """A TOML file of training settings (sections dqn, model, learning), or the defaults for None."""
    import tomllib
    from pathlib import Path

    from ..errors import SkyharvestError

    if path is None:
        return TrainConfig()
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SkyharvestError(f"--config {path}: not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SkyharvestError(f"--config {path}: not readable TOML ({' '.join(str(exc).split())})") from None
    return train_config_from_mapping(data, where=f"config {path}")


def config_to_toml(cfg: TrainConfig) -> str:
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, (tuple, list)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = ["# skyharvest training settings (every key optional; defaults shown)"]
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if f.name in ("dqn", "model", "learning"):
            continue
        lines.append(f"# {f.name} = <scenario's [safety] penalty>" if v is None else f"{f.name} = {val(v)}")
    for section in ("dqn", "model"):
        lines.append(f"\n[{section}]")
        sub = getattr(cfg, section)
        lines += [f"{f.name} = {val(getattr(sub, f.name))}" for f in fields(sub)]
    from ..learn.learner import learning_keys

    lines.append("\n[learning]  # channel network (learn/channel_net.py), localization and PSO (learn/localize.py)")
    for k, (section, default, _) in learning_keys().items():
        if k in cfg.learning:
            lines.append(f"{k} = {val(cfg.learning[k])}")
        else:
            lines.append(f"# {k} = {'<none>' if default is None else val(default)}  ({section})")
    return "\n".join(lines) + "\n"
