"""What the real flights collect: learning and replanning in flight against today's model-aided methods.

    .venv/bin/python benchmarks/bench_in_flight.py [--seeds 10] [--flights 5] [--suite DIR] [--suite-methods model-aided-mpc:3,model-aided-dp:1]
        [--methods model-aided-mpc,model-aided-dp] [--extra-paper model-aided,model-aided@in_flight=on] [--extra-seeds 5] [--no-raytraced] [--timing-episodes 20] [--jobs 2]
        [--out benchmarks/results/in_flight.json]

Runs ``train`` (every score and flown score is the docs/model.md section 8 evaluation in the true world):
the paper scenario (``--seeds`` seeds; Algorithm 1's DQN, greedy and flying in-flight replanning,
``--extra-seeds``), every scenario of ``--suite`` (a folder written by ``skyharvest scenarios``; seeds per
method in ``--suite-methods``) and the ray-traced paper scenario (builtin
``paper-raytraced``, ``--seeds`` seeds). Per run: the first flight's ``flown_score``, the cumulative flown
data over the first ``--flights`` flights over that many optima, and real episodes to 95 % (of the score,
and of the flown score). Then, alone (no other job running), the cost on the paper scenario: every
in-flight update (learning + DP between two steps) and the pre-flight catch-up, and the wall time of a
``--timing-episodes`` run of model-aided-mpc against model-aided-dp (3 runs each, medians).

Targets: paper first flight >= 0.90 (median), cumulative over 5 >= 0.95; suite and ray-traced first
flight >= 0.80, cumulative >= 0.90; update <= 100 ms median, <= 500 ms worst on paper; the 20-episode
mpc run <= 2 x the model-aided-dp run. Writes the JSON atomically; nothing is asserted.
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
import harness  # noqa: E402

TARGETS = {"paper": (0.90, 0.95), "suite": (0.80, 0.90), "raytraced": (0.80, 0.90),
           "update_ms_median": 100.0, "update_ms_worst": 500.0, "run_time_ratio": 2.0}


def one_run(scenario: str, method: str, seed: int, flights: int) -> dict:
    """One ``train`` run; ``method`` may carry model settings: ``model-aided@in_flight=on``."""
    import torch

    from skyharvest.agents.evaluate import real_episodes_to
    from skyharvest.agents.train import train
    from skyharvest.settings import parse_settings

    name, _, extra = method.partition("@")
    model = dict(kv.split("=", 1) for kv in extra.split(",")) if extra else {}
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    res = train(scenario, name, seed, flights, parse_settings({"model": model}, "bench"))
    flown = [c["flown_score"] for c in res.curve]
    return {"scenario": scenario, "method": method, "seed": seed, "flown_score": flown,
            "score": [c["score"] for c in res.curve], "first_flight": flown[0],
            "cumulative": float(np.mean(flown)), "to95": res.real_episodes_to_95,
            "flown_to95": real_episodes_to(flown, 0.95), "seconds": time.perf_counter() - t0}


def timing(method: str, episodes: int, seed: int = 0) -> dict:
    """One run of ``method`` on paper with the in-flight updates timed (the method built by hand)."""
    import torch

    from skyharvest.agents.context import RunContext
    from skyharvest.agents.registry import make_method
    from skyharvest.scenario import load_scenario
    from skyharvest.settings import TrainConfig

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    ctx = RunContext(load_scenario("paper"), seed, TrainConfig())
    m = make_method(method, ctx)
    for e in range(1, episodes + 1):
        m.real_episode(e)
    seconds = time.perf_counter() - t0
    rp = getattr(m, "replanner", None)
    return {"method": method, "seconds": seconds,
            "update_ms": [1000 * s for s in rp.update_seconds] if rp else [],
            "preflight_ms": [1000 * s for s in rp.preflight_seconds] if rp else []}


def summarise(runs: list[dict]) -> dict:
    out = {}
    for key in sorted({(r["group"], r["method"]) for r in runs}):
        rs = [r for r in runs if (r["group"], r["method"]) == key]
        out[f"{key[0]}/{key[1]}"] = {
            "runs": len(rs),
            "first_flight": harness.quantiles([r["first_flight"] for r in rs], ("min", "p25", "median", "p75", "mean")),
            "cumulative": harness.quantiles([r["cumulative"] for r in rs], ("min", "p25", "median", "p75", "mean")),
            "to95_median": float(np.median([r["to95"] if r["to95"] is not None else np.inf for r in rs])),
            "flown_to95_median": float(np.median([r["flown_to95"] if r["flown_to95"] is not None else np.inf
                                                  for r in rs])),
            "seconds_median": float(np.median([r["seconds"] for r in rs]))}
    return out


def figure(result: dict, path: str) -> None:
    """Median flown score per real flight (solid) and score after it (dashed), per group and method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [g for g in ("paper", "raytraced", "suite") if any(r["group"] == g for r in result["runs"])]
    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.4), sharey=True, squeeze=False)
    titles = {"paper": "paper scenario", "raytraced": "ray-traced paper", "suite": "held-out suite"}
    from skyharvest.agents import registry

    for ax, g in zip(axes[0], groups):
        for m in sorted({r["method"] for r in result["runs"] if r["group"] == g}):
            rs = [r for r in result["runs"] if r["group"] == g and r["method"] == m]
            e = np.arange(1, len(rs[0]["flown_score"]) + 1)
            name, _, extra = m.partition("@")
            color = "tab:brown" if extra else registry.color(name)  # a method's colour in every panel
            ax.plot(e, np.median([r["flown_score"] for r in rs], axis=0), "-o", ms=3, color=color,
                    label=f"{m} ({len(rs)} runs)")
            ax.plot(e, np.median([r["score"] for r in rs], axis=0), "--", color=color, lw=1)
        ax.legend(fontsize=7, loc="lower right")
        ax.set_title(titles[g])
        ax.set_xlabel("real flight")
        ax.set_xticks(e)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("median score (solid: flown; dashed: after)")
    fig.tight_layout()
    harness.write_file(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120), overwrite=True)
    plt.close(fig)


