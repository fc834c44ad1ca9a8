"""Pure summaries for benchmarks/generalization.py: lists of run dicts in, plain dicts out (no I/O, no skyharvest).

A *run dict* is what ``experiments.report.load_runs`` returns (``runs/<id>.json``): ``curve`` is a list of
``{"real_episodes": e, "score": s, ...}`` (e = 1, 2, ... in order; the method's per-episode ``info`` keys,
e.g. ``sim_gap`` / ``sim_converged`` for model-aided DQN, are merged into each entry), plus ``run`` (an id
such as ``s0_004/seed1``; else ``run_id``). A *localization row* holds parallel lists ``errors_m`` and
``radius90_m`` (one entry per unknown-node estimate) and optionally ``scenario`` and ``seed``.

Definitions (tests/test_bench_summary.py checks each on hand-made runs):

- for good (``for_good``): the smallest e with score >= 0.95 at e and at every later evaluation; None if
  the last evaluation is below 0.95. ``for good within N``: for_good is not None and <= N. A run of E
  episodes can only show e <= E, so "within 10" needs runs of at least 10 episodes to mean anything.
- relapse (``relapse``): after the *first* evaluation with score >= 0.95, the lowest score at any later
  evaluation; None if the run never reaches 0.95 or reaches it first at its last evaluation (nothing after).
  A curve 0.96, 0.89, 0.97 has for_good 3 and relapse 0.89.
- simulated convergence (``sim_convergence``): entry e's ``sim_converged`` says whether, after real flight
  e's learning and simulated training, the greedy flight in the learned world was within tolerance of that
  world's DP optimum, i.e. the state before real flight e + 1 (for e = E, before the scored final flight).
  Entries without a boolean ``sim_converged`` are not counted; no such entry at all gives rate None.
- calibration (``calibration``): coverage = fraction of estimates with error_m <= radius90_m; gross =
  estimates with error_m > 3 radius90_m + 5 m; over the estimates that have both numbers.
"""

from __future__ import annotations

import math
import statistics

THRESHOLD = 0.95
RELAPSE_FLOOR = 0.90
GROSS_FACTOR, GROSS_OFFSET_M = 3.0, 5.0

# Targets of the summary table (the benchmark stores them in its JSON beside the older ones).
TARGETS = {
    "dp_for_good_within_3_rate": 0.97, "ma_for_good_within_3_rate": 0.90, "ma_for_good_within_10_rate": 0.97,
    "relapse_floor": RELAPSE_FLOOR, "relapse_runs_below_90": 0, "sim_converged_rate": 0.99,
    "radius90_coverage": [0.85, 0.95], "radius90_gross": 0, "radius90_median_m": 10.0,
}
WINDOWS = {"model-aided-dp": (3,), "model-aided": (3, 10)}  # for-good windows reported per method


def run_id(run: dict) -> str:
    if "run" in run:
        return str(run["run"])
    if "run_id" in run:
        return str(run["run_id"])
    return f"{run.get('scenario_arg', run.get('scenario', '?'))}/seed{run.get('seed', '?')}"


def _episodes(run: dict) -> list[tuple[int, float]]:
    return [(int(c.get("real_episodes", i + 1)), float(c["score"])) for i, c in enumerate(run["curve"])]


def for_good(run: dict, threshold: float = THRESHOLD) -> int | None:
    """Smallest e with score >= threshold at e and at every later evaluation (as agents.evaluate)."""
    e_star = None
    for e, s in reversed(_episodes(run)):
        if s >= threshold:
            e_star = e
        else:
            break
    return e_star


def first_reached(run: dict, threshold: float = THRESHOLD) -> int | None:
    return next((e for e, s in _episodes(run) if s >= threshold), None)


def relapse(run: dict, threshold: float = THRESHOLD) -> float | None:
    """Lowest score after the first evaluation at >= threshold (None: never reached, or nothing after it)."""
    eps = _episodes(run)
    first = next((i for i, (_, s) in enumerate(eps) if s >= threshold), None)
    if first is None or first == len(eps) - 1:
        return None
    return min(s for _, s in eps[first + 1:])


def for_good_within(runs: list[dict], windows, threshold: float = THRESHOLD) -> dict:
    """Per window N: the rate of runs at >= threshold for good within N real episodes, and the others' ids."""
    out = {}
    fg = [(run_id(r), for_good(r, threshold)) for r in runs]
    for n in windows:
        ok = [e is not None and e <= n for _, e in fg]
        out[str(n)] = {"rate": sum(ok) / len(ok) if ok else None, "runs_ok": int(sum(ok)), "runs": len(ok),
                       "failures": sorted(rid for (rid, _), o in zip(fg, ok) if not o)}
    return out


