"""Local sweep speed-up: the same sweep with 1 and with 2 joblib workers (issue 5 target: >= 1.7x).

    .venv/bin/python benchmarks/sweep_speedup.py [--seeds 6] [--episodes 150] [--method dqn]

Both sweeps run the same (paper, method, seed) runs from scratch into fresh temporary directories, with
nothing else of this benchmark running. Worker start-up (process spawn, imports, numba cache load) is
part of the wall time, as a user sees it. Writes ``benchmarks/results/sweep_speedup.json`` atomically.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)


def timed_sweep(jobs: int, seeds: int, episodes: int, method: str) -> tuple[float, list]:
    from skyharvest.experiments.report import load_runs
    from skyharvest.experiments.sweep import sweep

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        counts = sweep(["paper"], [method], seeds, episodes, Path(tmp) / "sw", jobs=jobs, progress=False)
        wall = time.perf_counter() - t
        assert counts["ok"] == seeds, counts
        curves = sorted((r["seed"], [c["score"] for c in r["curve"]]) for r in load_runs(Path(tmp) / "sw"))
    return wall, curves


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--episodes", type=int, default=150)
    ap.add_argument("--method", default="dqn")
    ap.add_argument("--out", type=Path, default=harness.RESULTS / "sweep_speedup.json")
    args = ap.parse_args(argv)

    one, c1 = timed_sweep(1, args.seeds, args.episodes, args.method)
    print(f"1 job: {one:.1f} s", flush=True)
    two, c2 = timed_sweep(2, args.seeds, args.episodes, args.method)
    print(f"2 jobs: {two:.1f} s", flush=True)
    speedup = one / two
    same = c1 == c2
    print(f"speed-up {speedup:.2f}x (target >= 1.7x); same curves with 1 and 2 jobs: {same}")
    harness.write_json(args.out, {
        **harness.header("sweep_speedup", argv), "cpus": os.cpu_count(), "method": args.method, "seeds": args.seeds, "real_episodes": args.episodes,
        "wall_1_job_s": one, "wall_2_jobs_s": two, "speedup": speedup, "same_curves": same}, overwrite=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
