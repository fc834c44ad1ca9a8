"""The map-based baseline (Bayerlein et al. 2020 on our lattice) against standard DQN (issue 9 targets).

    .venv/bin/python benchmarks/bench_map_dqn.py [--from DIR ...] [--out DIR] [--seeds 10] [--jobs 2]
        [--ablation-seeds 5] [--ablation-episodes 200] [--tuning DIR ...] [--skip solo,speed,ablation]
        [--reuse FILE] [--json FILE]

1. Sample efficiency, paper scenario: real episodes to 95 % of the optimum (median over seeds) for
   ``map-dqn``, ``dqn`` (one-hot state) and ``dqn-raw`` (raw state), read from a ``skyharvest reproduce``
   or sweep directories (``--from``), else swept here (300 real episodes, ``--seeds`` seeds, seed by
   seed) into ``--out``/seed<k> (resumable; default ``runs/bench-map-dqn``). Also summarised on seeds
   >= 3 alone (map-dqn's settings were chosen on seeds 0-2), and drawn: ``results/map_dqn_curves.png``. Targets: map-dqn median <= 0.7 x dqn median;
   map-dqn final score >= 0.98 (median).
2. Speed: gradient steps per second of the map agent (and of the MLP DQN for reference) on a replay
   buffer filled by 100 real episodes of the untrained agent's exploration, one torch thread, best of 3;
   wall and process CPU time (the machine is shared: CPU time is the less load-dependent number).
3. Solo run: one 300-real-episode map-dqn run (seed 0) in a fresh subprocess: wall and CPU seconds and
   peak resident memory (``peak_rss_mb``: the child's own ``VmHWM``; ``process``: the harness's wall time,
   CPU time and ``os.wait4`` peak RSS of the whole process, interpreter start-up included). Targets:
   <= 3 min, <= 2 GB.
4. Ablation: which parts make the map agent learn (global vs local map, which layers), each variant a
   sweep of ``--ablation-seeds`` seeds x ``--ablation-episodes`` real episodes into
   ``benchmarks/results/map_dqn_ablation/<variant>`` (resumable).
5. ``--tuning DIR ...``: summarise tuning sweeps (each a map-dqn sweep with its own config) as a log of
   what was tried: the config keys that differ from the defaults, real episodes to 95 % per seed.

Writes ``benchmarks/results/map_dqn.json`` atomically (after every part and every seed, ``complete``
false until the end) and prints markdown tables. ``--reuse FILE`` takes the skipped parts from an
earlier results file (recorded under ``reused``). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

RESULTS = harness.RESULTS
METHODS = ("map-dqn", "dqn", "dqn-raw")
TUNED_SEEDS = 3  # map-dqn's departures were chosen on seeds 0..2 of the paper scenario (README)

# Ablation variants: overrides of the [map_dqn] settings.
ABLATION = {
    "default": {},
    "local-only": {"global_map": False},
    "global-only": {"local_map": False},
    "radio-only": {"layers": ["radio"]},
    "no-radio": {"layers": ["nfz", "buildings", "start", "end"]},
    "no-buildings": {"layers": ["nfz", "start", "end", "radio"]},
    "with-heights": {"layers": ["nfz", "buildings", "heights", "start", "end", "radio"]},
}


# [map_dqn] keys added while tuning, with the behaviour the code had before them.
ADDED_LATER = {"deployed": "online"}


def summarise_runs(runs: list[dict]) -> dict:
    from skyharvest.experiments.report import summary_frame

    out = {}
    for row in summary_frame(runs).to_dict("records"):
        m = row["method"]
        rs = sorted((r for r in runs if r["method"] == m), key=lambda r: r["seed"])
        out[m] = {"runs": row["runs"], "real_episodes": row["real_episodes"], "seeds": [r["seed"] for r in rs],
                  "to95": [r["real_episodes_to_95"] for r in rs], "to95_median": row["to95_median"],
                  "to95_q25": row["to95_q25"], "to95_q75": row["to95_q75"], "reached_95": row["reached_95"],
                  "final_score_median": row["final_score_median"], "final_score_min": row["final_score_min"],
                  "seconds_median": row["seconds_median"]}
    return out


def sample_efficiency(from_dirs: list[Path] | None, seeds: int, jobs: int, out: Path, on_seed=None) -> dict:
    """Runs of the three methods; swept here seed by seed (one sweep directory per seed under ``out``), so
    a benchmark stopped early has the same number of seeds of every method."""
    from skyharvest.experiments.sweep import sweep

    dirs = from_dirs
    if not dirs:
        dirs = []
        for seed in range(seeds):
            d = out / f"seed{seed}"
            sweep(["paper"], list(METHODS), [seed], 300, d, jobs=jobs, progress=False)
            dirs.append(d)
            print(f"seed {seed} done", flush=True)
            if on_seed is not None:  # partial results after every seed
                on_seed(_summary(dirs))
    return _summary(dirs)


def _summary(dirs: list[Path]) -> dict:
    from skyharvest.experiments.report import load_runs

    runs = [r for d in dirs for r in load_runs(d) if r["method"] in METHODS and r["scenario_arg"] == "paper"]
    # map-dqn's settings were chosen on seeds 0-2 of this scenario: the other seeds on their own too
    untuned = [r for r in runs if r["seed"] >= TUNED_SEEDS]
    return {"sweep_dirs": [str(d) for d in dirs], "summary": summarise_runs(runs),
            "summary_untuned_seeds": summarise_runs(untuned) if untuned else {}}


def figure(dirs: list[Path], path: Path) -> None:
    """The three baselines' curves (median and IQR over seeds), written atomically."""
    from skyharvest.experiments.report import curves_frame, figure_curves, load_runs

    runs = [r for d in dirs for r in load_runs(d) if r["method"] in METHODS and r["scenario_arg"] == "paper"]
    fig = figure_curves(curves_frame(runs), "paper")
    harness.write_file(path, lambda tmp: fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png"),
                       overwrite=True)


