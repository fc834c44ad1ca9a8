"""Sweeps: many training runs, each written atomically as it finishes, resumable after any crash.

Layout of a sweep directory::

    manifest.json            the sweep's settings; a re-run must match them
    runs/<run id>.json       one finished run: the train result plus {"status": "ok", "run_id", ...} and
                             the inputs of its Fig. 2 ("figure": city, nodes, flown positions)
    runs/<run id>.error.json one failed run: its error and traceback (redone on the next invocation)
    work/<run id>/           checkpoints of runs in flight (a killed run resumes from its last episode)

A run id is ``<scenario tag>__<method>__seed<n>``, the tag a safe name made from the scenario's file name
(``records.scenario_tag``), so every file of a run stays inside ``out`` whatever path names the scenario.
Everything read back is checked (``records``): a summary of this sweep that fails its checks is kept as
``<run id>.json.damaged`` and the run redone; anything else unexpected is refused in one line, never
overwritten.

Re-running the same command skips finished runs and redoes only missing or failed ones; a SIGKILL loses
at most the episodes in flight since their last checkpoint.

One run is ``run.RunSpec`` / ``run.run_one`` (re-exported here); where the runs execute is a backend
(``backends``: local or Ray), and this module's one progress loop (``run_all``) consumes any of them.
Errors name the parameters (``real_episodes``, ``jobs``, ...), not command-line flags.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from .._io import atomic_write_json, read_json_object
from ..errors import SkyharvestError
from .backends import Backend, check_backend, make_backend
from .records import MANIFEST_VERSION, check_manifest, check_run_summary, load_manifest
from .run import RunSpec, run_one  # noqa: F401 - run_one re-exported: callers import both from here

MANIFEST = "manifest.json"


def parse_real_episodes(text, methods: list[str]) -> dict[str, int]:
    """Real episodes per method: a mapping {method: n}, a number for every method, or the text '20' /
    'model-aided=20,dqn=400' (per method; the others need a default)."""
    out: dict[str, int] = {}
    default = None
    if isinstance(text, dict):
        for name, n in text.items():
            if isinstance(n, bool) or not isinstance(n, int):
                raise SkyharvestError(f"`real_episodes`: {name}: {n!r} is not a whole number")
            if n < 1:
                raise SkyharvestError(f"`real_episodes`: must be >= 1 (got {n})")
            out[str(name)] = n
        text = ""
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        name, eq, value = part.partition("=")
        try:
            n = int(value if eq else name)
        except ValueError:
            raise SkyharvestError(f"`real_episodes`: {part!r} is not a whole number or METHOD=N") from None
        if n < 1:
            raise SkyharvestError(f"`real_episodes`: must be >= 1 (got {n})")
        if eq:
            out[name.strip()] = n
        else:
            default = n
    unknown = set(out) - set(methods)
    if unknown:
        raise SkyharvestError(f"`real_episodes`: {sorted(unknown)[0]!r} is not one of the sweep's methods")
    for m in methods:
        if m not in out:
            if default is None:
                raise SkyharvestError(f"`real_episodes`: no value for method {m!r}")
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


def write_or_check_manifest(out: Path, settings: dict) -> None:
    path = out / MANIFEST
    if path.exists() or path.is_symlink():
        old = load_manifest(path)["settings"]
        if old != settings:
            keys = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
            raise SkyharvestError(f"{out}: holds a sweep with other settings ({', '.join(keys)}); "
                                  "use another `out`")
        return
    manifest = {"version": MANIFEST_VERSION, "settings": settings, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    atomic_write_json(path, check_manifest(manifest, path))  # never a manifest that would be refused on resume


def pending(out: Path, runs: list[RunSpec]) -> list[RunSpec]:
    """Runs without a finished summary. A summary that is not one of ours (unreadable, another status or
    run) is refused, never overwritten; one of ours that fails its checks (``records.check_run_summary``, or
    another number of episodes) is not a finished run: it is kept as ``<id>.json.damaged`` and redone."""
    todo = []
    for r in runs:
        path = out / "runs" / f"{r.run_id}.json"
        if not (path.exists() or path.is_symlink()):
            todo.append(r)
            continue
        d = read_json_object(path, "run summary")
        if d.get("status") != "ok" or d.get("run_id") != r.run_id:
            raise SkyharvestError(f"{path}: not a finished run of this sweep; remove it to redo the run")
        try:
            check_run_summary(d, path)
            for key, want in (("scenario_arg", r.scenario), ("method", r.method), ("seed", r.seed)):
                if d[key] != want:
                    raise SkyharvestError(f"{path}: {key}: not this run's ({want!r})")
            if len(d["curve"]) != r.real_episodes:
                raise SkyharvestError(f"{path}: curve: {len(d['curve'])} episodes, the run has {r.real_episodes}")
        except SkyharvestError:
            try:
                os.replace(path, path.with_name(path.name + ".damaged"))
            except OSError as exc:
                raise SkyharvestError(f"{path}: a damaged run summary that cannot be moved aside "
                                      f"({exc.strerror or type(exc).__name__})") from None
            todo.append(r)
    return todo


def sweep(scenarios: list[str], methods: list[str], seeds: int | list[int], real_episodes: str | int | dict,
          out: str | Path, backend: str | Backend = "local", jobs: int = 1, ray_address: str | None = None,
          config: dict | None = None, progress: bool = True, tensorboard: bool = False) -> dict:
    """Run every (scenario, method, seed) not yet finished in ``out``; returns counts by status.

    ``backend``: "local" or "ray" (with ``jobs`` parallel runs, ``ray_address`` for "ray"), or a backend
    object (``backends.Backend``; then ``jobs`` and ``ray_address`` are its own business)."""
    check_backend(backend, jobs)
    todo, cfg, counts = prepare_sweep(scenarios, methods, seeds, real_episodes, out, config)
    if not todo:
        return counts
    if isinstance(backend, str):
        backend = make_backend(backend, jobs, ray_address)
    for r in run_all(backend, todo, Path(out), cfg, progress, tensorboard):
        counts[r["status"]] += 1
    return counts


def run_all(backend: Backend, todo: list[RunSpec], out: Path, cfg: dict, progress: bool,
            tensorboard: bool = False) -> list[dict]:
    """The sweep's one progress loop: every run of ``todo`` on ``backend``, a bar step as each completes;
    returns the runs' results in completion order."""
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=backend.label, unit="run", disable=not progress)
    results = []
    completed = backend.map(todo, str(out), cfg, tensorboard)
    try:
        for res in completed:
            results.append(res)
            bar.set_postfix_str(f"{res['run_id']}: {res['status']}")
            bar.update(1)
    finally:
        bar.close()
        close = getattr(completed, "close", None)
        if close is not None:
            close()  # a backend's clean-up (pool, Ray) runs even when a run is interrupted
    return results


