"""The same runs as Ray tasks, on an existing cluster (``ray.init(address=...)``) or a local one.

Ray is an optional extra (``pip install .[ray]``). Every worker must see the sweep directory at the same
path (a shared filesystem on a cluster), since each run writes its own result file there.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import SkyharvestError
from .sweep import RunSpec, run_one


def run_ray(todo: list[RunSpec], out: Path, cfg: dict, jobs: int, address: str | None, progress: bool,
            tensorboard: bool = False):
    try:
        import ray
    except ImportError:
        raise SkyharvestError("--backend ray needs ray: pip install 'skyharvest[ray]'") from None
    from tqdm import tqdm

    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"address": address} if address else {"num_cpus": jobs, "include_dashboard": False}
        try:
            ray.init(log_to_driver=False, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise SkyharvestError(f"--ray-address {address}: cannot connect to Ray ({exc})") from None
    task = ray.remote(num_cpus=1)(run_one)
    pending = [task.remote(r, str(Path(out).resolve()), cfg, tensorboard) for r in todo]
    results = []
    bar = tqdm(total=len(pending), desc="sweep (ray)", unit="run", disable=not progress)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            res = ray.get(done[0])
            results.append(res)
            bar.set_postfix_str(f"{res['run_id']}: {res['status']}")
            bar.update(1)
    finally:
        bar.close()
        if started_here:
            ray.shutdown()
    return results