def _filled_method(name: str, episodes: int = 100):
    from skyharvest.settings import TrainConfig
    from skyharvest.agents.context import RunContext
    from skyharvest.agents.registry import make_method
    from skyharvest.scenario import load_scenario

    ctx = RunContext(load_scenario("paper"), 0, TrainConfig())
    m = make_method(name, ctx)
    agent = m.agent
    store = m._store(m.real_buffer)
    for _ in range(episodes):  # the untrained agent's exploration, no gradient steps
        ctx.fly_real(lambda o: agent.act(m.encoder(o), 1.0)[0], store)
    return m


def speed(steps: int = 300, repeats: int = 3) -> dict:
    import torch

    from skyharvest.agents.dqn_method import update_from

    torch.set_num_threads(1)
    out = {}
    for name in ("map-dqn", "dqn"):
        m = _filled_method(name)
        for _ in range(20):
            update_from(m.agent, [m.real_buffer], m.encoder)
        best_wall, best_cpu = np.inf, np.inf
        for _ in range(repeats):
            w, c = time.perf_counter(), time.process_time()
            for _ in range(steps):
                update_from(m.agent, [m.real_buffer], m.encoder)
            best_wall = min(best_wall, time.perf_counter() - w)
            best_cpu = min(best_cpu, time.process_time() - c)
        out[name] = {"gradient_steps_per_s_wall": steps / best_wall, "gradient_steps_per_s_cpu": steps / best_cpu,
                     "batch_size": m.agent.cfg.batch_size, "buffer": len(m.real_buffer),
                     "parameters": sum(p.numel() for p in m.agent.q.parameters())}
    return out


# The peak memory is this process's own high-water mark (VmHWM): ru_maxrss would also count the image the
# interpreter replaced at exec (the benchmark process that spawned it), see harness.run_fresh.
SOLO = """
import json, resource, sys, time, torch
from skyharvest.agents.train import train
from skyharvest.scenario import load_scenario
torch.set_num_threads(1)
w, c = time.perf_counter(), time.process_time()
res = train(load_scenario("paper"), "map-dqn", 0, int(sys.argv[1]))
try:
    hwm = [ln for ln in open("/proc/self/status") if ln.startswith("VmHWM:")]
    peak = int(hwm[0].split()[1]) / 1024
except (OSError, IndexError):
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"wall_seconds": time.perf_counter() - w, "cpu_seconds": time.process_time() - c,
                  "peak_rss_mb": peak,
                  "real_episodes_to_95": res.real_episodes_to_95, "final_score": res.curve[-1]["score"]}))
"""


def solo(episodes: int = 300) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = harness.run_python(SOLO, str(episodes), env=env, check=True)
    return {"real_episodes": episodes, **run.json(), "process": run.record()}


