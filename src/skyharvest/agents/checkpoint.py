"""Run checkpoints: everything a run needs to continue exactly where it stopped, written atomically."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from .._io import atomic_write
from ..errors import SkyharvestError

CHECKPOINT = "checkpoint.pt"
CHECKPOINT_VERSION = 1


def save_checkpoint(path: Path, runner, ctx, result, e: int, total: int) -> None:
    state = {
        "version": CHECKPOINT_VERSION, "method": result.method, "seed": result.seed,
        "scenario": scenario_key(ctx.scenario), "config": result.config, "real_episodes": total,
        "done": e, "curve": result.curve, "localization_error_m": result.localization_error_m,
        "estimated_positions": result.estimated_positions,
        "elapsed": result.seconds, "runner": runner.state_dict(),
        "env_rng": ctx.real_env.np_random.bit_generator.state, "torch_rng": torch.get_rng_state(),
    }
    atomic_write(path, lambda p: torch.save(state, p), overwrite=True)


def load_checkpoint(path, runner, ctx, result, method, seed, total, cfg):
    try:
        state = torch.load(path, weights_only=False)
    except Exception as exc:  # a torn or foreign file: say so, keep it for inspection
        raise SkyharvestError(f"{path}: not a readable checkpoint ({type(exc).__name__})") from None
    want = {"method": method, "seed": seed, "scenario": scenario_key(ctx.scenario), "config": cfg.to_dict()}
    for k, v in want.items():
        if json.dumps(state.get(k), sort_keys=True, default=str) != json.dumps(v, sort_keys=True, default=str):
            raise SkyharvestError(f"{path}: checkpoint was made with another {k}; use another --out")
    if state["done"] > total:
        raise SkyharvestError(f"{path}: checkpoint already has {state['done']} real episodes (> {total})")
    runner.load_state_dict(state["runner"])
    ctx.real_env.np_random.bit_generator.state = state["env_rng"]
    torch.set_rng_state(state["torch_rng"])
    result.curve = list(state["curve"])
    result.localization_error_m = state["localization_error_m"]
    result.estimated_positions = state["estimated_positions"]
    return int(state["done"]), float(state["elapsed"])


def scenario_key(scenario) -> str:
    from ..learn.log import scenario_fingerprint

    return scenario_fingerprint(scenario)
