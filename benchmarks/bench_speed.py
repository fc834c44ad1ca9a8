"""The speed targets, each command alone in a fresh process, repeated (medians of 3 by default).

    .venv/bin/python benchmarks/bench_speed.py [--repeats 3] [--only NAME ...] [--out FILE]

Each case is a CLI command (``skyharvest train ... --json`` or ``oracle --json``) run by
``harness.run_fresh``: wall time of the whole process (interpreter start and imports included), its peak
RSS and CPU time, and for training runs the in-process seconds that ``train`` reports (``seconds`` of the
result: the runs' own work, without interpreter start and imports). The spread is (max - min) / median of
the wall times. Results in ``benchmarks/results/speed.json`` (``--out``; atomic, one file per invocation,
rewritten after every case so a killed run keeps what it measured).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import harness

HERE = Path(__file__).resolve().parent
CLI = str(Path(sys.executable).with_name("skyharvest"))
LARGE = str(HERE / "scenarios" / "peer-large.toml")

# The oracle's own work, in process: the scenario read, the true world built, the DP solved (imports apart).
ORACLE = """
import json, sys, time
from skyharvest.planner import optimal_plan
from skyharvest.scenario import load_scenario
t = time.perf_counter()
plan = optimal_plan(load_scenario(sys.argv[1]).world())
print(json.dumps({"seconds": time.perf_counter() - t, "optimal_expected_data": plan.expected_data}))
"""

# name -> (command after `skyharvest` (or a python program), target wall seconds or None, what the target is)
CASES = {
    "paper-model-aided-20": (["train", "paper", "--method", "model-aided", "--real-episodes", "20"], 10.0,
                             "paper: 20-real-episode model-aided DQN run"),
    "paper-planning-20": (["train", "paper", "--method", "model-aided-dp", "--real-episodes", "20"], 5.0,
                          "paper: 20-real-episode model-aided planning run"),
    "fine-oracle": (["python", ORACLE, "paper-fine"], 0.5, "paper-fine: oracle (world + DP, in process)"),
    "fine-oracle-cli": (["oracle", "paper-fine"], 0.5, "paper-fine: `skyharvest oracle` (whole process)"),
    "fine-planning-10": (["train", "paper-fine", "--method", "model-aided-dp", "--real-episodes", "10"], 15.0,
                         "paper-fine: model-aided planning, 10 real episodes"),
    "fine-model-aided-10": (["train", "paper-fine", "--method", "model-aided", "--real-episodes", "10"], 40.0,
                            "paper-fine: model-aided DQN, 10 real episodes"),
    "large-planning-10": (["train", LARGE, "--method", "model-aided-dp", "--real-episodes", "10"], 60.0,
                          "3,111-cell lattice: model-aided planning, 10 real episodes"),
}


def steal_s() -> float | None:
    """CPU time the hypervisor gave to other guests (``steal`` of /proc/stat, all CPUs), in seconds: on a
    shared host the same command's wall time moves with it."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


CALIBRATION = """
import time, numpy as np
t = time.perf_counter()
a = np.random.default_rng(0).random((120, 120))
for _ in range(400):
    a = np.tanh(a @ a.T / 120.0)
x = 0
for i in range(2_000_000):
    x += i % 7
print(time.perf_counter() - t)
"""


def calibration_s() -> float:
    """Seconds of a fixed single-threaded workload (numpy and pure Python) in a fresh process, just before a
    timed run: the machine's speed at that moment, so that a run's spread can be told from the host's."""
    return float(harness.run_python(CALIBRATION, check=True).stdout.strip())


def run_case(name: str, repeats: int, seed: int, calibrate: bool = False) -> dict:
    args, target, what = CASES[name]
    extra = {"train": ["--seed", str(seed), "--quiet", "--json"], "oracle": ["--json"]}.get(args[0], [])
    cmd = [sys.executable, "-c", *args[1:]] if args[0] == "python" else [CLI, *args, *extra]
    runs = []
    for r in range(repeats):
        cal = calibration_s() if calibrate else None
        s0 = steal_s()
        run = harness.run_fresh(cmd, timeout=3600)
        s1 = steal_s()
        if run.returncode != 0:
            raise SystemExit(f"{name}: exit {run.returncode}: {run.stderr.strip()[-300:]}")
        out = run.json()
        rec = run.record()
        rec["in_process_s"] = out.get("seconds")
        rec["steal_s"] = None if s0 is None or s1 is None else s1 - s0
        rec["calibration_s"] = cal
        if args[0] == "train":
            rec["real_episodes_to_95"] = out.get("real_episodes_to_95")
            rec["final_score"] = out["curve"][-1]["score"]
        runs.append(rec)
        print(f"  {name} #{r + 1}: wall {run.wall_s:.1f} s, in-process {rec['in_process_s'] or 0:.1f} s, "
              f"peak {run.peak_rss_mb:.0f} MB, steal {rec['steal_s'] or 0:.1f} s", flush=True)
    walls = [r["wall_s"] for r in runs]
    inner = [r["in_process_s"] for r in runs if r["in_process_s"] is not None]
    med = statistics.median(walls)
    shown = ["python", "-c", "<ORACLE>", *args[2:]] if args[0] == "python" else ["skyharvest", *args, *extra]
    return {"what": what, "command": shown, "target_s": target, "runs": runs,
            "median_wall_s": med, "median_in_process_s": statistics.median(inner) if inner else None,
            "spread": (max(walls) - min(walls)) / med, "peak_rss_mb": max(r["peak_rss_mb"] or 0 for r in runs),
            "met": (statistics.median(inner) if args[0] == "python" else med) <= target if target else None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--only", nargs="+", choices=sorted(CASES), help="these cases only")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--calibrate", action="store_true", help="time a fixed workload before every run")
    p.add_argument("--out", default=str(harness.RESULTS / "speed.json"))
    args = p.parse_args(argv)
    result = {**harness.header("speed", argv), "cases": {}}
    for name in args.only or CASES:
        print(name, flush=True)
        result["cases"][name] = run_case(name, args.repeats, args.seed, args.calibrate)
        harness.write_json(args.out, result, overwrite=True)
    for name, c in result["cases"].items():
        inner = c["median_in_process_s"]
        print(f"{c['what']}: median {c['median_wall_s']:.1f} s wall"
              + (f" ({inner:.1f} s in process)" if inner is not None else "")
              + f", spread {100 * c['spread']:.0f} %, peak {c['peak_rss_mb']:.0f} MB; target {c['target_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