def ablation(seeds: int, episodes: int, jobs: int, root: Path, variants: list[str] | None = None) -> dict:
    from skyharvest.settings import TrainConfig
    from skyharvest.experiments.report import load_runs
    from skyharvest.experiments.sweep import sweep

    out = {}
    for variant in variants or list(ABLATION):
        over = ABLATION[variant]
        cfg = TrainConfig().to_dict()
        cfg["map_dqn"].update(over)
        d = root / "ablation" / variant
        sweep(["paper"], ["map-dqn"], seeds, episodes, d, jobs=jobs, config=cfg, progress=False)
        out[variant] = {"overrides": over, **summarise_runs(load_runs(d))["map-dqn"]}
        print(f"ablation {variant}: median real episodes to 95 % {out[variant]['to95_median']}", flush=True)
    return out


def tuning_log(dirs: list[Path]) -> list[dict]:
    """What each tuning sweep changed from today's defaults, and how it did."""
    from skyharvest.settings import TrainConfig
    from skyharvest.experiments.report import load_runs

    default = TrainConfig().to_dict()["map_dqn"]
    log = []
    for d in dirs:
        manifest = json.loads((d / "manifest.json").read_text())
        # Settings added during tuning took, in older sweeps, the value the code had then.
        used = {**ADDED_LATER, **manifest["settings"]["config"].get("map_dqn", {})}
        diff = {k: v for k, v in used.items() if default.get(k) != v and not (
            isinstance(v, list) and list(default.get(k, ())) == v)}
        runs = load_runs(d)
        s = summarise_runs(runs).get("map-dqn") if runs else None
        log.append({"name": d.name, "differs_from_default": diff, "created": manifest.get("created"),
                    **(s or {"runs": 0})})
    return log


