"""Figures and tables from a sweep directory: the paper's Fig. 1 and Fig. 2, localization, a table, and what
the real flights collected (``flown``: first-flight flown score, cumulative data and regret, a figure).

Everything is read from ``runs/*.json`` (one file per finished run), so a report can be made while a
sweep is still running, and the same files load straight into pandas (``load_runs``, ``curves_frame``).
Every file is checked first (``records``): one that is not a valid run summary or error record stops the
report with one line naming the file and the field (a summary of the sweep is redone by running the sweep
again). Outputs go to ``DIR/report/`` (or ``report_dir``), each written atomically under a safe name made
from the scenario's file name; the default report folder must lie inside the sweep folder.

Fig. 2 is drawn from the inputs the run summary stores (``figure``: city, nodes, flown positions), so the
report never loads the scenario a summary names. A summary written before those inputs were stored still
reports (tables, Fig. 1, localization); its Fig. 2 is rebuilt only for a builtin scenario, otherwise it is
skipped with a note (in ``summary.md`` and in ``notes``), unless ``rebuild_figures`` asks to load the
scenario file the summary names (a folder you trust).

A fleet run (docs/model.md section 15) is scored over the best-known joint plan, which is the optimum only
where ``exact``: the table marks its rows (†) and lists every fleet scenario's best-known value, upper bound
and exactness (also columns of summary.csv and curves.csv, present only in a sweep with a fleet run); its
Fig. 2 draws each UAV's final trajectory in its own colour (``plotting.fleet_figure``).
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .._io import atomic_write_text
from ..agents import registry
from ..errors import SkyharvestError
from .flown import figure_cumulative, flown_frame, flown_markdown, has_flown
from .records import figure_inputs, load_error_record, load_run_summary, scenario_tag


def _order(methods) -> list[str]:
    """The registry's order, then the methods it does not know (runs of a method since removed) by name."""
    known = [m for m in registry.names() if m in methods]
    return known + sorted(set(methods) - set(known))


def load_runs(sweep_dir: str | Path) -> list[dict]:
    """Every run summary of ``runs/``, checked (``records.check_run_summary``)."""
    runs_dir = Path(sweep_dir) / "runs"
    if not runs_dir.is_dir():
        raise SkyharvestError(f"{sweep_dir}: not a sweep directory (no runs/ folder)")
    return [load_run_summary(p) for p in sorted(runs_dir.glob("*.json")) if not p.name.endswith(".error.json")]


def load_errors(sweep_dir: str | Path) -> list[dict]:
    return [load_error_record(p) for p in sorted((Path(sweep_dir) / "runs").glob("*.error.json"))]


def curves_frame(runs: list[dict]):
    """One row per (run, real episode): scenario, method, seed, real_episodes, score, expected_data, ...,
    flown_score (missing for a summary written before flights were scored)."""
    import pandas as pd

    rows = []
    for r in runs:
        for c in r["curve"]:
            err = c.get("localization_error_m")
            rows.append({"scenario": r["scenario_arg"], "method": r["method"], "seed": r["seed"],
                         "real_episodes": c["real_episodes"], "score": c["score"],
                         "expected_data": c["expected_data"], "optimum": r["optimum"],
                         "flown_score": c.get("flown_score", np.nan),
                         "localization_error_median_m": float(np.median(err)) if err else np.nan,
                         "localization_error_max_m": float(np.max(err)) if err else np.nan,
                         **_yardstick(r)})
    return _fleet_columns(pd.DataFrame(rows), runs, ("fleet", "upper_bound"))


def is_fleet(run: dict) -> bool:
    return run.get("fleet") is True


def _yardstick(run: dict) -> dict:
    """A run's fleet columns: what its scores are over (docs/model.md section 15); missing for one UAV."""
    if not is_fleet(run):
        return {"fleet": False, "uavs": np.nan, "best_expected_data": np.nan, "upper_bound": np.nan,
                "exact": np.nan}
    return {"fleet": True, "uavs": run["uavs"] if "uavs" in run else len(run["curve"][0]["actions"]),
            "best_expected_data": run["best_expected_data"], "upper_bound": run["upper_bound"],
            "exact": run["exact"]}