def prepare_sweep(scenarios: list[str], methods: list[str], seeds: int | list[int], real_episodes: str | int | dict,
                  out: str | Path, config: dict | None = None) -> tuple[list[RunSpec], dict, dict]:
    """Validate a sweep, write (or check) its manifest; returns the runs still to do (each for ``run_one``),
    the full training settings and the counts so far. For callers that schedule the runs themselves."""
    from ..settings import TrainConfig
    from ..agents.train import METHODS
    from ..scenario import load_scenario

    for m in methods:
        if m not in METHODS:
            raise SkyharvestError(f"`methods`: unknown method {m!r} (choose from {', '.join(METHODS)})")
    if not scenarios:
        raise SkyharvestError("give at least one scenario")
    seeds = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    if not seeds:
        raise SkyharvestError("`seeds` must be >= 1")
    if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
        raise SkyharvestError(f"`seeds`: must be whole numbers >= 0 (got {seeds!r:.60})")
    from ..agents import registry

    for s in scenarios:
        sc = load_scenario(s)  # validate every scenario before any run starts
        for m in methods:  # and that every method can run on it (fleet methods on fleets only)
            if registry.spec(m).fleet != sc.is_fleet:
                kind = "a fleet" if sc.is_fleet else "a one-UAV scenario"
                raise SkyharvestError(f"`methods`: {m} cannot run on {s} ({kind}); sweep fleet and one-UAV "
                                      "scenarios separately, each with its own methods")
    episodes = parse_real_episodes(real_episodes, methods)
    cfg = TrainConfig.from_dict(config or {}).to_dict()
    runs = plan_runs(scenarios, methods, seeds, episodes)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SkyharvestError(f"`out` {out}: is not a directory")
    settings = {"scenarios": scenarios, "methods": methods, "seeds": seeds, "real_episodes": episodes,
                "config": json.loads(json.dumps(cfg))}
    check_manifest({"version": MANIFEST_VERSION, "settings": settings}, out / MANIFEST)  # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    for d in (out / "runs", out / "work"):
        if d.is_symlink():
            raise SkyharvestError(f"{d}: is a symbolic link (a sweep writes only inside `out`)")
    (out / "runs").mkdir(exist_ok=True)
    write_or_check_manifest(out, settings)
    todo = pending(out, runs)
    return todo, cfg, {"total": len(runs), "skipped": len(runs) - len(todo), "ok": 0, "error": 0}
