"""The one list of training methods: name, label, plot colour, whether it learns a world, constructor.

``train``, the sweep's and the CLI's method checks, and the report (labels, colours, order) read it, so a
method registered here (``register``) is trainable, sweepable and reported without editing them. The
order of registration is the order of the report's tables and legends. A sweep's worker processes see
the methods registered when they import their modules: register a method at import time of its module.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import import_module
from typing import TYPE_CHECKING

from ..errors import SkyharvestError

if TYPE_CHECKING:  # the registry itself imports no method: reading it (the report) stays cheap
    from .context import Method, RunContext


@dataclass(frozen=True)
class MethodSpec:
    name: str
    label: str  # how the report and the CLI's help name it
    color: str | None  # its matplotlib colour in the report's figures (None: the next default one)
    learns_world: bool  # it keeps a measurement log and learns a world (``--measurements`` is for these)
    build: Callable[[RunContext], Method]
    fleet: bool = False  # a method for fleets ([[uavs]], docs/model.md section 15): built on a FleetRunContext


_SPECS: dict[str, MethodSpec] = {}


def register(spec: MethodSpec) -> MethodSpec:
    if spec.name in _SPECS:
        raise ValueError(f"method {spec.name!r} is already registered")
    _SPECS[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    del _SPECS[name]


def names() -> tuple[str, ...]:
    return tuple(_SPECS)


def specs() -> tuple[MethodSpec, ...]:
    return tuple(_SPECS.values())


def spec(name: str) -> MethodSpec:
    try:
        return _SPECS[name]
    except KeyError:
        raise SkyharvestError(f"unknown method {name!r} (choose from {', '.join(_SPECS)})") from None


def make_method(name: str, ctx: RunContext) -> Method:
    return spec(name).build(ctx)


def label(name: str) -> str:
    """The method's label; an unregistered name (a run of a method since removed) is its own label."""
    s = _SPECS.get(name)
    return s.label if s is not None else name


def color(name: str) -> str | None:
    s = _SPECS.get(name)
    return s.color if s is not None else None


def help_text() -> str:
    return "; ".join(f"{s.name}: {s.label}" for s in _SPECS.values())


class _Names(Sequence):
    """The registered names, read when used: ``METHODS`` of the modules that import it."""

    def __getitem__(self, i):
        return names()[i]

    def __len__(self) -> int:
        return len(_SPECS)

    def __contains__(self, name) -> bool:
        return name in _SPECS

    def __repr__(self) -> str:
        return repr(names())


METHODS: Sequence[str] = _Names()


def _lazy(path: str, **kwargs) -> Callable[[RunContext], Method]:
    """A constructor importing its module when first called: the report reads the registry without torch."""
    def build(ctx: RunContext) -> Method:
        module, _, cls = path.partition(":")
        return getattr(import_module(module, __package__), cls)(ctx, **kwargs)
    return build


# The baselines say what they are: "paper's baseline" is the comparison as the paper makes it (its standard
# DQN on the raw state; its map-based DQN after Bayerlein et al. 2020), "strong baseline" is ours.
for _s in (
    MethodSpec("model-aided", "model-aided DQN (Alg. 1)", "tab:red", True, _lazy(".algorithm1:ModelAidedDQN")),
    MethodSpec("model-aided-dp", "model-aided planning (DP on learned world)", "tab:purple", True,
               _lazy(".planning:ModelAidedPlanning")),
    MethodSpec("model-aided-mpc", "model-aided planning, learning and replanning in flight", "tab:pink", True,
               _lazy(".planning:ModelAidedPlanning", in_flight=True)),
    MethodSpec("map-dqn", "map-based DQN, Bayerlein et al. 2020 (perfect knowledge; paper's baseline)",
               "tab:green", False, _lazy(".baselines:MapDQN")),
    MethodSpec("map-dqn-mlp", "map-based DQN, radio-map crops + MLP (ablation)", "tab:olive", False,
               _lazy(".baselines:StandardDQN", map_crops=True)),
    MethodSpec("dqn", "standard DQN, one-hot state (strong baseline)", "tab:blue", False,
               _lazy(".baselines:StandardDQN")),
    MethodSpec("dqn-raw", "standard DQN, raw state (paper's baseline)", "tab:cyan", False,
               _lazy(".baselines:StandardDQN", encoding="raw")),
    # fleets (docs/model.md section 15)
    MethodSpec("fleet-model-aided-dp", "fleet: model-aided planning (best joint plan on the learned world)",
               "tab:purple", True, _lazy(".fleet_train:FleetModelAidedPlanning"), fleet=True),
    MethodSpec("fleet-model-aided-dqn", "fleet: model-aided multi-agent DQN (shared parameters, learned world)",
               "tab:red", True, _lazy(".fleet_train:FleetLearnedDQN"), fleet=True),
    MethodSpec("fleet-iql", "fleet: independent DQN per UAV, real episodes only (the peers' IQL)", "tab:blue",
               False, _lazy(".fleet_dqn:FleetIQL"), fleet=True),
):
    register(_s)
del _s