def _fleet_columns(frame, runs: list[dict], keep: tuple):
    """``frame`` with the fleet columns of ``keep`` where a run is a fleet's, without any where none is."""
    drop = [k for k in ("fleet", "uavs", "best_expected_data", "upper_bound", "exact")
            if k in frame.columns and (k not in keep or not any(is_fleet(r) for r in runs))]
    return frame.drop(columns=drop)


def summary_frame(runs: list[dict]):
    """One row per (scenario, method): runs, real episodes to 95 % and final scores (medians, IQR)."""
    import pandas as pd

    rows = []
    order = registry.names()
    key = lambda r: (r["scenario_arg"], order.index(r["method"]) if r["method"] in order else 99)  # noqa: E731
    groups: dict[tuple, list[dict]] = {}
    for r in sorted(runs, key=key):
        groups.setdefault((r["scenario_arg"], r["method"]), []).append(r)
    for (scenario, method), rs in groups.items():
        to95 = np.array([np.nan if r["real_episodes_to_95"] is None else r["real_episodes_to_95"] for r in rs])
        final = np.array([r["curve"][-1]["score"] for r in rs])
        reached = np.isfinite(to95)
        q = lambda a, p: float(np.nanpercentile(a, p)) if np.isfinite(a).any() else np.nan  # noqa: E731
        loc = [np.median(r["localization_error_m"]) for r in rs if r.get("localization_error_m")]
        rows.append({
            "scenario": scenario, "method": method, "runs": len(rs),
            "real_episodes": int(max(len(r["curve"]) for r in rs)),
            "reached_95": int(reached.sum()),
            # Runs that never reach 95 % count as "more than E": the median is over all runs.
            "to95_median": _median_censored(to95, max(len(r["curve"]) for r in rs)),
            "to95_q25": q(to95, 25), "to95_q75": q(to95, 75),
            "final_score_median": float(np.median(final)), "final_score_q25": float(np.percentile(final, 25)),
            "final_score_q75": float(np.percentile(final, 75)), "final_score_min": float(final.min()),
            "final_localization_error_median_m": float(np.median(loc)) if loc else np.nan,
            "seconds_median": float(np.median([r["seconds"] for r in rs])),
            **_yardstick(min(rs, key=lambda r: r["seed"])),  # one yardstick per scenario: best_plan is seedless
        })
    return _fleet_columns(pd.DataFrame(rows), runs, ("fleet", "uavs", "best_expected_data", "upper_bound", "exact"))


def _median_censored(to95: np.ndarray, horizon: int) -> float:
    """Median with never-reached runs placed beyond the horizon; inf if most never reached 95 %."""
    vals = np.where(np.isfinite(to95), to95, np.inf)
    med = float(np.median(vals)) if len(vals) else np.nan
    return med