def tables(res: dict) -> str:
    fmt = lambda v: "—" if v is None else ("not reached" if not np.isfinite(v) else f"{v:g}")  # noqa: E731
    lines = []
    se = res.get("sample_efficiency")
    if se:
        s = se["summary"]
        lines += ["| method | runs | real episodes to 95 % (median [IQR]) | reached | final score (median / min) |",
                  "|---|---:|---:|---:|---:|"]
        for m, v in s.items():
            lines.append(f"| {m} | {v['runs']} | {fmt(v['to95_median'])} [{fmt(v['to95_q25'])}–{fmt(v['to95_q75'])}]"
                         f" | {v['reached_95']}/{v['runs']} | {v['final_score_median']:.3f} / {v['final_score_min']:.3f} |")
        u = se.get("summary_untuned_seeds") or {}
        if u:
            lines += ["", f"Seeds >= {TUNED_SEEDS} only (map-dqn was tuned on seeds 0..{TUNED_SEEDS - 1}):", "",
                      "| method | runs | real episodes to 95 % (median [IQR]) | reached | final score (median / min) |",
                      "|---|---:|---:|---:|---:|"]
            for m, v in u.items():
                lines.append(f"| {m} | {v['runs']} | {fmt(v['to95_median'])} [{fmt(v['to95_q25'])}–"
                             f"{fmt(v['to95_q75'])}] | {v['reached_95']}/{v['runs']} | "
                             f"{v['final_score_median']:.3f} / {v['final_score_min']:.3f} |")
        if "map-dqn" in s and "dqn" in s:
            ratio = s["map-dqn"]["to95_median"] / s["dqn"]["to95_median"]
            lines += ["", "| target | measured | met |", "|---|---:|:---:|",
                      f"| map-dqn / dqn, median real episodes to 95 % <= 0.7 | {ratio:.2f} | "
                      f"{'yes' if ratio <= 0.7 else 'NO'} |",
                      f"| map-dqn final score >= 0.98 (median) | {s['map-dqn']['final_score_median']:.3f} | "
                      f"{'yes' if s['map-dqn']['final_score_median'] >= 0.98 else 'NO'} |"]
    if res.get("solo"):
        so = res["solo"]
        lines += [f"| one {so['real_episodes']}-real-episode map-dqn run <= 180 s | {so['wall_seconds']:.0f} s wall, "
                  f"{so['cpu_seconds']:.0f} s CPU | {'yes' if so['wall_seconds'] <= 180 else 'NO'} |",
                  f"| its peak memory <= 2 GB | {so['peak_rss_mb']:.0f} MB | {'yes' if so['peak_rss_mb'] <= 2048 else 'NO'} |"]
    if res.get("speed"):
        lines += ["", "| agent | parameters | batch | gradient steps/s (wall) | (CPU time) |", "|---|---:|---:|---:|---:|"]
        for m, v in res["speed"].items():
            lines.append(f"| {m} | {v['parameters']:,} | {v['batch_size']} | {v['gradient_steps_per_s_wall']:.0f} | "
                         f"{v['gradient_steps_per_s_cpu']:.0f} |")
    if res.get("ablation"):
        lines += ["", "| variant | map_dqn overrides | runs | real episodes to 95 % (median [IQR]) | reached | final (median) |",
                  "|---|---|---:|---:|---:|---:|"]
        for k, v in res["ablation"].items():
            lines.append(f"| {k} | `{json.dumps(v['overrides'])}` | {v['runs']} | {fmt(v['to95_median'])} "
                         f"[{fmt(v['to95_q25'])}–{fmt(v['to95_q75'])}] | {v['reached_95']}/{v['runs']} | "
                         f"{v['final_score_median']:.3f} |")
    if res.get("tuning"):
        lines += ["", "| tuning sweep | differs from today's defaults | runs x episodes | to 95 % per seed | median |",
                  "|---|---|---:|---|---:|"]
        for t in res["tuning"]:
            if t.get("runs"):
                lines.append(f"| {t['name']} | `{json.dumps(t['differs_from_default'])}` | {t['runs']} x "
                             f"{t['real_episodes']} | {t['to95']} | {fmt(t['to95_median'])} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="from_dirs", type=Path, nargs="*", default=[],
                    help="reproduce/sweep directories with the three methods")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-map-dqn"),
                    help="where the sample-efficiency sweeps go without --from (one directory per seed)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--ablation-seeds", type=int, default=5)
    ap.add_argument("--ablation-episodes", type=int, default=200)
    ap.add_argument("--variants", default="", help=f"comma-separated ablation variants ({', '.join(ABLATION)}); all if empty")
    ap.add_argument("--tuning", type=Path, nargs="*", default=[], help="tuning sweep directories to log")
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: efficiency,speed,solo,ablation")
    ap.add_argument("--json", type=Path, default=RESULTS / "map_dqn.json")
    ap.add_argument("--reuse", type=Path, help="an earlier results file: skipped parts are taken from it")
    args = ap.parse_args(argv)

    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    unknown = [v for v in args.variants.split(",") if v and v not in ABLATION]
    if unknown:
        ap.error(f"--variants: unknown variant {unknown[0]!r} (choose from {', '.join(ABLATION)})")
    t0 = time.perf_counter()
    import skyharvest

    res: dict = harness.header("map_dqn", argv, machine_extra={"python": sys.version.split()[0],
                                                                "skyharvest": skyharvest.__version__})
    if args.reuse:
        old = json.loads(args.reuse.read_text())
        parts = {"speed": "speed", "solo": "solo", "efficiency": "sample_efficiency", "ablation": "ablation"}
        res["reused"] = {"from": str(args.reuse), "created": old.get("created"), "machine": old.get("machine"),
                         "parts": [parts[k] for k in sorted(skip & set(parts)) if parts[k] in old]}
        res.update({p: old[p] for p in res["reused"]["parts"]})

    def save(final: bool = False) -> None:
        res["machine"]["load_average_end"] = list(os.getloadavg())
        res["total_seconds"] = time.perf_counter() - t0
        res["complete"] = final
        res["markdown"] = tables(res)
        harness.write_json(args.json, res, overwrite=True)

    if "speed" not in skip:
        res["speed"] = speed()
        print(json.dumps(res["speed"]), flush=True)
        save()
    if "solo" not in skip:
        res["solo"] = solo()
        print(json.dumps(res["solo"]), flush=True)
        save()
    if "efficiency" not in skip:
        def partial(summary):
            res["sample_efficiency"] = summary
            save()

        res["sample_efficiency"] = sample_efficiency(args.from_dirs, args.seeds, args.jobs, args.out, partial)
        figure([Path(d) for d in res["sample_efficiency"]["sweep_dirs"]], RESULTS / "map_dqn_curves.png")
        save()
    if "ablation" not in skip:
        res["ablation"] = ablation(args.ablation_seeds, args.ablation_episodes, args.jobs, args.out,
                                   [v for v in args.variants.split(",") if v] or None)
    if args.tuning:
        res["tuning"] = tuning_log(args.tuning)
    save(final=True)
    print(res["markdown"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
