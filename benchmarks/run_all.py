"""Core performance benchmarks: world building, the DP optimum, env throughput, LoS throughput, scaling.

Run by hand or with ``make bench``:

    .venv/bin/python benchmarks/run_all.py [--quick] [--out benchmarks/results/core.json]

Prints a markdown table and writes the numbers to ``benchmarks/results/core.json`` (atomically: a
temporary file beside it, then a rename; the common header of ``benchmarks/harness.py`` first). Timings use ``time.perf_counter`` and report the best of a
few repeats. Nothing here is asserted: a target that is missed is reported as ``MISS``, not an error.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

DEFAULT_OUT = harness.RESULTS / "core.json"
PAPER_SIZE = (600.0, 800.0)


# ---------------------------------------------------------------------------------------------------
# Helpers.
# ---------------------------------------------------------------------------------------------------
def best_of(fn, repeats: int) -> tuple[float, list[float]]:
    """Best wall time of ``fn()`` over ``repeats`` calls (and every time)."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times), times


class Report:
    def __init__(self):
        self.rows: list[dict] = []

    def add(self, name: str, value: float, unit: str, target: str | None = None, ok: bool | None = None,
            **extra) -> dict:
        value = float(value) if np.isfinite(value) else None  # JSON has no NaN
        row = {"name": name, "value": value, "unit": unit, "target": target, "ok": ok, **extra}
        self.rows.append(row)
        status = "" if ok is None else ("ok" if ok else "MISS")
        print(f"  {name}: {_fmt(value, unit)}" + (f"  (target {target}: {status})" if target else ""), flush=True)
        return row

    def markdown(self) -> str:
        lines = ["| benchmark | measured | target | status |", "|---|---:|---:|:---:|"]
        for r in self.rows:
            status = "" if r["ok"] is None else ("ok" if r["ok"] else "**MISS**")
            lines.append(f"| {r['name']} | {_fmt(r['value'], r['unit'])} | {r['target'] or ''} | {status} |")
        return "\n".join(lines)


def _fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "n/a"
    if unit == "s":
        return f"{value * 1e3:.1f} ms" if value < 1 else f"{value:.2f} s"
    if unit.endswith("/s"):
        return f"{value:,.0f} {unit}"
    return f"{value:g} {unit}"


def random_nodes(city, n: int, rng: np.random.Generator, height: float = 0.0) -> np.ndarray:
    """``n`` node positions uniform over the map and outside every building (rejection sampling)."""
    lx, ly = city.size
    out = np.zeros((0, 2))
    while len(out) < n:
        xy = rng.uniform([0.0, 0.0], [lx, ly], (2 * n + 16, 2))
        out = np.concatenate([out, xy[~city.inside_building(xy, height)]])
    return out[:n]


# ---------------------------------------------------------------------------------------------------
# Benchmarks.
# ---------------------------------------------------------------------------------------------------
def bench_fresh_process(report: Report) -> None:
    """Import + load the paper scenario + build its true world in a brand-new interpreter: with numba's
    on-disk cache (the usual case), and with an empty cache (numba compiles the LoS kernel first)."""
    code = (
        "import time; t0 = time.perf_counter()\n"
        "from skyharvest.scenario import load_scenario\n"
        "t1 = time.perf_counter(); w = load_scenario('paper').world(); t2 = time.perf_counter()\n"
        "print(t1 - t0, t2 - t1)\n"
    )
    times = []
    for _ in range(2):  # the first may also write numba's on-disk cache
        run = harness.run_python(code, check=True)
        imp, build = map(float, run.stdout.split())
        times.append((run.wall_s, imp, build, run.peak_rss_mb))
    wall, imp, build, peak = min(times)
    report.add("paper world, fresh process: whole run (interpreter + imports + build)", wall, "s",
               peak_rss_mb=peak)
    report.add("paper world, fresh process: imports", imp, "s")
    report.add("paper world, fresh process: load scenario + build world (numba cache warm)", build, "s",
               target="<= 2 s", ok=build <= 2.0)
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        run = harness.run_python(code, env=env, check=True)
    _, build_jit = map(float, run.stdout.split())
    report.add("paper world, fresh process: load scenario + build world (empty numba cache: JIT compile)",
               build_jit, "s")


