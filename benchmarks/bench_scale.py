"""Where the time and memory of a training run go, per phase, and how each phase grows with the lattice and
the node count, for every single-UAV method and the oracle (the true world's DP optimum).

    .venv/bin/python benchmarks/bench_scale.py [--scenarios paper paper-fine ...] [--methods ...]
        [--episodes 3] [--episodes-for peer-large=2] [--seed 0] [--quick] [--tracemalloc] [--resume]

One run (scenario, method, real episodes, seed) is one fresh process (this script with ``--one``), so every
run pays its own imports and JIT cache loads and its peak RSS (``os.wait4``) is its own. Inside it the
library's functions are wrapped at run time (nothing in ``src/`` is edited) by a stack of phase timers whose
times are exclusive: a phase's time excludes the phases nested in it, so the phases and ``other`` sum to
the child's wall time. The phases, and what they wrap:

- ``import``: ``import skyharvest.agents.train`` and the methods' modules (torch, numba, numpy);
  ``scenario``: ``load_scenario`` (TOML, city, footprints); ``setup``: ``RunContext`` and the method's
  construction (networks, encoders) outside the phases below; ``safety``: ``SafetyController`` tables.
- ``world``: every ``World`` construction (``World.__init__``: LoS, gains, step data), the true world's and
  every learned or posterior world's; ``world_by_caller`` splits it by the phase that built it.
- ``learning``: ``WorldLearner.update``, ``learn_jointly`` and the in-flight learner (construction,
  ``add_log``, ``update``) without the nested localization and world builds: the channel fits.
- ``localization``: ``scan_grid``, ``GridLos`` and ``Localizer`` (construction and ``run``).
- ``posterior``: ``WorldLearner.expected_world`` / ``sample_world`` without the posterior worlds' own
  ``World`` builds (those are ``world``, caller ``posterior``).
- ``dp``: ``planner.value_table`` / ``optimal_plan`` (also the in-flight replans).
- ``sim``: ``ModelAidedDQN._simulate``, ``train_until_near_optimal``, ``train_in_world``: simulated training.
- ``real``: ``RunContext.fly_real``: the real flights, with the DQN baselines' gradient steps (they train on
  every real step), without in-flight learning and replanning (``learning``, ``dp``).
- ``evaluation``: the method's ``evaluation_actions`` (a greedy rollout) and ``train``'s scoring.
- ``io``: the run's checkpoint, events log, ``result.json`` and measurement log (``train(out=...)``).
- ``other``: the child's wall time minus all of the above.

Memory: each phase is credited with the growth of the process's peak RSS while it was the innermost phase
(``rss_growth_mb``; read at every phase boundary). ``--tracemalloc`` adds the Python heap's peak (slower).
The scenarios' lattice cells and node counts are read from the scenarios. Results go to
``benchmarks/results/scale.json`` (rewritten atomically after every run: a killed sweep keeps its finished
runs; ``--resume`` skips them) and the figure to ``docs/figures/scale.png``.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import math
import resource
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIO_DIR = HERE / "scenarios"
DEFAULT_OUT = HERE / "results" / "scale.json"
DEFAULT_FIGURE = HERE.parent / "docs" / "figures" / "scale.png"
DEFAULT_SCENARIOS = ("paper", "paper-fine", "paper-fine-6", "paper-fine-20", "peer-large")
PHASES = ("import", "scenario", "setup", "safety", "world", "learning", "localization", "posterior", "dp", "sim",
          "real", "evaluation", "io", "other")

# (phase, "module:attribute"): what each phase wraps; a function is rebound wherever a module imported it.
TARGETS = (
    ("world", "skyharvest.world:World.__init__"),
    ("safety", "skyharvest.safety:SafetyController.__init__"),
    ("setup", "skyharvest.agents.context:RunContext.__post_init__"),
    ("learning", "skyharvest.learn.learner:WorldLearner.update"),
    ("learning", "skyharvest.learn.joint:learn_jointly"),
    ("learning", "skyharvest.learn.in_flight:InFlightLearner.__init__"),
    ("learning", "skyharvest.learn.in_flight:InFlightLearner.add_log"),
    ("learning", "skyharvest.learn.in_flight:InFlightLearner.update"),
    ("localization", "skyharvest.learn.localize:scan_grid"),
    ("localization", "skyharvest.learn.localize:GridLos.__init__"),
    ("localization", "skyharvest.learn.localize:GridLos.columns"),
    ("localization", "skyharvest.learn.localize:Localizer.__init__"),
    ("localization", "skyharvest.learn.localize:Localizer.run"),
    ("posterior", "skyharvest.learn.learner:WorldLearner.expected_world"),
    ("posterior", "skyharvest.learn.learner:WorldLearner.sample_world"),
    ("dp", "skyharvest.planner:value_table"),
    ("dp", "skyharvest.planner:optimal_plan"),
    ("sim", "skyharvest.agents.algorithm1:ModelAidedDQN._simulate"),
    ("sim", "skyharvest.agents.algorithm1:train_until_near_optimal"),
    ("sim", "skyharvest.agents.algorithm1:train_in_world"),
    ("real", "skyharvest.agents.context:RunContext.fly_real"),
    ("evaluation", "skyharvest.agents.evaluate:evaluate_actions"),
    ("evaluation", "skyharvest.agents.train:_flown"),
    ("io", "skyharvest.agents.checkpoint:save_checkpoint"),
    ("io", "skyharvest._io:atomic_write_json"),
    ("io", "skyharvest.agents.tracking:RunTracker.episode"),
    ("io", "skyharvest.agents.tracking:RunTracker.close"),
    ("io", "skyharvest.learn.log:MeasurementLog.save"),
)
METHOD_MODULES = ("skyharvest.agents.train", "skyharvest.agents.algorithm1", "skyharvest.agents.planning",
                  "skyharvest.agents.baselines", "skyharvest.agents.replanning", "skyharvest.agents.world_model",
                  "skyharvest.learn.learner", "skyharvest.learn.joint", "skyharvest.learn.localize",
                  "skyharvest.learn.in_flight", "skyharvest.learn.log", "skyharvest.scenario")
ORACLE_MODULES = ("skyharvest.scenario", "skyharvest.world", "skyharvest.safety", "skyharvest.planner")  # no torch


# ---- pure helpers (tests/test_bench_scale.py) ------------------------------------------------------------
class PhaseTimer:
    """Exclusive time per phase from a stack of open phases: closing a phase adds its elapsed time minus its
    nested phases' to it, so the phases never count a second twice and sum to the time spent inside any.

    ``rss()`` (a monotone peak, MB): its growth between two phase boundaries is credited to the innermost
    open phase then (``other`` when none is open)."""

    def __init__(self, clock=time.perf_counter, rss=None):
        self.clock, self.rss = clock, rss
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.by_caller: dict[str, dict[str, float]] = {}  # phase -> nearest other open phase ("": none) -> s
        self.rss_growth: dict[str, float] = {}
        self._stack: list[list] = []  # [phase, start, nested seconds]
        self._rss_last = rss() if rss is not None else None

    def _credit_rss(self) -> None:
        if self.rss is None:
            return
        now = self.rss()
        top = self._stack[-1][0] if self._stack else "other"
        self.rss_growth[top] = self.rss_growth.get(top, 0.0) + max(0.0, now - self._rss_last)
        self._rss_last = now

    def enter(self, phase: str) -> None:
        self._credit_rss()
        self._stack.append([phase, self.clock(), 0.0])

    def exit(self) -> None:
        self._credit_rss()
        phase, start, nested = self._stack.pop()
        elapsed = self.clock() - start
        own = elapsed - nested
        self.seconds[phase] = self.seconds.get(phase, 0.0) + own
        self.calls[phase] = self.calls.get(phase, 0) + 1
        caller = next((f[0] for f in reversed(self._stack) if f[0] != phase), "")  # a recursion's caller
        by = self.by_caller.setdefault(phase, {})
        by[caller] = by.get(caller, 0.0) + own
        if self._stack:
            self._stack[-1][2] += elapsed

    def wrap(self, phase: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self.enter(phase)
            try:
                return fn(*args, **kwargs)
            finally:
                self.exit()
        timed.__wrapped_phase__ = phase
        return timed


def with_other(seconds: dict[str, float], wall: float) -> dict[str, float]:
    """Every phase of ``PHASES`` (0 where never entered) plus ``other``: the wall time the phases leave."""
    out = {p: float(seconds.get(p, 0.0)) for p in PHASES if p != "other"}
    out.update({p: float(s) for p, s in seconds.items() if p not in out})
    out["other"] = wall - sum(out.values())
    return out


def rebind(modules, original, replacement) -> int:
    """Replace ``original`` by ``replacement`` in every module's namespace holding it (``from x import f``
    binds a second name): the number of names rebound."""
    n = 0
    for mod in list(modules):
        for name, value in list(vars(mod).items()):
            if value is original:
                setattr(mod, name, replacement)
                n += 1
    return n


def loglog_slope(xs, ys) -> float | None:
    """Least-squares exponent k of y ~ x^k (None with under two distinct positive points): the growth rate."""
    pts = [(math.log(x), math.log(y)) for x, y in zip(xs, ys) if x and y and x > 0 and y > 0]
    if len({p[0] for p in pts}) < 2:
        return None
    mx, my = sum(p[0] for p in pts) / len(pts), sum(p[1] for p in pts) / len(pts)
    return sum((a - mx) * (b - my) for a, b in pts) / sum((a - mx) ** 2 for a, _ in pts)


def episode_seconds(starts: list[float], end: float) -> list[float]:
    """Each real episode's wall time from the starts of the episodes and the end of the run (the last ends
    there): the flight, learning, training, scoring and checkpoint of that episode."""
    return [b - a for a, b in zip(starts, [*starts[1:], end])]


# ---- one run (the child process) ------------------------------------------------------------------------
def _peak_rss_mb() -> float:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024.0


def _instrument(timer: PhaseTimer) -> list[str]:
    """Wrap every target; returns the targets not found (the library changed: say so in the result)."""
    missing, mods = [], [m for k, m in sys.modules.items() if k.startswith("skyharvest") and m is not None]
    for phase, target in TARGETS:
        modname, _, path = target.partition(":")
        if modname not in sys.modules:  # not imported by the run's modules (the oracle's): never called
            continue
        try:
            owner = sys.modules[modname]
            *outer, name = path.split(".")
            for part in outer:
                owner = getattr(owner, part)
            fn = getattr(owner, name)
        except (ImportError, AttributeError):
            missing.append(target)
            continue
        wrapped = timer.wrap(phase, fn)
        if outer:
            setattr(owner, name, wrapped)  # a method: callers look it up on the class
        else:
            rebind(mods, fn, wrapped)
    return missing


def scenario_path(name: str) -> str:
    """A name in ``benchmarks/scenarios/`` (``paper-fine-6``), else a builtin name or a path as given."""
    local = SCENARIO_DIR / f"{name}.toml"
    return str(local) if local.is_file() else name


def run_one(scenario_name: str, method: str, episodes: int, seed: int, io: bool, traced: bool) -> dict:
    t0 = time.perf_counter()
    if traced:
        import tracemalloc

        tracemalloc.start()
    timer = PhaseTimer(rss=_peak_rss_mb)
    start_rss = timer._rss_last
    timer.enter("import")
    for m in ORACLE_MODULES if method == "oracle" else METHOD_MODULES:
        importlib.import_module(m)
    timer.exit()
    missing = _instrument(timer)
    # Modules imported lazily later (torch.optim pulls in torch._dynamo on the first optimiser) are import
    # time too: the import statement calls importlib._bootstrap._find_and_load for a module not loaded yet.
    import importlib._bootstrap as bootstrap

    bootstrap._find_and_load = timer.wrap("import", bootstrap._find_and_load)
    from skyharvest.scenario import load_scenario
    from skyharvest.world import Lattice

    timer.enter("scenario")
    scenario = load_scenario(scenario_path(scenario_name))
    timer.exit()
    u = scenario.uav
    size = {"cells": Lattice(tuple(u.start), tuple(u.end), u.step, scenario.city.size).n,
            "nodes": int(len(scenario.known)), "unknown": int((~scenario.known).sum()),
            "battery": float(u.battery), "samples_per_step": int(u.samples_per_step)}
    starts: list[float] = []
    out: dict = {"scenario": scenario_name, "method": method, "real_episodes": episodes, "seed": seed, **size}
    if method == "oracle":
        from skyharvest.planner import optimal_plan
        from skyharvest.safety import SafetyController

        world = scenario.world()
        plan = optimal_plan(world, SafetyController(world.lattice, world.battery_half, scenario.penalty))
        out.update(score=1.0, scores=[1.0], optimum=plan.expected_data, real_episodes=0)
    else:
        import tempfile
        from dataclasses import replace

        from skyharvest.agents import registry
        from skyharvest.agents.train import train

        spec = registry.spec(method)

        def build(ctx, _build=spec.build):
            timer.enter("setup")
            try:
                runner = _build(ctx)
            finally:
                timer.exit()
            real_episode = runner.real_episode
            runner.real_episode = lambda e: (starts.append(time.perf_counter()), real_episode(e))[1]
            runner.evaluation_actions = timer.wrap("evaluation", runner.evaluation_actions)
            return runner

        registry._SPECS[method] = replace(spec, build=build)  # train looks the spec up by name
        with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
            result = train(scenario, method, seed, episodes, out=Path(tmp) / "run" if io else None)
            end = time.perf_counter()
        scores = [float(c["score"]) for c in result.curve]
        out.update(score=scores[-1], scores=scores, optimum=result.optimum,
                   real_episodes_to_95=result.real_episodes_to_95, episode_seconds=episode_seconds(starts, end))
    wall = time.perf_counter() - t0
    phases = with_other(timer.seconds, wall)
    out.update(wall_s=wall, phases_s=phases, calls=timer.calls,
               world_by_caller={k or "top": v for k, v in timer.by_caller.get("world", {}).items()},
               import_by_caller={k or "top": v for k, v in timer.by_caller.get("import", {}).items()},
               rss_growth_mb={**timer.rss_growth}, start_rss_mb=start_rss, child_peak_rss_mb=_peak_rss_mb(),
               missing_targets=missing)
    if episodes and method != "oracle":
        loop = sum(out["episode_seconds"])
        out["per_episode_s"] = {"mean": loop / episodes, **{p: phases[p] / episodes for p in
                                                           ("learning", "localization", "posterior", "world", "dp",
                                                            "sim", "real", "evaluation", "io")}}
    if traced:
        import tracemalloc

        out["python_heap_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
    return out


# ---- the sweep (the parent process) ---------------------------------------------------------------------
def single_uav_methods() -> list[str]:
    from skyharvest.agents import registry

    return [s.name for s in registry.specs() if not s.fleet] + ["oracle"]


def _child(scenario: str, method: str, episodes: int, seed: int, args) -> dict:
    import harness

    cmd = [sys.executable, str(Path(__file__).resolve()), "--one", scenario, method, str(episodes), str(seed)]
    cmd += ["--no-io"] * args.no_io + ["--tracemalloc"] * args.tracemalloc
    run = harness.run_fresh(cmd, timeout=args.timeout)
    key = {"scenario": scenario, "method": method, "real_episodes": episodes, "seed": seed}
    if run.returncode != 0 or run.timed_out:
        return {**key, "error": (run.stderr.strip().splitlines() or ["timed out"])[-1][-400:],
                "timed_out": run.timed_out, "process_wall_s": run.wall_s}
    rec = json.loads(run.stdout.strip().splitlines()[-1])
    rec.update(process_wall_s=run.wall_s, peak_rss_mb=run.peak_rss_mb, cpu_s=run.cpu_s, real_episodes=episodes)
    return rec


def _key(r: dict) -> tuple:
    return r["scenario"], r["method"], r["real_episodes"], r["seed"]


def summarize(runs: list[dict]) -> dict:
    """Per method, each phase's growth exponent against lattice cells (the scenarios with node count closest
    to 10 at each size) and against node count (at the lattice size holding the most node counts)."""
    ok = [r for r in runs if "error" not in r]
    out: dict = {}
    for method in dict.fromkeys(r["method"] for r in ok):
        mine = [r for r in ok if r["method"] == method]
        by_cells: dict[int, list[dict]] = {}
        for r in mine:
            by_cells.setdefault(r["cells"], []).append(r)
        size_series = [min(rs, key=lambda r: (abs(r["nodes"] - 10), -r["nodes"])) for rs in by_cells.values()]
        widest = max(by_cells.values(), key=lambda rs: len({r["nodes"] for r in rs}))
        keys = [*PHASES, "wall_s", "peak_rss_mb"]
        val = lambda r, k: r.get(k) if k in ("wall_s", "peak_rss_mb") else r["phases_s"].get(k)  # noqa: E731
        out[method] = {
            "vs_cells": {k: loglog_slope([r["cells"] for r in size_series], [val(r, k) for r in size_series])
                         for k in keys},
            "vs_nodes": {k: loglog_slope([r["nodes"] for r in widest], [val(r, k) for r in widest]) for k in keys},
            "cells": sorted(by_cells), "nodes_at": widest[0]["cells"], "nodes": sorted({r["nodes"] for r in widest})}
    return out


def table(runs: list[dict]) -> str:
    """Markdown: each run's phases in seconds (and share of the wall time), peak RSS, score."""
    cols = [p for p in PHASES if any(r.get("phases_s", {}).get(p, 0) >= 5e-3 for r in runs)]
    lines = ["| scenario | cells | nodes | method | E | " + " | ".join(cols) + " | wall s | peak MB | score |",
             "|" + "---|" * (len(cols) + 8)]
    for r in runs:
        if "error" in r:
            lines.append(f"| {r['scenario']} | | | {r['method']} | {r['real_episodes']} | error: {r['error'][:80]} |")
            continue
        w = r["wall_s"]
        ph = " | ".join(f"{r['phases_s'][c]:.2f} ({100 * r['phases_s'][c] / w:.0f} %)" for c in cols)
        lines.append(f"| {r['scenario']} | {r['cells']:,} | {r['nodes']} | {r['method']} | {r['real_episodes']} | "
                     f"{ph} | {w:.1f} | {r['peak_rss_mb']:.0f} | {r['score']:.3f} |")
    return "\n".join(lines)


