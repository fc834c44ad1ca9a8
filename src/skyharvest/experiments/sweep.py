"""Sweeps: many training runs, each written atomically as it finishes, resumable after any crash.

Layout of a sweep directory::

    manifest.json            the sweep's settings; a re-run must match them
    runs/<run id>.json       one finished run: the train result plus {"status": "ok", "run_id", ...}
    runs/<run id>.error.json one failed run: its error and traceback (redone on the next invocation)
    work/<run id>/           checkpoints of runs in flight (a killed run resumes from its last episode)

Re-running the same command skips finished runs and redoes only missing or failed ones; a SIGKILL loses
at most the episodes in flight since their last checkpoint.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from .._io import atomic_write_json, read_json_object
from ..errors import SkyharvestError

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1


@dataclass(frozen=True)
class RunSpec:
    scenario: str  # as given on the command line (a path or a builtin name)
    method: str
    seed: int
    real_episodes: int

    @property
    def run_id(self) -> str:
        stem = Path(self.scenario).stem if self.scenario.endswith(".toml") else self.scenario
        return f"{stem}__{self.method}__seed{self.seed}"


def parse_real_episodes(text: str, methods: list[str]) -> dict[str, int]:
    """'20' for every method, or 'model-aided=20,dqn=400' per method (the others need a default)."""
    out: dict[str, int] = {}
    default = None
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        name, eq, value = part.partition("=")
        try:
            n = int(value if eq else name)
        except ValueError:
            raise SkyharvestError(f"--real-episodes: {part!r} is not a whole number or METHOD=N") from None
        if n < 1:
            raise SkyharvestError(f"--real-episodes: must be >= 1 (got {n})")
        if eq:
            out[name.strip()] = n
        else:
            default = n
    unknown = set(out) - set(methods)
    if unknown:
        raise SkyharvestError(f"--real-episodes: {sorted(unknown)[0]!r} is not one of the sweep's methods")
    for m in methods:
        if m not in out:
            if default is None:
                raise SkyharvestError(f"--real-episodes: no value for method {m!r}")
            out[m] = default
    return out


def plan_runs(scenarios: list[str], methods: list[str], seeds: list[int], episodes: dict[str, int]) -> list[RunSpec]:
    runs = [RunSpec(s, m, seed, episodes[m]) for s in scenarios for m in methods for seed in seeds]
    seen: dict[str, RunSpec] = {}
    for r in runs:
        if r.run_id in seen:
            other = seen[r.run_id]
            why = ("two scenarios share a file name; give them distinct names" if other.scenario != r.scenario
                   else "a method or a seed is given twice")
            raise SkyharvestError(f"run {r.run_id} appears twice: {why}")
        seen[r.run_id] = r
    return runs


def run_one(spec: RunSpec, out_dir: str, config: dict, tensorboard: bool = False) -> dict:
    """One run in a worker: single-threaded torch and numba, result written atomically. Never raises."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    runs = Path(out_dir) / "runs"
    err_path = runs / f"{spec.run_id}.error.json"
    try:
        import numba
        import torch

        from ..agents.config import TrainConfig
        from ..agents.train import train
        from ..scenario import load_scenario

        torch.set_num_threads(1)
        numba.set_num_threads(1)
        scenario = load_scenario(spec.scenario)
        cfg = TrainConfig.from_dict(config)
        work = Path(out_dir) / "work" / spec.run_id
        result = train(scenario, spec.method, spec.seed, spec.real_episodes, cfg, out=work, resume=True,
                       tensorboard=tensorboard)
        summary = {"status": "ok", "run_id": spec.run_id, "scenario_arg": spec.scenario, **result.to_json()}
        atomic_write_json(runs / f"{spec.run_id}.json", summary, overwrite=True)
        if err_path.exists():
            err_path.unlink()
        return {"run_id": spec.run_id, "status": "ok", "seconds": time.perf_counter() - t0}
    except BaseException as exc:  # noqa: BLE001 - a failing run is recorded, never fatal to the sweep
        record = {"status": "error", "run_id": spec.run_id, "scenario_arg": spec.scenario, "method": spec.method,
                  "seed": spec.seed, "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
        atomic_write_json(err_path, record, overwrite=True)
        if isinstance(exc, KeyboardInterrupt):
            raise
        return {"run_id": spec.run_id, "status": "error", "error": record["error"],
                "seconds": time.perf_counter() - t0}


def write_or_check_manifest(out: Path, settings: dict) -> None:
    path = out / MANIFEST
    if path.exists():
        old = read_json_object(path, "manifest")
        if not isinstance(old.get("settings"), dict):
            raise SkyharvestError(f"{path}: not a sweep manifest (no settings); use another --out")
        if old.get("settings") != settings:
            keys = sorted(k for k in set(old.get("settings", {})) | set(settings)
                          if old.get("settings", {}).get(k) != settings.get(k))
            raise SkyharvestError(f"{out}: holds a sweep with other settings ({', '.join(keys)}); "
                                  "use another --out")
        return
    atomic_write_json(path, {"version": MANIFEST_VERSION, "settings": settings,
                             "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")})