def bench_paper(report: Report, repeats: int):
    from skyharvest.geometry import LosIndex
    from skyharvest.scenario import load_scenario
    from skyharvest.world import World

    t = time.perf_counter()
    sc = load_scenario("paper")
    world = sc.world()  # first build in this process: LosIndex, numba JIT (or cache load), tables
    cold = time.perf_counter() - t
    report.add("paper world, cold in-process (load + LosIndex + JIT/cache + tables)", cold, "s",
               target="<= 2 s", ok=cold <= 2.0)
    warm, _ = best_of(lambda: World.from_scenario(sc), repeats)
    report.add("paper world, warm rebuild (World.from_scenario)", warm, "s", target="<= 2 s", ok=warm <= 2.0,
               lattice_points=int(world.lattice.n), sample_points=int(len(world.points_xy)),
               nodes=int(world.n_nodes))
    idx, _ = best_of(lambda: LosIndex(sc.city), repeats)
    report.add("paper LosIndex build", idx, "s")
    return sc, world


def bench_dp(report: Report, world, repeats: int) -> None:
    from skyharvest.planner import optimal_plan

    plan = optimal_plan(world)
    best, _ = best_of(lambda: optimal_plan(world), repeats)
    report.add("DP optimum (planner.optimal_plan)", best, "s", target="<= 0.5 s", ok=best <= 0.5,
               optimum=float(plan.expected_data), conformance=130.8009)


def _env_steps_per_s(env, n_steps: int, seed: int = 0) -> float:
    actions = np.random.default_rng(seed).integers(0, 5, n_steps)
    env.reset(seed=seed)
    t = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    return n_steps / (time.perf_counter() - t)


def bench_env(report: Report, world, n_steps: int, repeats: int) -> None:
    import gymnasium as gym

    from skyharvest.env import DataHarvestEnv

    for reward in ("sampled", "expected"):
        env = DataHarvestEnv(world, reward=reward)
        _env_steps_per_s(env, 2000)  # warm up
        rate = max(_env_steps_per_s(env, n_steps, seed=r) for r in range(repeats))
        report.add(f"env steps/s, raw DataHarvestEnv (reward={reward})", rate, "steps/s",
                   target=">= 20,000 steps/s", ok=rate >= 20_000)
    env_id = "skyharvest/DataHarvest-v0"
    if env_id in gym.registry:
        for checker in (False, True):
            env = gym.make(env_id, world=world, disable_env_checker=not checker)
            _env_steps_per_s(env, 2000)
            rate = max(_env_steps_per_s(env, n_steps, seed=r) for r in range(repeats))
            label = "default wrappers incl. env checker" if checker else "env checker disabled"
            report.add(f"env steps/s, gymnasium.make, reward=sampled ({label})", rate, "steps/s",
                       target=">= 20,000 steps/s", ok=rate >= 20_000)
            env.close()
    else:
        print(f"  ({env_id} is not registered: gymnasium.make not measured)")


def bench_los(report: Report, n: int, repeats: int) -> None:
    import numba

    from skyharvest.city import builtin_city
    from skyharvest.geometry import LosIndex

    city = builtin_city("eurecom-urban-600x800")
    idx = LosIndex(city)
    rng = np.random.default_rng(0)
    lx, ly = city.size
    a = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), np.full(n, 60.0)])
    b = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), np.zeros(n)])
    idx.los(a[:1000], b[:1000])  # JIT / cache load
    best, _ = best_of(lambda: idx.los(a, b), repeats)
    rate = n / best
    report.add(f"LoS segments/s, EURECOM, UAV at 60 m -> ground ({numba.get_num_threads()} threads)", rate,
               "segments/s", target=">= 1,000,000 segments/s", ok=rate >= 1e6, segments=n,
               los_fraction=float(idx.los(a, b).mean()))