def relapse_summary(runs: list[dict], threshold: float = THRESHOLD, floor: float = RELAPSE_FLOOR) -> dict:
    """The deepest relapse over the runs, how many relapse below threshold and below floor, the worst run."""
    per = {run_id(r): relapse(r, threshold) for r in runs}
    seen = {k: v for k, v in per.items() if v is not None}
    worst = min(seen, key=lambda k: (seen[k], k)) if seen else None
    return {
        "deepest": seen[worst] if worst is not None else None, "deepest_run": worst,
        "runs_below_95": sum(v < threshold for v in seen.values()),
        "runs_below_90": sum(v < floor for v in seen.values()),
        "runs_reached": sum(first_reached(r, threshold) is not None for r in runs),
        "runs_with_later_evaluations": len(seen), "runs": len(runs),
        "relapsed": sorted(k for k, v in seen.items() if v < threshold),
    }


def sim_convergence(runs: list[dict]) -> dict:
    """Fraction of simulated trainings (one per real flight) that ended within tolerance; the failures."""
    n, ok, failed, gaps, with_keys = 0, 0, [], [], 0
    for r in runs:
        has = False
        for i, c in enumerate(r["curve"]):
            conv = c.get("sim_converged")
            gap = c.get("sim_gap")
            if isinstance(gap, (int, float)) and not isinstance(gap, bool) and math.isfinite(gap):
                gaps.append(float(gap))
            if not isinstance(conv, bool):
                continue
            has = True
            n += 1
            ok += conv
            if not conv:
                failed.append({"run": run_id(r), "real_episodes": int(c.get("real_episodes", i + 1)),
                               "sim_gap": gap if isinstance(gap, (int, float)) else None})
        with_keys += has
    return {"rate": ok / n if n else None, "episodes": n, "converged": ok, "runs_with_keys": with_keys,
            "runs": len(runs), "sim_gap_max": max(gaps) if gaps else None,
            "sim_gap_median": statistics.median(gaps) if gaps else None,
            "failed": sorted(failed, key=lambda f: (f["run"], f["real_episodes"]))}


def _num(v) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def calibration(rows: list[dict]) -> dict:
    """Coverage of radius90_m, gross misses (error > 3 r90 + 5 m), the radii's median, over localization rows."""
    pairs, missing, gross = [], 0, []
    for row in rows:
        errors = row.get("errors_m") or []
        radii = row.get("radius90_m") or [None] * len(errors)
        for i, err in enumerate(errors):
            e, r = _num(err), _num(radii[i]) if i < len(radii) else None
            if e is None or r is None:
                missing += 1
                continue
            pairs.append((e, r))
            if e > GROSS_FACTOR * r + GROSS_OFFSET_M:
                gross.append({"scenario": row.get("scenario"), "seed": row.get("seed"), "estimate": i,
                              "error_m": e, "radius90_m": r})
    if not pairs:
        return {"available": False, "estimates": 0, "missing_radius": missing, "coverage": None, "covered": 0,
                "gross": None, "gross_estimates": [], "radius90_median_m": None, "radius90_p90_m": None}
    radii = sorted(r for _, r in pairs)
    covered = sum(e <= r for e, r in pairs)
    return {"available": True, "estimates": len(pairs), "missing_radius": missing,
            "coverage": covered / len(pairs), "covered": covered, "gross": len(gross), "gross_estimates": gross,
            "radius90_median_m": statistics.median(radii),
            "radius90_p90_m": radii[min(len(radii) - 1, math.ceil(0.9 * len(radii)) - 1)]}


def run_final_estimates(runs: list[dict]) -> list[dict]:
    """Localization rows from the runs' final estimates: ``localization_error_m`` (unknown nodes) with a
    ``radius90_m`` list from the last curve entry or the run itself, when the run result holds one."""
    rows = []
    for r in runs:
        err = r.get("localization_error_m")
        if not err:
            continue
        last = r["curve"][-1] if r.get("curve") else {}
        radius = last.get("radius90_m", r.get("radius90_m"))
        rows.append({"scenario": r.get("scenario_stem", r.get("scenario_arg")), "seed": r.get("seed"), "run": run_id(r),
                     "errors_m": list(err), "radius90_m": list(radius) if isinstance(radius, list) else None})
    return rows


