"""The runs as Ray tasks, on an existing cluster (``ray.init(address=...)``) or a local one.

Ray is an optional extra (``pip install .[ray]``). Every worker must see the sweep directory at the same
path (a shared filesystem on a cluster), since each run writes its own result file there.

A peer of ``backends.LocalBackend`` (same ``label`` / ``map`` call); it imports only ``run``, never the sweep.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path

from ..errors import SkyharvestError
from .run import RunSpec, run_one


class RayBackend:
    """``jobs`` CPUs of a local Ray started for the sweep (and shut down after it), or the cluster at
    ``address``; a Ray already initialised in this process is used as it is, and left running."""

    label = "sweep (ray)"

    def __init__(self, jobs: int = 1, address: str | None = None):
        try:
            import ray  # noqa: F401 - refused here, before any run starts
        except ImportError:
            raise SkyharvestError("backend 'ray' needs ray: pip install 'skyharvest[ray]'") from None
        if jobs < 1:
            raise SkyharvestError(f"`jobs` must be >= 1 (got {jobs})")
        self.jobs, self.address = jobs, address

    def map(self, specs: Iterable[RunSpec], out_dir: str, config: dict,
            tensorboard: bool = False) -> Iterator[dict]:
        import ray

        started_here = not ray.is_initialized()
        if started_here:
            kwargs = {"address": self.address} if self.address else {"num_cpus": self.jobs,
                                                                      "include_dashboard": False}
            try:
                ray.init(log_to_driver=False, **kwargs)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = f"`ray_address` {self.address}" if self.address else "local Ray"
                raise SkyharvestError(f"{where}: cannot connect to Ray ({exc})") from None
        try:
            task = ray.remote(num_cpus=1)(_run_from)
            cwd = os.getcwd()  # a worker of an external cluster starts elsewhere: relative scenario paths
            pending = [task.remote(cwd, spec, str(Path(out_dir).resolve()), config, tensorboard) for spec in specs]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            if started_here:
                ray.shutdown()


def _run_from(cwd: str, spec: RunSpec, out_dir: str, config: dict, tensorboard: bool) -> dict:
    """``run_one`` from the driver's working directory (the same path on every node, as the sweep folder):
    a scenario given as a relative path resolves as it does locally (and is recorded unchanged)."""
    os.chdir(cwd)
    return run_one(spec, out_dir, config, tensorboard)
