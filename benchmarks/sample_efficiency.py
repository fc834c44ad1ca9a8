"""Real episodes to 95 % of the optimum on the paper scenario, 10 seeds (issue 4 targets).

    .venv/bin/python benchmarks/sample_efficiency.py [--seeds 10] [--jobs 2] [--from DIR] [--no-solo]

1. Solo timing: one 20-real-episode model-aided DQN run (seed 0) alone in this process, one torch
   thread, nothing else of this benchmark running beside it. Target: <= 60 s wall.
2. The sweep: model-aided DQN (20 real episodes), model-aided planning (20) and standard DQN
   (``--dqn-episodes``, default 300) for seeds 0..N-1, through ``skyharvest.experiments.sweep`` into
   ``--out`` (resumable: rerunning skips finished runs). ``--from DIR`` reads an existing sweep or
   ``skyharvest reproduce`` directory instead of running one.
3. Targets: median real episodes to 95 %: model-aided DQN <= 3, model-aided planning = 1; standard DQN
   reported (the paper: >= 10x the model-aided count); model-aided DQN's final score after 20 real
   episodes >= 0.98 (median over seeds; the minimum is printed too).

Scores are docs/model.md section 8 evaluations (the greedy policy's trajectory, expected data in the true world
over the optimum), never samples. Writes ``benchmarks/results/sample_efficiency.json`` atomically and
prints a markdown table. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

RESULTS = harness.RESULTS
METHODS = ("model-aided", "model-aided-dp", "dqn")


def solo_run(seed: int = 0, episodes: int = 20) -> dict:
    import torch

    from skyharvest.agents.train import train
    from skyharvest.scenario import load_scenario

    torch.set_num_threads(1)
    scenario = load_scenario("paper")
    t = time.perf_counter()
    res = train(scenario, "model-aided", seed, episodes).to_json()
    wall = time.perf_counter() - t
    return {"seed": seed, "real_episodes": episodes, "wall_seconds": wall,
            "scores": [c["score"] for c in res["curve"]], "real_episodes_to_95": res["real_episodes_to_95"]}


def summarise(runs: list[dict]) -> dict:
    """The report's per-method summary (``summary_frame``), plus the per-seed counts and the score at 20."""
    from skyharvest.experiments.report import summary_frame

    out = {}
    for row in summary_frame(runs).to_dict("records"):
        m = row["method"]
        rs = [r for r in runs if r["method"] == m]
        at20 = [r["curve"][min(20, len(r["curve"])) - 1]["score"] for r in rs]
        out[m] = {"runs": row["runs"], "real_episodes": row["real_episodes"], "seeds": sorted(r["seed"] for r in rs),
                  "to95": [r["real_episodes_to_95"] for r in rs], "to95_median": row["to95_median"],
                  "reached_95": row["reached_95"], "final_score_median": row["final_score_median"],
                  "final_score_min": row["final_score_min"], "score_at_20_median": float(np.median(at20)),
                  "seconds_median": row["seconds_median"]}
    return out


def tables(s: dict, solo: dict | None) -> str:
    fmt = lambda v: "not reached" if not np.isfinite(v) else f"{v:g}"  # noqa: E731
    lines = ["| method | runs | real episodes | real episodes to 95 % (median) | reached | final score (median / min) |"
             " score after 20 (median) | time/run (s, 2 jobs) |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for m, v in s.items():
        lines.append(f"| {m} | {v['runs']} | {v['real_episodes']} | {fmt(v['to95_median'])} | {v['reached_95']}/{v['runs']}"
                     f" | {v['final_score_median']:.3f} / {v['final_score_min']:.3f} | {v['score_at_20_median']:.3f}"
                     f" | {v['seconds_median']:.1f} |")
    lines += ["", "| target | measured | met |", "|---|---:|:---:|"]
    ma, dp, dq = s.get("model-aided"), s.get("model-aided-dp"), s.get("dqn")
    if ma:
        lines.append(f"| model-aided DQN: median real episodes to 95 % <= 3 | {fmt(ma['to95_median'])} | "
                     f"{'yes' if ma['to95_median'] <= 3 else 'NO'} |")
        lines.append(f"| model-aided DQN: score after 20 real episodes >= 0.98 (median) | {ma['score_at_20_median']:.3f} | "
                     f"{'yes' if ma['score_at_20_median'] >= 0.98 else 'NO'} |")
    if dp:
        lines.append(f"| model-aided planning: median real episodes to 95 % = 1 | {fmt(dp['to95_median'])} | "
                     f"{'yes' if dp['to95_median'] == 1 else 'NO'} |")
    if ma and dq:
        ratio = dq["to95_median"] / ma["to95_median"]
        lines.append(f"| standard DQN / model-aided DQN, median real episodes to 95 % (paper: >= 10x) | "
                     f"{ratio:.0f}x | {'yes' if ratio >= 10 else 'NO'} |")
    if solo:
        lines.append(f"| one 20-real-episode model-aided run, alone, <= 60 s | {solo['wall_seconds']:.1f} s | "
                     f"{'yes' if solo['wall_seconds'] <= 60 else 'NO'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--dqn-episodes", type=int, default=300)
    ap.add_argument("--out", type=Path, default=RESULTS / "sample_efficiency_sweep", help="sweep directory")
    ap.add_argument("--from", dest="from_dir", type=Path, help="read this sweep/reproduce directory instead")
    ap.add_argument("--no-solo", action="store_true", help="skip the solo 20-episode timing")
    ap.add_argument("--json", type=Path, default=RESULTS / "sample_efficiency.json")
    args = ap.parse_args(argv)

    import skyharvest
    from skyharvest.experiments.report import load_runs
    from skyharvest.experiments.sweep import sweep

    t0 = time.perf_counter()
    solo = None
    if not args.no_solo:
        solo = solo_run()
        print(f"solo 20-real-episode model-aided run: {solo['wall_seconds']:.1f} s, scores "
              f"{[round(x, 3) for x in solo['scores']]}", flush=True)
    sweep_dir = args.from_dir
    if sweep_dir is None:
        sweep_dir = args.out
        episodes = f"model-aided=20,model-aided-dp=20,dqn={args.dqn_episodes}"
        sweep(["paper"], list(METHODS), args.seeds, episodes, sweep_dir, jobs=args.jobs, progress=True)
    runs = [r for r in load_runs(sweep_dir) if r["method"] in METHODS]
    s = summarise(runs)
    md = tables(s, solo)
    print(md)
    harness.write_json(args.json, {
        **harness.header("sample_efficiency", argv, machine_extra={
            "python": sys.version.split()[0], "skyharvest": skyharvest.__version__}),
        "sweep_dir": str(sweep_dir), "solo": solo, "summary": s, "markdown": md,
        "total_seconds": time.perf_counter() - t0}, overwrite=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
