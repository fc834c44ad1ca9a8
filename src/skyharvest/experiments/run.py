"""One run of a sweep: what to run (``RunSpec``) and running it in a worker (``run_one``), of one UAV or of a
fleet (``agents.train`` routes a fleet method to ``fleet_train``; its summary adds ``uavs``).

The bottom of the experiments layer: the sweep and every backend import this module, and it imports none of
them. ``run_one`` is a plain top-level function, so a process pool can pickle it and Ray can make it a task.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from .._io import atomic_write_json
from ..errors import SkyharvestError
from .records import check_run_summary, figure_inputs, run_id_of


@dataclass(frozen=True)
class RunSpec:
    scenario: str  # as given on the command line (a path or a builtin name)
    method: str
    seed: int
    real_episodes: int

    @property
    def run_id(self) -> str:
        """A safe file name (``records.run_id_of``): a scenario given as any path yields a name inside the sweep."""
        return run_id_of(self.scenario, self.method, self.seed)


def run_one(spec: RunSpec, out_dir: str, config: dict, tensorboard: bool = False) -> dict:
    """One run in a worker: single-threaded torch and numba, result written atomically. Never raises."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    runs = Path(out_dir) / "runs"
    err_path = runs / f"{spec.run_id}.error.json"
    try:
        import numba
        import torch

        from ..settings import TrainConfig
        from ..agents.train import train
        from ..scenario import load_scenario

        torch.set_num_threads(1)
        numba.set_num_threads(1)
        scenario = load_scenario(spec.scenario)
        cfg = TrainConfig.from_dict(config)
        work = Path(out_dir) / "work" / spec.run_id
        for d in (work.parent, work):
            if d.is_symlink():
                raise SkyharvestError(f"{d}: is a symbolic link (a run writes only inside its sweep folder)")
        result = train(scenario, spec.method, spec.seed, spec.real_episodes, cfg, out=work, resume=True,
                       tensorboard=tensorboard)
        res = result.to_json()
        # a fleet run (docs/model.md section 15) also says how many UAVs each joint flight's action lists are for
        uavs = {"uavs": len(scenario.uavs)} if res.get("fleet") else {}
        summary = {"status": "ok", "run_id": spec.run_id, "scenario_arg": spec.scenario, **res, **uavs,
                   "figure": figure_inputs(scenario, result.curve[-1]["actions"])}
        summary = check_run_summary(json.loads(json.dumps(summary)), runs / f"{spec.run_id}.json")  # as read back
        atomic_write_json(runs / f"{spec.run_id}.json", summary, overwrite=True)
        if err_path.is_file() or err_path.is_symlink():
            err_path.unlink()
        return {"run_id": spec.run_id, "status": "ok", "seconds": time.perf_counter() - t0}
    except BaseException as exc:  # noqa: BLE001 - a failing run is recorded, never fatal to the sweep
        record = {"status": "error", "run_id": spec.run_id, "scenario_arg": spec.scenario, "method": spec.method,
                  "seed": spec.seed, "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
        try:
            atomic_write_json(err_path, record, overwrite=True)
        except (OSError, SkyharvestError) as werr:  # e.g. a directory planted at the record's path
            record["error"] += f" (and the error record could not be written: {werr})"
        if isinstance(exc, KeyboardInterrupt):
            raise
        return {"run_id": spec.run_id, "status": "error", "error": record["error"],
                "seconds": time.perf_counter() - t0}