def main(argv=None) -> int:
    from joblib import Parallel, delayed

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--flights", type=int, default=5)
    ap.add_argument("--suite", default=None)
    ap.add_argument("--methods", default="model-aided-mpc,model-aided-dp", help="paper and ray-traced, --seeds each")
    ap.add_argument("--extra-paper", default="model-aided,model-aided@in_flight=on",
                    help="more methods on paper, --extra-seeds each ('' for none)")
    ap.add_argument("--extra-seeds", type=int, default=5)
    ap.add_argument("--suite-methods", default="model-aided-mpc:3,model-aided-dp:1", help="method:seeds on the suite")
    ap.add_argument("--no-raytraced", action="store_true")
    ap.add_argument("--timing-episodes", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(harness.RESULTS / "in_flight.json"))
    ap.add_argument("--figure", default=str(HERE.parent / "docs" / "figures" / "in-flight.png"))
    ap.add_argument("--figure-only", action="store_true", help="redraw the figure from --out, run nothing")
    ap.add_argument("--keep-from", default=None,
                    help="an earlier result file: its runs of (group, method) pairs not run now are kept")
    args = ap.parse_args(argv)
    if args.figure_only:
        import json

        figure(json.loads(Path(args.out).read_text()), args.figure)
        return 0
    methods = args.methods.split(",")
    tasks = [("paper", "paper", m, s) for m in methods for s in range(args.seeds)]
    if not args.no_raytraced:
        tasks += [("raytraced", "paper-raytraced", m, s) for m in methods for s in range(args.seeds)]
    tasks += [("paper", "paper", m, s) for m in filter(None, args.extra_paper.split(",")) for s in range(args.extra_seeds)]
    if args.suite:
        for f in sorted(Path(args.suite).glob("*.toml")):
            for ms in args.suite_methods.split(","):
                m, _, n = ms.partition(":")
                tasks += [("suite", str(f), m, s) for s in range(int(n or 1))]
    if not args.no_raytraced:  # trace the ray-traced world once (the cache then serves every worker)
        from skyharvest.scenario import load_scenario

        load_scenario("paper-raytraced").world()
    results = Parallel(n_jobs=args.jobs, backend="loky", verbose=5)(
        delayed(one_run)(sc, m, s, args.flights) for _, sc, m, s in tasks)
    runs = [{"group": g, **r} for (g, *_), r in zip(tasks, results)]
    if args.keep_from:
        import json

        ran = {(r["group"], r["method"]) for r in runs}
        kept = [r for r in json.loads(Path(args.keep_from).read_text())["runs"] if (r["group"], r["method"]) not in ran]
        runs = kept + runs
    times = {m: [timing(m, args.timing_episodes) for _ in range(3)] for m in ("model-aided-mpc", "model-aided-dp")}
    mpc = times["model-aided-mpc"]
    upd = [u for t in mpc for u in t["update_ms"]]
    cost = {"update_ms": harness.quantiles(upd, ("n", "median", "p90", "p99", "max")),
            "preflight_ms": harness.quantiles([u for t in mpc for u in t["preflight_ms"]], ("n", "median", "max")),
            "run_seconds": {m: [t["seconds"] for t in ts] for m, ts in times.items()},
            "run_seconds_median": {m: float(np.median([t["seconds"] for t in ts])) for m, ts in times.items()}}
    med = cost["run_seconds_median"]
    cost["run_time_ratio"] = med["model-aided-mpc"] / med["model-aided-dp"]
    out = {**harness.header("in_flight", argv), "targets": TARGETS, "flights": args.flights,
           "suite": args.suite, "kept_from": args.keep_from, "summary": summarise(runs), "cost": cost, "runs": runs}
    harness.write_json(args.out, out, overwrite=True)
    figure(out, args.figure)
    for k, v in out["summary"].items():
        print(f"{k}: first flight median {v['first_flight'].get('median', float('nan')):.3f}, cumulative median "
              f"{v['cumulative'].get('median', float('nan')):.3f}, to 95 % median {v['to95_median']}")
    print(f"update ms: {cost['update_ms']}; run seconds {med}; ratio {cost['run_time_ratio']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