def markdown_table(summary) -> str:
    def fmt(x, digits=0):
        if x is None or (isinstance(x, float) and np.isnan(x)):
            return "—"
        if np.isinf(x):
            return "not reached"
        return f"{x:.{digits}f}"

    lines = ["| scenario | method | runs | real episodes to 95 % (median [IQR]) | reached | "
             "final score (median [IQR]) | final loc. error (m) | time/run (s) |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    fleets = {}
    for r in summary.to_dict("records"):
        iqr = f" [{fmt(r['to95_q25'])}–{fmt(r['to95_q75'])}]" if np.isfinite(r["to95_q25"]) else ""
        mark = ""
        if r.get("fleet") is True:
            fleets.setdefault(r["scenario"], r)
            mark = " †"
        lines.append(
            f"| {r['scenario']} | {registry.label(r['method'])} | {r['runs']} | "
            f"{fmt(r['to95_median'])}{iqr} | {r['reached_95']}/{r['runs']} | "
            f"{r['final_score_median']:.3f} [{r['final_score_q25']:.3f}–{r['final_score_q75']:.3f}]{mark} | "
            f"{fmt(r['final_localization_error_median_m'], 2)} | {fmt(r['seconds_median'], 1)} |")
    return "\n".join(lines) + "\n" + fleet_markdown(fleets)


def fleet_markdown(fleets: dict) -> str:
    """The note and the yardstick table of the fleet scenarios (``{scenario: summary row}``); empty if none."""
    if not fleets:
        return ""
    lines = ["", "† Fleet scenario (docs/model.md section 15): the score is the joint flight's expected data over "
             "the best-known joint plan, which is the optimum only where exact is yes (elsewhere a score above 1 "
             "is possible, up to upper bound / best-known); episodes to 95 % are over the same plan.", "",
             "| fleet scenario | UAVs | best-known joint plan [bits/s/Hz] | upper bound [bits/s/Hz] | exact |",
             "|---|---:|---:|---:|---|"]
    for scenario, r in fleets.items():
        lines.append(f"| {scenario} | {int(r['uavs'])} | {r['best_expected_data']:.4f} | {r['upper_bound']:.4f} | "
                     f"{'yes' if r['exact'] else 'no'} |")
    return "\n".join(lines) + "\n"


def figure_curves(curves, scenario: str):
    """Fig. 1: collected data against real episodes (log x), median and IQR band per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = curves[curves["scenario"] == scenario]
    opt = float(df["optimum"].iloc[0])
    fleet = "fleet" in df.columns and bool(df["fleet"].iloc[0])
    bound = float(df["upper_bound"].iloc[0]) if fleet else opt
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    for ax, col, scale in ((axes[0], "score", 1.0), (axes[1], "expected_data", 1.0)):
        for method in _order(set(df["method"])):
            g = df[df["method"] == method].groupby("real_episodes")[col]
            x = np.array(sorted(g.groups))
            med, q1, q3 = g.median().loc[x], g.quantile(0.25).loc[x], g.quantile(0.75).loc[x]
            c = registry.color(method)
            n = df[df["method"] == method]["seed"].nunique()
            ax.plot(x, med * scale, color=c, lw=2, label=f"{registry.label(method)} (n={n})")
            ax.fill_between(x, q1 * scale, q3 * scale, color=c, alpha=0.2, lw=0)
        ref = 1.0 if col == "score" else opt
        what = "best-known joint plan" if fleet else "optimum"
        name = ("optimum (DP)" if not fleet else "best-known joint plan"
                + (" (exact optimum)" if bound <= opt * (1 + 1e-9) else ""))
        ax.axhline(ref, color="k", ls="--", lw=1.2, label=name)
        if bound > opt * (1 + 1e-9):  # a fleet whose plan is not proven optimal: where the optimum may lie
            ax.axhline(bound / opt if col == "score" else bound, color="k", ls="-.", lw=1, label="upper bound")
        if col == "score":
            ax.axhline(0.95, color="gray", ls=":", lw=1, label=f"95 % of {what}")
        ax.set_xscale("log")
        ax.set_xlabel("real-world episodes")
        ax.set_ylabel(f"score (expected data / {what})" if col == "score" else "expected collected data [bits/s/Hz]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"{scenario}: collected data vs real episodes (median and interquartile band over seeds)")
    fig.tight_layout()
    return fig


def figure_localization(curves, scenario: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = curves[(curves["scenario"] == scenario) & curves["localization_error_median_m"].notna()]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for method in _order(set(df["method"])):
        g = df[df["method"] == method].groupby("real_episodes")
        x = np.array(sorted(g.groups))
        med = g["localization_error_median_m"].median().loc[x]
        q1 = g["localization_error_median_m"].quantile(0.25).loc[x]
        q3 = g["localization_error_median_m"].quantile(0.75).loc[x]
        worst = g["localization_error_max_m"].max().loc[x]
        c = registry.color(method)
        ax.plot(x, med, color=c, lw=2, label=f"{registry.label(method)}: median over nodes")
        ax.fill_between(x, q1, q3, color=c, alpha=0.2, lw=0)
        ax.plot(x, worst, color=c, lw=1, ls="--", label=f"{registry.label(method)}: worst node")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("real-world episodes")
    ax.set_ylabel("localization error of unknown nodes [m]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"{scenario}: localization error (median and IQR over seeds)")
    fig.tight_layout()
    return fig


def figure_trajectory(run: dict):
    """Fig. 2: the final flight of a run with estimated vs true nodes, from the run's ``figure`` inputs; for a
    fleet, every UAV's final trajectory in its own colour (``plotting.fleet_figure``)."""
    from ..city import City
    from ..plotting import fleet_figure, world_figure

    f = run["figure"]
    world = SimpleNamespace(city=City("city", tuple(f["city_size"]), np.array(f["city_boxes"], float)),
                            nodes_xy=np.array(f["nodes_xy"], float), known=np.array(f["known"], bool),
                            name=run.get("scenario_arg", "world"))
    est = np.array(run["estimated_positions"]) if run.get("estimated_positions") else None
    c = run["curve"][-1]
    title = (f"{registry.label(run['method'])}, seed {run['seed']}: after "
             f"{c['real_episodes']} real episodes, score {c['score']:.3f}")
    if not is_fleet(run):
        return world_figure(world, np.array(f["trajectory"], float), estimates=est, title=title)
    # the fleet as fleet_figure reads it, from the stored inputs alone: one world per UAV at its altitude
    fleet = SimpleNamespace(worlds=[SimpleNamespace(**vars(world), altitude=a) for a in f["altitudes"]])
    title = (f"{registry.label(run['method'])}\nseed {run['seed']}: after {c['real_episodes']} real episodes, "
             f"score {c['score']:.3f} of the best-known joint plan")
    return fleet_figure(fleet, [np.array(t, float) for t in f["trajectories"]], estimates=est, title=title)


def _with_figure(run: dict, path_hint: str, rebuild: bool = False) -> dict | str:
    """``run`` with its figure inputs, or why not. An older summary without them gets them for a builtin
    scenario (a bounded rebuild of a packaged file), or with ``rebuild`` from the file it names."""
    if run.get("figure") is not None:
        return run
    from ..scenario import BUILTIN_SCENARIOS, load_scenario, resolve_scenario_path

    name = run["scenario_arg"]
    if name not in BUILTIN_SCENARIOS or resolve_scenario_path(name) is not None:
        if not rebuild:
            return "its scenario is not builtin (rebuild_figures loads it)"
        try:
            scenario = load_scenario(name)
        except SkyharvestError as exc:
            return f"its scenario could not be loaded ({exc})"
    else:
        scenario = load_scenario(name)
    if run.get("estimated_positions") and len(run["estimated_positions"]) != len(scenario.nodes_xy):
        raise SkyharvestError(f"{path_hint}: estimated_positions: must hold one position per node of {name}")
    try:
        return {**run, "figure": figure_inputs(scenario, run["curve"][-1]["actions"])}
    except SkyharvestError:
        raise SkyharvestError(f"{path_hint}: curve[-1].actions: the flight leaves the lattice of {name}") from None


def _report_folder(sweep_dir: Path, report_dir) -> Path:
    if report_dir is not None:
        return Path(report_dir)  # the caller's choice
    out = sweep_dir / "report"
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise SkyharvestError(f"{out}: not a folder of the sweep (a report writes only inside it)")
    return out


def make_report(sweep_dir: str | Path, report_dir: str | Path | None = None, notes: list | None = None,
                rebuild_figures: bool = False) -> dict:
    """Write every figure and table; returns the paths written. Figures that cannot be drawn are skipped
    with a line appended to ``notes`` (if given) and to ``summary.md``. ``rebuild_figures``: draw Fig. 2
    of older summaries by loading the scenario file they name (only for a folder you trust: the file may
    be anything, and slow)."""
    from ..plotting import save_figure

    sweep_dir = Path(sweep_dir)
    runs = load_runs(sweep_dir)
    if not runs:
        raise SkyharvestError(f"{sweep_dir}: no finished runs to report on")
    errors = load_errors(sweep_dir)
    tags: dict[str, str] = {}
    for r in runs:
        tag = scenario_tag(r["scenario_arg"])
        if tags.setdefault(tag, r["scenario_arg"]) != r["scenario_arg"]:
            raise SkyharvestError(f"{sweep_dir}/runs/{r['run_id']}.json: scenario_arg: {r['scenario_arg']!r} and "
                                  f"{tags[tag]!r} share the name {tag!r}; report them from separate sweeps")
    out = _report_folder(sweep_dir, report_dir)
    out.mkdir(parents=True, exist_ok=True)
    curves, summary = curves_frame(runs), summary_frame(runs)
    written, skipped = {}, []
    figures = []
    for scenario in sorted(set(curves["scenario"])):
        model_runs = [r for r in runs if r["scenario_arg"] == scenario and r.get("estimated_positions")]
        if not model_runs:  # a fleet's trajectories are worth drawing without estimates too
            model_runs = [r for r in runs if r["scenario_arg"] == scenario and is_fleet(r)]
        if model_runs:
            pick = next((r for r in model_runs if r["method"] in ("model-aided", "fleet-model-aided-dp")),
                        model_runs[0])
            first = sorted((r for r in model_runs if r["method"] == pick["method"]), key=lambda r: r["seed"])[0]
            run = _with_figure(first, f"{sweep_dir}/runs/{first['run_id']}.json", rebuild_figures)
            if isinstance(run, str):
                skipped.append(f"Fig. 2 of {scenario_tag(scenario)} not drawn: runs/{first['run_id']}.json "
                               f"has no figure inputs (written by an older version) and {run}")
                run = None
            figures.append((scenario, run))
        else:
            figures.append((scenario, None))
    atomic_write_text(out / "curves.csv", curves.to_csv(index=False), overwrite=True)
    atomic_write_text(out / "summary.csv", summary.to_csv(index=False), overwrite=True)
    order = _order({r["method"] for r in runs})
    flown = flown_frame(runs, order)
    atomic_write_text(out / "flown.csv", flown.to_csv(index=False), overwrite=True)
    flown_md, flown_notes = flown_markdown(flown, runs)
    skipped += flown_notes
    table = markdown_table(summary) + flown_md
    if errors:
        table += f"\n{len(errors)} failed run(s): " + ", ".join(e["run_id"] for e in errors) + "\n"
    if skipped:
        table += "\n" + "".join(f"Note: {n}.\n" for n in skipped)
    atomic_write_text(out / "summary.md", table, overwrite=True)
    written.update(curves=out / "curves.csv", summary_csv=out / "summary.csv", summary_md=out / "summary.md",
                   flown_csv=out / "flown.csv")
    if any(has_flown(r) for r in runs):
        written["cumulative_data"] = save_figure(figure_cumulative(runs, order), out / "cumulative_data.png",
                                                 overwrite=True)
    for scenario, run in figures:
        tag = scenario_tag(scenario)
        written[f"fig1_{tag}"] = save_figure(figure_curves(curves, scenario), out / f"fig1_{tag}.png",
                                             overwrite=True)
        if curves[curves["scenario"] == scenario]["localization_error_median_m"].notna().any():
            written[f"localization_{tag}"] = save_figure(figure_localization(curves, scenario),
                                                         out / f"localization_{tag}.png", overwrite=True)
        if run is not None:
            written[f"fig2_{tag}"] = save_figure(figure_trajectory(run), out / f"fig2_{tag}.png", overwrite=True)
    if notes is not None:
        notes.extend(skipped)
    return written