def pending(out: Path, runs: list[RunSpec]) -> list[RunSpec]:
    """Runs without a finished summary; a summary that is not one of ours is refused, never overwritten."""
    todo = []
    for r in runs:
        path = out / "runs" / f"{r.run_id}.json"
        if not path.exists():
            todo.append(r)
            continue
        d = read_json_object(path, "run summary")
        if d.get("status") != "ok" or d.get("run_id") != r.run_id:
            raise SkyharvestError(f"{path}: not a finished run of this sweep; remove it to redo the run")
    return todo


def sweep(scenarios: list[str], methods: list[str], seeds: int | list[int], real_episodes: str | int,
          out: str | Path, backend: str = "local", jobs: int = 1, ray_address: str | None = None,
          config: dict | None = None, progress: bool = True, tensorboard: bool = False) -> dict:
    """Run every (scenario, method, seed) not yet finished in ``out``; returns counts by status."""
    if jobs < 1:
        raise SkyharvestError(f"--jobs must be >= 1 (got {jobs})")
    if backend not in ("local", "ray"):
        raise SkyharvestError(f"--backend must be local or ray (got {backend!r})")
    todo, cfg, counts = prepare_sweep(scenarios, methods, seeds, real_episodes, out, config)
    if not todo:
        return counts
    out = Path(out)
    if backend == "local":
        results = _run_local(todo, out, cfg, jobs, progress, tensorboard)
    else:
        from .ray_backend import run_ray

        results = run_ray(todo, out, cfg, jobs, ray_address, progress, tensorboard)
    for r in results:
        counts[r["status"]] += 1
    return counts


def prepare_sweep(scenarios: list[str], methods: list[str], seeds: int | list[int], real_episodes: str | int,
                  out: str | Path, config: dict | None = None) -> tuple[list[RunSpec], dict, dict]:
    """Validate a sweep, write (or check) its manifest; returns the runs still to do (each for ``run_one``),
    the full training settings and the counts so far. For callers that schedule the runs themselves."""
    from ..agents.config import TrainConfig
    from ..agents.train import METHODS
    from ..scenario import load_scenario

    for m in methods:
        if m not in METHODS:
            raise SkyharvestError(f"--methods: unknown method {m!r} (choose from {', '.join(METHODS)})")
    if not scenarios:
        raise SkyharvestError("give at least one scenario")
    seeds = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    if not seeds:
        raise SkyharvestError("--seeds must be >= 1")
    for s in scenarios:
        load_scenario(s)  # validate every scenario before any run starts
    episodes = parse_real_episodes(str(real_episodes), methods)
    cfg = TrainConfig.from_dict(config or {}).to_dict()
    runs = plan_runs(scenarios, methods, seeds, episodes)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SkyharvestError(f"--out {out}: is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs").mkdir(exist_ok=True)
    settings = {"scenarios": scenarios, "methods": methods, "seeds": seeds, "real_episodes": episodes,
                "config": json.loads(json.dumps(cfg))}
    write_or_check_manifest(out, settings)
    todo = pending(out, runs)
    return todo, cfg, {"total": len(runs), "skipped": len(runs) - len(todo), "ok": 0, "error": 0}


def _run_local(todo: list[RunSpec], out: Path, cfg: dict, jobs: int, progress: bool, tensorboard: bool = False):
    from joblib import Parallel, delayed
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc="sweep", unit="run", disable=not progress)
    results = []
    if jobs == 1:
        gen = (run_one(r, str(out), cfg, tensorboard) for r in todo)
    else:
        gen = Parallel(n_jobs=jobs, backend="loky", return_as="generator_unordered")(
            delayed(run_one)(r, str(out), cfg, tensorboard) for r in todo)
    for res in gen:
        results.append(res)
        bar.set_postfix_str(f"{res['run_id']}: {res['status']}")
        bar.update(1)
    bar.close()
    return results
