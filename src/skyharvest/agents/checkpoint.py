"""Run checkpoints: everything a run needs to continue exactly where it stopped, written atomically.

A checkpoint holds data only: torch tensors, numpy arrays (stored as tensors, tagged so they come back
as arrays of the same dtype), and plain str / int / float / bool / None in dicts, lists and tuples; RNG
states are numpy's ``bit_generator.state`` dicts (plain ints, however big) and torch's byte tensor. It is
read with ``torch.load(weights_only=True)``, whose unpickler builds only those types, so a file that is
not what we wrote is refused in one line and nothing in it ever runs (a run directory may sit on a
shared filesystem that others can write). One file keeps the write atomic; torch's format keeps tensors
and optimiser state exact without a second serialiser.
"""

from __future__ import annotations

import json
import pickletools
import zipfile
from pathlib import Path

import numpy as np
import torch

from .._io import atomic_write, check_regular_file
from ..errors import SkyharvestError

CHECKPOINT = "checkpoint.pt"
RESULT = "result.json"  # a finished run's result, beside its checkpoint
CHECKPOINT_FORMAT = "skyharvest-run-checkpoint"
CHECKPOINT_VERSION = 2  # 1: pickled numpy objects, read with weights_only=False (refused)
_ARRAY = "__ndarray__"


def save_checkpoint(path: Path, runner, ctx, result, e: int, total: int) -> None:
    state = {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "method": result.method, "seed": result.seed,
        "scenario": scenario_key(ctx.scenario), "config": result.config, "real_episodes": total,
        "done": e, "curve": result.curve, "localization_error_m": result.localization_error_m,
        "estimated_positions": result.estimated_positions,
        "elapsed": result.seconds, "runner": runner.state_dict(),
        "env_rng": ctx.real_env.np_random.bit_generator.state, "torch_rng": torch.get_rng_state(),
    }
    data = to_data(state)
    atomic_write(path, lambda p: torch.save(data, p), overwrite=True)


def check_out_dir(out: Path, resume: bool) -> None:
    """A run directory to write into: refused if it holds a finished run, or a checkpoint not resumed."""
    if (out / RESULT).exists() and not resume:
        raise SkyharvestError(f"`out` {out}: holds a finished run ({RESULT}); choose another `out`")
    if (out / CHECKPOINT).exists() and not resume:
        raise SkyharvestError(f"`out` {out}: holds a checkpoint; pass `resume=True` to continue it")
    if out.exists() and not out.is_dir():
        raise SkyharvestError(f"`out` {out}: is not a directory")
    out.mkdir(parents=True, exist_ok=True)


def read_checkpoint(path) -> dict:
    """The checkpoint's state, numpy arrays restored; one ``SkyharvestError`` line for anything else."""
    from .checkpoint_check import check_data

    if not Path(path).exists():
        raise SkyharvestError(f"{path}: no checkpoint")
    check_regular_file(path, "checkpoint")  # a FIFO would block torch.load for ever
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torn, foreign or old: refuse, keep the file for inspection
        old = _pickled_version(path)
        why = (f"version {old}, from an older skyharvest that pickled objects" if old is not None
               else f"not a data-only checkpoint ({type(exc).__name__})")
        raise SkyharvestError(f"{path}: refused, {why}; nothing in it was run. Remove it, or use another `out`, "
                              "to start the run again") from None
    if not isinstance(raw, dict) or raw.get("format") != CHECKPOINT_FORMAT:
        raise SkyharvestError(f"{path}: not a skyharvest run checkpoint")
    if raw.get("version") != CHECKPOINT_VERSION:
        raise SkyharvestError(f"{path}: checkpoint version {str(raw.get('version'))[:20]} "
                              f"(this skyharvest reads version {CHECKPOINT_VERSION}); use another `out`")
    check_data(raw, path)
    return from_data(raw)


def load_checkpoint(path, runner, ctx, result, method, seed, total, cfg):
    from .checkpoint_check import check_state

    state = read_checkpoint(path)
    want = {"method": method, "seed": seed, "scenario": scenario_key(ctx.scenario), "config": cfg.to_dict()}
    for k, v in want.items():
        if json.dumps(state.get(k), sort_keys=True, default=str) != json.dumps(v, sort_keys=True, default=str):
            raise SkyharvestError(f"{path}: checkpoint was made with another {k}; use another `out`")
    check_state(state, path, runner, ctx, total)  # the whole state, before any of it is restored
    done = state["done"]
    try:  # checked above; a failure here is a bug, still reported in one line
        runner.load_state_dict(state["runner"])
        ctx.real_env.np_random.bit_generator.state = state["env_rng"]
        torch.set_rng_state(state["torch_rng"])
        result.curve = list(state["curve"])
        result.localization_error_m = state["localization_error_m"]
        result.estimated_positions = state["estimated_positions"]
        elapsed = float(state["elapsed"])
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError, OverflowError) as exc:
        raise SkyharvestError(f"{path}: corrupt checkpoint ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())[:120]})") from None
    return done, elapsed


def scenario_key(scenario) -> str:
    from ..learn.log import scenario_fingerprint

    return scenario_fingerprint(scenario)


# ---- data only -----------------------------------------------------------------------------------------
def to_data(obj):
    """``obj`` with numpy arrays as tagged tensors and numpy scalars as Python numbers; refuses other types."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "bif":
            raise TypeError(f"cannot checkpoint a numpy array of dtype {obj.dtype}")
        return {_ARRAY: torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return type(obj)((k, to_data(v)) for k, v in obj.items())  # dict or OrderedDict (module state)
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_data(v) for v in obj)
    if obj is None or isinstance(obj, (str, bool, int, float, torch.Tensor)):
        return obj
    raise TypeError(f"cannot checkpoint an object of type {type(obj).__name__}")


def from_data(obj):
    if isinstance(obj, dict):
        if set(obj) == {_ARRAY} and isinstance(obj[_ARRAY], torch.Tensor):
            return obj[_ARRAY].numpy().copy()
        return type(obj)((k, from_data(v)) for k, v in obj.items())
    if isinstance(obj, (list, tuple)):
        return type(obj)(from_data(v) for v in obj)
    return obj


def _pickled_version(path) -> int | None:
    """The ``version`` of an old checkpoint, read from its pickle's opcodes without unpickling anything."""
    try:
        with zipfile.ZipFile(path) as z:
            name = next(n for n in z.namelist() if n.endswith("/data.pkl"))
            ops = [(op.name, arg) for op, arg, _ in pickletools.genops(z.read(name))
                   if op.name not in ("BINPUT", "LONG_BINPUT", "PUT", "MEMOIZE")]
    except Exception:  # noqa: BLE001 - not a torch archive, or a broken one: no version to report
        return None
    for (_, a), (op, b) in zip(ops, ops[1:]):
        if a == "version" and op in ("BININT1", "BININT2", "BININT") and not isinstance(b, bool):
            return int(b)
    return None
