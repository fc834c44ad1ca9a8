"""The scale benchmark's pure helpers (benchmarks/bench_scale.py): exclusive phase accounting, peak-RSS
attribution, rebinding of imported names, growth exponents. Hand-worked numbers; nothing is timed."""

from __future__ import annotations

import importlib.util
import math
import sys
import types
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


bs = _load("bench_scale")


def _clock(times):
    it = iter(times)
    return lambda: next(it)


def test_nested_phases_are_exclusive_and_sum_to_the_wall():
    # A [0, 10] holds B [2, 7], which holds A again [3, 4]: A owns 10 - 5 + 1 = 6 s, B 5 - 1 = 4 s
    t = bs.PhaseTimer(clock=_clock([0.0, 2.0, 3.0, 4.0, 7.0, 10.0]))
    t.enter("A")
    t.enter("B")
    t.enter("A")
    t.exit()
    t.exit()
    t.exit()
    assert t.seconds == pytest.approx({"A": 6.0, "B": 4.0})
    assert sum(t.seconds.values()) == pytest.approx(10.0)
    assert t.calls == {"A": 2, "B": 1}
    # the inner A was called from B; the outer A from no phase
    assert t.by_caller == {"A": pytest.approx({"": 5.0, "B": 1.0}), "B": pytest.approx({"A": 4.0})}


def test_a_recursion_is_credited_to_the_phase_that_started_it():
    # setup [0, 9] holds import [1, 8] holding import [2, 6]: both imports' time was caused by setup
    t = bs.PhaseTimer(clock=_clock([0.0, 1.0, 2.0, 6.0, 8.0, 9.0]))
    for p in ("setup", "import", "import"):
        t.enter(p)
    for _ in range(3):
        t.exit()
    assert t.seconds == pytest.approx({"setup": 2.0, "import": 7.0})
    assert t.by_caller["import"] == pytest.approx({"setup": 7.0})


def test_peak_rss_growth_goes_to_the_innermost_open_phase():
    # readings at: start 100; enter A 110 (growth before any phase: other); enter B 130 (A); exit B 190 (B);
    # exit A 195 (A)
    rss = iter([100.0, 110.0, 130.0, 190.0, 195.0])
    t = bs.PhaseTimer(clock=_clock([0.0, 1.0, 2.0, 3.0]), rss=lambda: next(rss))
    t.enter("A")
    t.enter("B")
    t.exit()
    t.exit()
    assert t.rss_growth == pytest.approx({"other": 10.0, "A": 25.0, "B": 60.0})
    assert 100.0 + sum(t.rss_growth.values()) == pytest.approx(195.0)


def test_wrap_closes_the_phase_when_the_function_raises():
    t = bs.PhaseTimer(clock=_clock([0.0, 4.0, 5.0, 6.5]))

    def boom(x):
        raise KeyError(x)

    with pytest.raises(KeyError):
        t.wrap("dp", boom)(3)
    assert t.wrap("dp", lambda a, b=1: a * 10 + b)(2, b=7) == 27
    assert t.seconds == pytest.approx({"dp": 5.5}) and t.calls == {"dp": 2} and t._stack == []


def test_other_is_the_wall_the_phases_leave():
    out = bs.with_other({"world": 1.25, "dp": 0.5, "extra": 0.25}, wall=3.0)
    assert set(bs.PHASES) <= set(out) and out["extra"] == 0.25
    assert out["other"] == pytest.approx(1.0) and out["learning"] == 0.0
    assert sum(out.values()) == pytest.approx(3.0)


def test_rebind_replaces_every_imported_name_of_the_function():
    def f():
        return 1

    def g():
        return 2

    owner, caller, bystander = (types.ModuleType(n) for n in ("owner", "caller", "bystander"))
    owner.f, caller.f_alias, caller.g, bystander.h = f, f, g, lambda: 3
    new = lambda: 9  # noqa: E731
    assert bs.rebind([owner, caller, bystander], f, new) == 2
    assert owner.f is new and caller.f_alias is new and caller.g is g and bystander.h() == 3


def test_loglog_slope_recovers_a_power_law():
    xs = [221, 1271, 3000]
    assert bs.loglog_slope(xs, [3.0 * x**1.5 for x in xs]) == pytest.approx(1.5)
    # two points: the exponent between them; zeros are not on a log axis
    assert bs.loglog_slope([10, 0, 1000], [2.0, 5.0, 200.0]) == pytest.approx(math.log(100) / math.log(100))
    assert bs.loglog_slope([10, 10], [1.0, 2.0]) is None and bs.loglog_slope([5], [1.0]) is None


def test_episode_seconds_end_at_the_next_start():
    assert bs.episode_seconds([1.0, 3.5, 4.0], end=10.0) == pytest.approx([2.5, 0.5, 6.0])
    assert bs.episode_seconds([], end=1.0) == []


def _run(scenario, cells, nodes, learning, wall):
    return {"scenario": scenario, "method": "m", "cells": cells, "nodes": nodes, "wall_s": wall, "peak_rss_mb": 100.0,
            "phases_s": bs.with_other({"learning": learning}, wall)}


def test_summarize_uses_the_size_series_and_the_node_series():
    runs = [_run("paper", 221, 6, 2.0, 10.0),
            _run("fine-6", 1271, 6, 99.0, 99.0),  # not in the size series: 10 nodes exist at 1,271 cells
            _run("fine", 1271, 10, 2.0 * (1271 / 221) ** 2, 200.0),
            _run("fine-20", 1271, 20, 2.0 * (1271 / 221) ** 2 * 2.0, 400.0),
            {"scenario": "big", "method": "m", "error": "killed"}]
    s = bs.summarize(runs)["m"]
    assert s["vs_cells"]["learning"] == pytest.approx(2.0)
    assert s["nodes_at"] == 1271 and s["nodes"] == [6, 10, 20]
    # wall at 1,271 cells: 99, 200, 400 over 6, 10, 20 nodes; least squares in log-log
    lx, ly = [math.log(n) for n in (6, 10, 20)], [math.log(w) for w in (99.0, 200.0, 400.0)]
    mx, my = sum(lx) / 3, sum(ly) / 3
    k = sum((a - mx) * (b - my) for a, b in zip(lx, ly)) / sum((a - mx) ** 2 for a in lx)
    assert s["vs_nodes"]["wall_s"] == pytest.approx(k)