def figure(runs: list[dict], path: Path) -> None:
    """One log-log panel per method: each phase's seconds against lattice cells (lines: the size series of
    ``summarize``; open markers: the other node counts at a size), the wall time in black."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    import harness

    ok = [r for r in runs if "error" not in r]
    methods = list(dict.fromkeys(r["method"] for r in ok))
    if not methods:
        return
    ncol = min(4, len(methods))
    nrow = math.ceil(len(methods) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(max(4.2 * ncol, 9.0), 3.6 * nrow + 0.8), squeeze=False,
                             sharex=True)
    cells = sorted({r["cells"] for r in ok})
    colors = dict(zip(PHASES, plt.cm.tab20.colors[0::2] + plt.cm.tab20.colors[1::2]))
    handles = {}
    for ax, method in zip(axes.flat, methods):
        mine = [r for r in ok if r["method"] == method]
        by_cells: dict[int, list[dict]] = {}
        for r in mine:
            by_cells.setdefault(r["cells"], []).append(r)
        series = sorted((min(rs, key=lambda r: (abs(r["nodes"] - 10), -r["nodes"])) for rs in by_cells.values()),
                        key=lambda r: r["cells"])
        rest = [r for r in mine if all(r is not s for s in series)]
        for p in [*PHASES, "wall"]:
            val = (lambda r: r["wall_s"]) if p == "wall" else (lambda r, p=p: r["phases_s"].get(p, 0.0))
            if max(val(r) for r in mine) < 5e-3:
                continue
            c = "black" if p == "wall" else colors[p]
            (h,) = ax.plot([r["cells"] for r in series], [max(val(r), 1e-4) for r in series], "o-", color=c,
                           lw=2.2 if p == "wall" else 1.3, ms=4, label=p)
            handles[p] = h
            ax.scatter([r["cells"] for r in rest], [max(val(r), 1e-4) for r in rest], facecolors="none",
                       edgecolors=c, s=28)
        ax.set(xscale="log", yscale="log", title=method, xlabel="lattice cells", ylabel="seconds per run (E episodes)")
        ax.set_xticks(cells, [f"{c:,}" for c in cells])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(methods):]:
        ax.set_visible(False)
    fig.suptitle("Time per phase against lattice size (open markers: other node counts at that size)")
    fig.tight_layout(rect=(0, 0.12 / nrow, 1, 1 - 0.06 / nrow))
    order = [p for p in [*PHASES, "wall"] if p in handles]
    fig.legend([handles[p] for p in order], order, loc="lower center", ncol=8, frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    harness.write_file(path, lambda p: fig.savefig(p, dpi=110, format="png"), overwrite=True)
    plt.close(fig)


def _write(path: Path, head: dict, runs: list[dict]) -> None:
    import harness

    harness.write_json(path, {**head, "phases": list(PHASES), "runs": runs, "slopes": summarize(runs)},
                       overwrite=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--one", nargs=4, metavar=("SCENARIO", "METHOD", "E", "SEED"), help=argparse.SUPPRESS)
    ap.add_argument("--scenarios", nargs="+", help=f"builtin names, files or names in {SCENARIO_DIR.name}/ "
                    f"(default: those of {', '.join(DEFAULT_SCENARIOS)} that exist)")
    ap.add_argument("--methods", nargs="+", help="default: every single-UAV method and oracle")
    ap.add_argument("--episodes", type=int, default=3, help="real episodes per run (default 3)")
    ap.add_argument("--episodes-for", nargs="+", default=[], metavar="SCENARIO=E", help="per-scenario episodes")
    ap.add_argument("--seed", type=int, nargs="+", default=[0], help="seeds (several: one run each)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--figure", type=Path, default=DEFAULT_FIGURE)
    ap.add_argument("--no-figure", action="store_true")
    ap.add_argument("--quick", action="store_true", help="paper only, 1 real episode")
    ap.add_argument("--tracemalloc", action="store_true", help="also the Python heap's peak (slows the run)")
    ap.add_argument("--no-io", action="store_true", help="train without a run directory (no checkpoints)")
    ap.add_argument("--resume", action="store_true", help="keep the runs already in --out, skip them")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per run before it is killed")
    args = ap.parse_args(argv)
    if args.one:
        scenario, method, e, seed = args.one
        print(json.dumps(run_one(scenario, method, int(e), int(seed), not args.no_io, args.tracemalloc)))
        return 0
    sys.path.insert(0, str(HERE))
    import harness

    scenarios = args.scenarios or [s for s in DEFAULT_SCENARIOS
                                   if s in ("paper", "paper-fine") or (SCENARIO_DIR / f"{s}.toml").is_file()]
    if args.quick:
        scenarios, args.episodes = (args.scenarios or ["paper"]), 1
    per = {}
    for item in args.episodes_for:
        name, _, e = item.partition("=")
        if not e.isdigit() or int(e) < 1:
            raise SystemExit(f"--episodes-for: {item!r} is not SCENARIO=E with E >= 1")
        per[name] = int(e)
    methods = args.methods or single_uav_methods()
    unknown = sorted(set(methods) - set(single_uav_methods()))
    if unknown:
        raise SystemExit(f"--methods: unknown or fleet method {unknown[0]!r} (choose from {single_uav_methods()})")
    runs = []
    if args.resume and args.out.is_file():
        runs = [r for r in json.loads(args.out.read_text()).get("runs", []) if "error" not in r]
    done = {_key(r) for r in runs}
    head = harness.header("bench_scale", sys.argv if argv is None else ["bench_scale.py", *argv])
    for scenario in scenarios:
        for method in methods:
            for seed in args.seed:
                e = 0 if method == "oracle" else per.get(scenario, args.episodes)
                if (scenario, method, e, seed) in done:
                    continue
                rec = _child(scenario, method, e, seed, args)
                runs.append(rec)
                _write(args.out, head, runs)
                msg = rec.get("error") or (f"wall {rec['wall_s']:.1f} s, peak {rec['peak_rss_mb']:.0f} MB, "
                                           f"score {rec['score']:.3f}")
                print(f"{scenario} {method} E={e} seed {seed}: {msg}", flush=True)
    print(table(runs))
    if not args.no_figure:
        figure(runs, args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
