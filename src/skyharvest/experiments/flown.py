"""What the real flights collected, for the report: per run, the cumulative data of its first n real flights
over n x the optimum, and its complement, the regret (docs/model.md section 8); per method a table and a
figure over every scenario and seed.

Every real flight costs a battery, a pilot and a permit, so what it collects counts beside the score of
the greedy flight after it. A run's cumulative after n flights is the sum of its curve's
``flown_expected_data`` over episodes 1..n divided by n x its optimum; runs of several scenarios are
comparable because each is over its own optimum. Summaries written before flights were scored carry no
flown data: they are left out of these columns, with a note.

A fleet run's curve (docs/model.md section 15) is read the same way: each flight is the joint flight of all
its UAVs (``flown_expected_data``: the fleet's expected data), and its optimum is the best-known joint plan.
"""

from __future__ import annotations

import numpy as np

from ..agents import registry

HORIZONS = (1, 5)  # N of the table's columns: the first flight, and the first five


def has_flown(run: dict) -> bool:
    """Whether the summary stores its flown flights (``check_run_summary``: every point or none)."""
    return "flown_score" in run["curve"][0]


def cumulative(run: dict) -> np.ndarray:
    """``[n - 1]``: the expected data of flights 1..n over n x the optimum."""
    data = np.array([c["flown_expected_data"] for c in run["curve"]], dtype=float)
    return np.cumsum(data) / (np.arange(1, len(data) + 1) * float(run["optimum"]))


def flown_frame(runs: list[dict], order: list[str]):
    """One row per method of ``order`` (the report's), over every run with flown data: the first flight's flown
    score (median, IQR) and, for each N of ``HORIZONS``, the cumulative over the first N flights (mean,
    IQR, and the regret 1 - mean); a run shorter than N counts all its flights (``cumulative{N}_flights_min``
    says so). A method without flown data gets a row of missing values."""
    import pandas as pd

    rows = []
    for method in order:
        rs = [r for r in runs if r["method"] == method and has_flown(r)]
        row = {"method": method, "runs": len(rs)}
        first = np.array([r["curve"][0]["flown_score"] for r in rs], dtype=float)
        row.update(_spread("first_flown_score", first, "median"))
        for n in HORIZONS:
            cums = [cumulative(r) for r in rs]
            used = np.array([min(n, len(c)) for c in cums], dtype=float)
            vals = np.array([c[int(k) - 1] for c, k in zip(cums, used)], dtype=float)
            row.update(_spread(f"cumulative{n}", vals, "mean"))
            row[f"regret{n}_mean"] = 1.0 - row[f"cumulative{n}_mean"]
            row[f"cumulative{n}_flights_min"] = float(used.min()) if rs else np.nan
            row[f"cumulative{n}_flights_max"] = float(used.max()) if rs else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def _spread(name: str, vals: np.ndarray, stat: str) -> dict:
    """``{name}_{stat}`` (median or mean) and the quartiles of ``vals``; missing values for no runs."""
    if not len(vals):
        return {f"{name}_{stat}": np.nan, f"{name}_q25": np.nan, f"{name}_q75": np.nan}
    centre = np.median(vals) if stat == "median" else np.mean(vals)
    return {f"{name}_{stat}": float(centre), f"{name}_q25": float(np.percentile(vals, 25)),
            f"{name}_q75": float(np.percentile(vals, 75))}