def method_extras(method: str, runs: list[dict]) -> dict:
    """Every new per-method number of the benchmark (added beside the older keys of its method summary)."""
    out = {"for_good_within": for_good_within(runs, WINDOWS.get(method, (3,))), "relapse": relapse_summary(runs),
           "final_calibration": calibration(run_final_estimates(runs))}
    if method == "model-aided":
        out["sim"] = sim_convergence(runs)
    return out


def _pct(v) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def _met(ok) -> str:
    return "n/a" if ok is None else ("yes" if ok else "**NO**")


def target_rows(methods: dict, localization: dict | None, targets: dict = TARGETS) -> list[tuple[str, str, str]]:
    """(target, measured, met) rows for one block (``methods``: method -> summary with ``method_extras``)."""
    rows = []
    labels = {"model-aided-dp": "planning", "model-aided": "model-aided DQN"}
    for m in ("model-aided-dp", "model-aided"):
        s = methods.get(m)
        if not s:
            continue
        name = labels[m]
        key = "dp" if m == "model-aided-dp" else "ma"
        for n, w in s["for_good_within"].items():
            t = targets.get(f"{key}_for_good_within_{n}_rate")
            if t is None:
                continue
            rows.append((f"{name}: >= 0.95 for good within {n} real episodes in >= {t:.0%} of runs",
                         f"{_pct(w['rate'])} ({w['runs_ok']}/{w['runs']})" + (
                             f"; not: {', '.join(w['failures'][:6])}{' ...' if len(w['failures']) > 6 else ''}"
                             if w["failures"] else ""),
                         _met(None if w["rate"] is None else w["rate"] >= t)))
        rl = s["relapse"]
        floor = targets["relapse_floor"]
        measured = ("no run with an evaluation after first reaching 0.95" if rl["deepest"] is None else
                    f"deepest {rl['deepest']:.3f} ({rl['deepest_run']}); runs below 0.95: {rl['runs_below_95']}, "
                    f"below {floor:.2f}: {rl['runs_below_90']} (of {rl['runs_with_later_evaluations']})")
        rows.append((f"{name}: no run below {floor:.2f} after first reaching 0.95", measured,
                     _met(None if rl["deepest"] is None else rl["deepest"] >= floor)))
        if m == "model-aided":
            sim = s["sim"]
            t = targets["sim_converged_rate"]
            measured = ("not recorded (no sim_converged in the runs' episodes)" if sim["rate"] is None else
                        f"{_pct(sim['rate'])} ({sim['converged']}/{sim['episodes']} episodes, "
                        f"{sim['runs_with_keys']}/{sim['runs']} runs)" + (
                            "; failed: " + ", ".join(f"{f['run']}@{f['real_episodes']}" for f in sim["failed"][:6])
                            + (" ..." if len(sim["failed"]) > 6 else "") if sim["failed"] else ""))
            rows.append((f"{name}: learned-world greedy flight within tolerance before >= {t:.0%} of real flights",
                         measured, _met(None if sim["rate"] is None else sim["rate"] >= t)))
    if localization is not None:
        rows += calibration_rows(localization, "localization (5 random flights)", targets)
    for m in ("model-aided-dp", "model-aided"):
        s = methods.get(m)
        if s and s["final_calibration"]["available"]:
            rows += calibration_rows(s["final_calibration"], f"{labels[m]} final estimates", targets)
    return rows


def calibration_rows(cal: dict, what: str, targets: dict = TARGETS) -> list[tuple[str, str, str]]:
    lo, hi = targets["radius90_coverage"]
    if not cal["available"]:
        return [(f"{what}: radius90 coverage in [{lo:.0%}, {hi:.0%}]",
                 f"not available (no radius90_m on {cal['missing_radius']} estimates)", "n/a")]
    return [
        (f"{what}: radius90 coverage in [{lo:.0%}, {hi:.0%}]",
         f"{_pct(cal['coverage'])} ({cal['covered']}/{cal['estimates']})", _met(lo <= cal["coverage"] <= hi)),
        (f"{what}: estimates with error > 3 x radius90 + 5 m: {targets['radius90_gross']}", f"{cal['gross']}",
         _met(cal["gross"] <= targets["radius90_gross"])),
        (f"{what}: median radius90 <= {targets['radius90_median_m']:g} m", f"{cal['radius90_median_m']:.2f} m",
         _met(cal["radius90_median_m"] <= targets["radius90_median_m"])),
    ]


def markdown_table(rows: list[tuple[str, str, str]]) -> str:
    lines = ["| target | measured | met |", "|---|---|---|"]
    lines += [f"| {t} | {m} | {ok} |" for t, m, ok in rows]
    return "\n".join(lines) + "\n"