def _world_for(city, nodes_xy, sc):
    """The paper's UAV, channel and radio over another city and node set (lattice over the whole map)."""
    from skyharvest.world import Lattice, World

    u = sc.uav
    known = np.zeros(len(nodes_xy), dtype=bool)
    known[0] = True
    return World(city, Lattice(tuple(u.start), tuple(u.end), u.step, city.size), u.altitude,
                 u.samples_per_step, u.battery, nodes_xy, known, sc.node_height, sc.channel, sc.radio)


def bench_scaling(report: Report, sc, repeats: int, quick: bool) -> list[dict]:
    from skyharvest.city import generate_city
    from skyharvest.geometry import LosIndex

    rng = np.random.default_rng(1)
    rows = []
    areas = (1, 4) if quick else (1, 4, 16)
    for k in areas:
        s = float(np.sqrt(k))
        city = generate_city((PAPER_SIZE[0] * s, PAPER_SIZE[1] * s), seed=k)
        nodes = random_nodes(city, 6, rng)
        rows.append(("area", k, city, nodes))
    city1 = generate_city(PAPER_SIZE, seed=1)
    for n in (6, 60) if quick else (6, 60, 600):
        rows.append(("nodes", n, city1, random_nodes(city1, n, rng)))
    out = []
    for kind, k, city, nodes in rows:
        reps = repeats if (kind == "area" and k < 16) or (kind == "nodes" and k < 600) else max(1, repeats - 1)
        world = _world_for(city, nodes, sc)
        best, _ = best_of(lambda: _world_for(city, nodes, sc), reps)
        index_s, _ = best_of(lambda: LosIndex(city), reps)
        label = f"{k}x area ({city.size[0]:.0f}x{city.size[1]:.0f} m), {len(nodes)} nodes" if kind == "area" \
            else f"1x area, {k} nodes"
        row = report.add(f"scaling: world build (LosIndex + tables), {label}", best, "s", kind=kind, factor=k,
                         buildings=int(len(city.boxes)), lattice_points=int(world.lattice.n),
                         sample_points=int(len(world.points_xy)), nodes=int(len(nodes)),
                         links=int(len(world.points_xy) * len(nodes)), los_index_build_s=index_s)
        out.append(row)
    return out


# ---------------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results JSON (replaced atomically)")
    ap.add_argument("--quick", action="store_true", help="fewer repeats and smaller sizes (a smoke run)")
    args = ap.parse_args(argv)

    import numba

    import skyharvest

    t_all = time.perf_counter()
    repeats = 2 if args.quick else 5
    report = Report()
    print(f"skyharvest {skyharvest.__version__}: {os.cpu_count()} CPUs, numba {numba.__version__} "
          f"({numba.get_num_threads()} threads), numpy {np.__version__}, Python {platform.python_version()}")
    print("world building (paper scenario)")
    if not args.quick:
        bench_fresh_process(report)
    sc, world = bench_paper(report, repeats)
    print("DP optimum")
    bench_dp(report, world, repeats)
    print("environment")
    bench_env(report, world, 20_000 if args.quick else 100_000, 2 if args.quick else 3)
    print("line of sight")
    bench_los(report, 500_000 if args.quick else 2_000_000, repeats)
    print("scaling")
    bench_scaling(report, sc, 2 if args.quick else 3, args.quick)
    total = time.perf_counter() - t_all

    md = report.markdown()
    print()
    print(md)
    print(f"\n(total benchmark time {total:.1f} s)")
    result = {
        **harness.header("core", argv, machine_extra={
            "numba_threads": numba.get_num_threads(), "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__,
            "skyharvest": skyharvest.__version__}, versions_extra={"numba": numba.__version__}),
        "quick": args.quick,
        "timing": "time.perf_counter, best of repeats",
        "total_seconds": total,
        "results": report.rows,
        "markdown": md,
    }
    harness.write_json(args.out, result, overwrite=True)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