def flown_markdown(frame, runs: list[dict]) -> tuple[str, list[str]]:
    """The markdown section of ``flown_frame`` (with a note per column that counts runs shorter than its N),
    and the notes on the summaries left out, for the caller's notes."""
    def cell(r, name, stat):
        x = r[f"{name}_{stat}"]
        return "—" if np.isnan(x) else f"{x:.3f} [{r[f'{name}_q25']:.3f}–{r[f'{name}_q75']:.3f}]"

    head = " | ".join(f"cumulative, N = {n} (mean [IQR]) | regret, N = {n}" for n in HORIZONS)
    lines = ["", "### What the real flights collected", "",
             "Per run, the expected data (in the true world) of the flights flown in real episodes 1..N over "
             "N x the optimum; over every scenario and seed; regret = 1 − cumulative." + _fleet_sentence(runs), "",
             f"| method | runs | first flight flown score (median [IQR]) | {head} |",
             "|---|---:|---:|" + "---:|---:|" * len(HORIZONS)]
    short = []
    for r in frame.to_dict("records"):
        cells = [cell(r, "first_flown_score", "median")]
        for n in HORIZONS:
            c = cell(r, f"cumulative{n}", "mean")
            lo, hi = r[f"cumulative{n}_flights_min"], r[f"cumulative{n}_flights_max"]
            if not np.isnan(lo) and lo < n:
                span = f"{lo:.0f}" if lo == hi else f"{lo:.0f}–{hi:.0f}"
                c += f" (N = {span})"
                short.append(f"{registry.label(r['method'])}: runs shorter than {n} real flights count all their "
                             f"flights (N = {span})")
            reg = r[f"regret{n}_mean"]
            cells += [c, "—" if np.isnan(reg) else f"{reg:.3f}"]
        lines.append(f"| {registry.label(r['method'])} | {r['runs']} | " + " | ".join(cells) + " |")
    old = [r["run_id"] for r in runs if not has_flown(r)]
    notes = []
    if old:
        shown = ", ".join(f"runs/{i}.json" for i in old[:3]) + (f" and {len(old) - 3} more" if len(old) > 3 else "")
        notes.append(f"{len(old)} run summar{'y' if len(old) == 1 else 'ies'} without flown flights (written by an "
                     f"older version) left out of the flown columns and cumulative_data.png: {shown}")
    lines += [""] + [f"Note: {n}." for n in short]
    return "\n".join(lines).rstrip("\n") + "\n", notes


def _fleet_sentence(runs: list[dict]) -> str:
    """What a flight and the optimum are for the fleet runs among ``runs`` (empty if there are none)."""
    if not any(r.get("fleet") is True for r in runs):
        return ""
    return (" For a fleet a flight is the joint flight of all its UAVs, and the optimum is the best-known joint "
            "plan (exact only where the fleet table says so).")


def figure_cumulative(runs: list[dict], order: list[str]):
    """Cumulative flown data over n x the optimum against real flights n, median and IQR band per method of
    ``order`` over every run with flown data (at n, the runs with at least n flights)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in runs if has_flown(r)]
    fig, ax = plt.subplots(figsize=(7, 4.4))
    longest = 1
    for method in order:
        cums = [cumulative(r) for r in runs if r["method"] == method]
        if not cums:
            continue
        e = max(len(c) for c in cums)
        longest = max(longest, e)
        x = np.arange(1, e + 1)
        at = [np.array([c[n - 1] for c in cums if len(c) >= n]) for n in x]
        med = np.array([np.median(v) for v in at])
        q1, q3 = (np.array([np.percentile(v, q) for v in at]) for q in (25, 75))
        c = registry.color(method)
        ax.plot(x, med, color=c, lw=2, marker="o" if e <= 20 else None, ms=3,
                label=f"{registry.label(method)} ({len(cums)} run{'s' if len(cums) > 1 else ''})")
        ax.fill_between(x, q1, q3, color=c, alpha=0.2, lw=0)
    kinds = {r.get("fleet") is True for r in runs}  # a fleet's optimum is its best-known joint plan
    ref = ("optimum (DP)" if True not in kinds else "best-known joint plan" if kinds == {True}
           else "optimum (DP) / best-known joint plan (fleets)")
    ax.axhline(1.0, color="k", ls="--", lw=1.2, label=f"{ref} every flight")
    ax.axhline(0.95, color="gray", ls=":", lw=1, label="95 %")
    if longest > 20:
        ax.set_xscale("log")
    else:
        from matplotlib.ticker import MaxNLocator

        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("real flights n")
    ax.set_ylabel("cumulative flown data / (n x optimum)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right", framealpha=0.9)
    ax.set_title("What the real flights collected (median and IQR over seeds and scenarios)", fontsize=10)
    fig.tight_layout()
    return fig
