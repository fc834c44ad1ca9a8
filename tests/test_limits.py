"""Resource limits (docs/model.md section 14): each bound holds just inside and refuses just beyond, in one
line naming the file and the key, quickly (before anything is allocated); the issue's crafted values are
refused by the command line with exit code 2; a fuzzed paper scenario is refused in one line or valid.

Expected sizes are computed by hand here (lattice positions, planning states, network weights), not by the
code under test.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import re
import signal
import tomllib
from importlib import resources
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from skyharvest import limits
from skyharvest._io import toml_value
from skyharvest.cli import main
from skyharvest.errors import LearningError, ScenarioError, SkyharvestError
from skyharvest.learn.learner import learning_config_from_dict
from skyharvest.scenario import load_scenario, scenario_from_dict
from skyharvest.scenario_spec import GeneratorSpec, ScenarioSpec
from skyharvest.settings import load_settings, parse_settings

FAST_S = 5.0  # every refusal must come well within this (a hang or a huge allocation would not)


@contextlib.contextmanager
def within(seconds: float = FAST_S):
    """Fail (instead of stalling the suite) if the block takes longer than ``seconds``."""

    def expire(*_):
        raise TimeoutError(f"took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def paper() -> dict:
    return tomllib.loads((resources.files("skyharvest") / "data" / "scenarios" / "paper.toml").read_text())


def dump(d: dict) -> str:
    lines = [f"{k} = {toml_value(v)}" for k, v in d.items() if not isinstance(v, (dict, list))]
    lines += [f"{k} = {toml_value(v)}" for k, v in d.items()
              if isinstance(v, list) and not all(isinstance(x, dict) for x in v)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for item in v:
                lines += [f"[[{k}]]"] + [f"{kk} = {toml_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def setin(d: dict, dotted: str, value) -> dict:
    *parents, last = re.split(r"\.(?![^\[]*\])", dotted)
    node = d
    for p in parents:
        name, _, index = p.partition("[")
        node = node[name] if not index else node[name][int(index.rstrip("]"))]
    name, _, index = last.partition("[")
    if index:
        node[name][int(index.rstrip("]"))] = value
    else:
        node[name] = value
    return d


def generated(size=(249.0, 399.0), step=1.0, battery=20.0, samples=10, nodes=6) -> dict:
    """A scenario on a generated city (its sizes are checked from the file alone, no city is built)."""
    d = paper()
    d["city"] = {"generator": {"size": list(size), "block": [80.0, 100.0], "street": 20.0}}
    d["uav"].update(start=[0.0, 0.0], end=[step, 0.0], step=step, battery=battery, samples_per_step=samples)
    d["nodes"] = [{"position": [1.0, 1.0], "known": i == 0} for i in range(nodes)]
    return d


def refused_spec(d: dict, key: str, *parts: str) -> str:
    """``d`` is refused by validation alone, quickly, in one line naming ``key``."""
    with within(), pytest.raises(ScenarioError) as info:
        scenario_from_dict(d, origin="x.toml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"x.toml: {key}: "), msg
    for p in parts:
        assert p in msg, (p, msg)
    return msg


def valid_spec(d: dict) -> ScenarioSpec:
    with within():
        return ScenarioSpec.model_validate(d)


# ---------------------------------------------------------------------------------------- scenario limits


@pytest.mark.parametrize("dotted, inside, beyond", [
    ("uav.battery", 10_000.0, 10_000.5),
    ("uav.samples_per_step", 64, 65),
    ("uav.altitude", 1e7, 1.0000001e7),
    ("channel.tx_power_dbm", 1000.0, 1000.001),
    ("channel.noise_dbm", -1000.0, -1000.001),
    ("channel.los.beta_db", -1000.0, -1000.5),
    ("channel.nlos.sigma_db", 100.0, 100.01),
    ("channel.los.alpha", 100.0, 100.01),  # 10 alpha is dB per decade
    ("channel.node_height", 1e7, 1.0000001e7),
    ("nodes[2].position[0]", -1e7, -1.0000001e7),
    ("nodes[3].position[1]", 1e7, 1.0000001e7),
])
def test_scenario_value_limits(dotted, inside, beyond):
    valid_spec(setin(paper(), dotted, inside))
    refused_spec(setin(paper(), dotted, beyond), dotted, repr(beyond))


def test_node_count_limit():
    d = paper()
    d["nodes"] += [{"position": [60.0, 320.0]}] * (limits.MAX_NODES - len(d["nodes"]))
    assert len(valid_spec(d).nodes) == 1000
    d["nodes"].append({"position": [60.0, 320.0]})
    refused_spec(d, "nodes", "at most 1000 items (got 1001)")


def test_step_limit_on_a_tiny_city():
    # 1 m x 1 m, no building (the first street is wider than the city): 101 x 101 positions at 1 cm.
    d = generated(size=(1.0, 1.0), step=0.01, battery=1.0)
    d["city"]["generator"]["street"] = 2.0
    d["nodes"] = [{"position": [0.5, 0.25], "known": True}]
    d["uav"]["altitude"] = 10.0
    s = scenario_from_dict(d)
    assert s.city.boxes.shape[0] == 0
    refused_spec(setin(d, "uav.step", 0.00999), "uav.step", "0.01")


def test_lattice_limit():
    # (249/1 + 1) x (399/1 + 1) = 250 x 400 = 100,000 positions: the limit exactly.
    valid_spec(generated(size=(249.0, 399.0)))
    refused_spec(generated(size=(249.0, 400.0)), "uav.step", "100,250 lattice positions")  # 250 x 401


def test_planning_states_limit():
    # 100,000 positions x (2 b + 1) half units: 2e8 at b = 999.5.
    valid_spec(generated(battery=999.5))
    refused_spec(generated(battery=1000.0), "uav.battery", "200,100,000 planning states")


def test_sample_links_limit():
    # 100,000 positions x (2 x 50 - 1) points x K nodes: 9.9e7 for K = 10, 1.089e8 for K = 11.
    valid_spec(generated(samples=50, nodes=10))
    refused_spec(generated(samples=50, nodes=11), "uav.samples_per_step", "108,900,000 links")


def test_city_extent_limit():
    big = generated(size=(1e5, 1e5), step=1000.0)
    big["city"]["generator"].update(block=[1000.0, 1000.0], street=100.0)
    valid_spec(big)
    big["city"]["generator"]["size"][0] = 100_000.5
    refused_spec(big, "city.generator.size[0]", "100000")


@pytest.mark.parametrize("size, block, street, key", [
    ([1e9, 1e9], [80.0, 100.0], 20.0, "city.generator.size[0]"),  # hang today
    ([600.0, 800.0], [1e-300, 1e-300], 0.0, "city.generator.block[0]"),  # hang today
    ([600.0, 800.0], [0.005, 80.0], 20.0, "city.generator.block[0]"),
])
def test_generated_city_that_would_hang(size, block, street, key):
    d = paper()
    d["city"] = {"generator": {"size": size, "block": block, "street": street}}
    refused_spec(d, key)


def test_generated_buildings_limit():
    # Default city 600 x 800, blocks 80 x 100, streets 20: the bound counts ceil(600/100) + 1 = 7 by
    # ceil(800/120) + 1 = 8 = 56 blocks, so 56 x 3571 = 199,976 lots pass and 56 x 3572 = 200,032 do not.
    assert GeneratorSpec(lots=[3571, 1]).buildings_bound() == 199_976
    d = paper()
    d["city"] = {"generator": {"lots": [3572, 1]}}
    refused_spec(d, "city.generator.lots", "200,032 buildings")


@pytest.mark.parametrize("kw", [{}, {"size": [333.0, 517.0], "block": [41.0, 23.0], "street": 7.0},
                                {"size": [90.0, 1000.0], "block": [13.0, 200.0], "street": 0.0, "lots": [3, 1]}])
def test_buildings_bound_is_an_upper_bound(kw):
    from skyharvest.city import generate_city

    g = GeneratorSpec(**kw)
    city = generate_city(size=tuple(g.size), block=tuple(g.block), street=g.street, lots=tuple(g.lots))
    assert 0 < len(city.boxes) <= g.buildings_bound()


def test_radio_map_cells_limit():
    # paper map 600 x 800, smoothing 5 m: margin 2 (ceil(15 / c) + 1) + 2 cells a side.
    # c = 0.4: (1500 + 80) (2000 + 80) = 3.29e6 cells; c = 0.3: (2000 + 104) (2666.7 + 104) = 5.8e6.
    d = tomllib.loads((resources.files("skyharvest") / "data" / "scenarios" / "paper-raytraced.toml").read_text())
    d["channel"].setdefault("raytracing", {})["cell_size"] = 0.4
    with within(20):
        scenario_from_dict(copy.deepcopy(d))
    d["channel"]["raytracing"]["cell_size"] = 0.3
    refused_spec(d, "channel.raytracing.cell_size", "radio-map cells")


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("dotted", ["uav.battery", "channel.los.sigma_db", "nodes[4].position[0]", "uav.altitude"])
def test_non_finite_values(dotted, value):
    refused_spec(setin(paper(), dotted, value), dotted)


# ------------------------------------------------------------------------------------------- files


def test_nesting_limit(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text(dump(paper()) + "[extra]\nx = " + "[" * 64 + "]" * 64 + "\n")
    with pytest.raises(ScenarioError) as info:  # parsed: refused for its unknown key, not its depth
        load_scenario(path)
    assert "extra: unknown key" in str(info.value)
    path.write_text(dump(paper()) + "[extra]\nx = " + "[" * 65 + "]" * 65 + "\n")
    with within(), pytest.raises(ScenarioError, match=r"deep.toml: scenario .*nested deeper than 64 levels$"):
        load_scenario(path)


def test_file_size_limit(tmp_path, monkeypatch):
    path = tmp_path / "big.toml"
    with open(path, "wb") as fh:  # sparse: costs nothing on disk
        fh.truncate(limits.MAX_TEXT_FILE_BYTES + 1)
    with within(), pytest.raises(ScenarioError, match=rf"over the limit of {limits.MAX_TEXT_FILE_BYTES} bytes"):
        load_scenario(path)
    # Just inside, on a smaller limit (the limit is read when the file is): a file of exactly the limit loads.
    path.write_text(dump(paper()))
    size = path.stat().st_size
    monkeypatch.setattr(limits, "MAX_TEXT_FILE_BYTES", size)
    assert len(load_scenario(path).spec.nodes) == 6
    monkeypatch.setattr(limits, "MAX_TEXT_FILE_BYTES", size - 1)
    with pytest.raises(ScenarioError, match=rf"of {size} bytes is over the limit of {size - 1} bytes"):
        load_scenario(path)


def test_fifo_scenario_and_settings_do_not_block(tmp_path):
    for name, load in (("s.toml", load_scenario), ("c.toml", load_settings)):
        fifo = tmp_path / name
        os.mkfifo(fifo)
        with within(), pytest.raises(SkyharvestError, match=r"not a regular file"):
            load(fifo)


# ------------------------------------------------------------------------------------------- settings


def refused_settings(data: dict, key: str, *parts: str) -> str:
    with within(), pytest.raises(SkyharvestError) as info:
        parse_settings(data)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"settings: {key}: "), msg
    for p in parts:
        assert p in msg, (p, msg)
    return msg


@pytest.mark.parametrize("section, key, inside, beyond", [
    ("dqn", "buffer_size", 10_000_000, 10_000_001),
    ("dqn", "batch_size", 1_000_000, 1_000_001),
    ("map_dqn", "learning_starts", 10_000_000, 10_000_001),
    ("dqn", "target_sync", 10_000_000, 10_000_001),
    ("map_dqn", "local_size", 315, 317),  # a map side at most floor(sqrt(100,000)) = 316 cells
    ("map_dqn", "conv_layers", 64, 65),
    ("model", "sim_episodes", 10_000_000, 10_000_001),
    ("model", "sim_max_episodes", 10_000_000, 10_000_001),
    ("model", "sim_parallel", 1_000_000, 1_000_001),
    ("model", "sim_batch_size", 1_000_000, 1_000_001),
    ("model", "sim_updates_per_step", 10_000_000, 10_000_001),
    ("model", "plan_samples", 1_000, 1_001),
    ("model", "explore_channel_db", 1000.0, 1000.5),
])
def test_settings_limits(section, key, inside, beyond):
    assert getattr(getattr(parse_settings({section: {key: inside}}), section), key) == inside
    refused_settings({section: {key: beyond}}, f"{section}.{key}", "resource limit", str(beyond))


def test_threads_limit():
    assert parse_settings({"torch_threads": 256}).torch_threads == 256
    with pytest.raises(SkyharvestError, match=r"^settings: torch_threads: .*got 257"):
        parse_settings({"torch_threads": 257})


def test_network_size_limits():
    # 1 -> 7000 -> 7000 -> 5: 2 x 7000 + 7001 x 7000 + 7001 x 5 = 49,056,005 weights (limit 5e7).
    assert parse_settings({"dqn": {"hidden": [7000, 7000]}}).dqn.hidden == (7000, 7000)
    refused_settings({"dqn": {"hidden": [7100, 7100]}}, "dqn.hidden", "50,466,805 network weights")
    refused_settings({"map_dqn": {"hidden": [100_000_000, 100_000_000]}}, "map_dqn.hidden", "65,536")
    refused_settings({"dqn": {"hidden": [65_537]}}, "dqn.hidden")
    assert parse_settings({"dqn": {"hidden": [65_536]}}).dqn.hidden == (65_536,)
    assert len(parse_settings({"dqn": {"hidden": [4] * 64}}).dqn.hidden) == 64
    refused_settings({"dqn": {"hidden": [4] * 65}}, "dqn.hidden", "at most 64 items")
    # convolutions: 2 layers x (k + 1) k x 5^2: k = 999 gives 49,950,000, k = 1000 gives 50,050,000.
    assert parse_settings({"map_dqn": {"conv_kernels": 999, "conv_kernel_size": 5}}).map_dqn.conv_kernels == 999
    refused_settings({"map_dqn": {"conv_kernels": 1000, "conv_kernel_size": 5}}, "map_dqn.conv_kernels",
                     "50,050,000 weights")


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_settings_non_finite(value):
    refused_settings({"dqn": {"lr": value}}, "dqn.lr", "finite")
    refused_settings({"learning": {"roughness": value}}, "learning.roughness", "finite")


@pytest.mark.parametrize("key, inside, beyond", [
    ("n_particles", 100_000, 100_001),
    ("iterations", 10_000_000, 10_000_001),
    ("max_iter", 10_000_000, 10_000_001),
    ("inits", 1_000, 1_001),
    ("history", 1_000, 1_001),
    ("joint_rounds", 1_000, 1_001),
    ("threads", 256, 257),
    ("chunk", 1_000_000, 1_000_001),
    ("los_gain_100m_db", -1000.0, -1000.5),
])
def test_learning_limits(key, inside, beyond):
    learning_config_from_dict({key: inside})
    with within(), pytest.raises(LearningError, match=rf"^learning\.{key}: .*resource limit.*{re.escape(str(beyond))}"):
        learning_config_from_dict({key: beyond})
    refused_settings({"learning": {key: beyond}}, f"learning.{key}")


def test_learning_grids_and_network():
    # steps down to 1 cm (the fine posterior grid then 2 x 400 + 1 = 801 cells a side).
    learning_config_from_dict({"grid_step": 0.01, "posterior_step": 0.01, "posterior_fine_step": 0.01})
    with pytest.raises(LearningError, match=r"^learning\.grid_step: "):
        learning_config_from_dict({"grid_step": 0.005, "posterior_step": 0.005, "posterior_fine_step": 0.005})
    # the finest posterior grid: (2 int(h / 0.5) + 1)^2 cells: 1999^2 = 3,996,001 at h = 499.5, 2001^2 at 500.
    learning_config_from_dict({"posterior_fine_half": 499.5})
    with pytest.raises(LearningError, match=r"^learning\.posterior_fine_half: .*4,004,001 posterior cells"):
        learning_config_from_dict({"posterior_fine_half": 500.0})
    # channel network 3 -> h -> h -> 1: 4 h + (h + 1) h + (h + 1): 49,042,001 at h = 7000, 50,452,601 at 7100.
    learning_config_from_dict({"hidden": [7000, 7000]})
    with pytest.raises(LearningError, match=r"^learning\.hidden: .*50,452,601 network weights"):
        learning_config_from_dict({"hidden": [7100, 7100]})


def test_scan_grid_limit():
    from skyharvest.learn.learner import learning_config_from_dict as cfg_of
    from skyharvest.learn.localize import scan_grid

    s = load_scenario("paper")
    # 600 x 800 m at 0.25 m: 2401 x 3201 = 7,685,601 points (limit 4e6); at 0.5 m: 1201 x 1601 = 1,922,801.
    fine = cfg_of({"grid_step": 0.25, "posterior_step": 0.25, "posterior_fine_step": 0.25}).localize
    with within(), pytest.raises(LearningError, match=r"^learning\.grid_step: .*7,685,601 scan points"):
        scan_grid(s, fine, 0)


def test_suite_size_limit(tmp_path, capsys):
    from skyharvest.experiments.suite import write_suite

    with within(), pytest.raises(SkyharvestError, match=r"^`n`: 10,001 scenarios is over the limit of 10,000"):
        write_suite(tmp_path / "s", limits.MAX_SUITE_SCENARIOS + 1, 0)
    assert main(["scenarios", "--n", "10001", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("skyharvest: error: --n: 10,001 scenarios"), err
    assert not (tmp_path / "s").exists()


# -------------------------------------------------------------------------------- the issue's cases, CLI


def _deep(d: dict) -> str:
    return dump(d) + "[extra]\nx = " + "[" * 50_000 + "]" * 50_000 + "\n"


ISSUE_SCENARIOS = {
    "battery 1e308": (lambda d: setin(d, "uav.battery", 1e308), "uav.battery"),
    "samples_per_step 1e9": (lambda d: setin(d, "uav.samples_per_step", 10**9), "uav.samples_per_step"),
    "step 1 mm": (lambda d: setin(d, "uav.step", 0.001), "uav.step"),
    "lattice": (lambda d: setin(setin(d, "uav.step", 1.0), "uav.battery", 500.0), "uav.step"),
    "tx_power_dbm 1e308": (lambda d: setin(d, "channel.tx_power_dbm", 1e308), "channel.tx_power_dbm"),
    "sigma_db 1e300": (lambda d: setin(d, "channel.los.sigma_db", 1e300), "channel.los.sigma_db"),
    "node at 1e12": (lambda d: setin(d, "nodes[0].position[0]", 1e12), "nodes[0].position[0]"),
    "city of 1e9 m": (lambda d: setin(d, "city", {"generator": {"size": [1e9, 1e9]}}), "city.generator.size[0]"),
    "1e-300 m blocks": (lambda d: setin(d, "city", {"generator": {"block": [1e-300, 1e-300], "street": 0.0}}),
                        "city.generator.block[0]"),
    "nan": (lambda d: setin(d, "channel.noise_dbm", math.nan), "channel.noise_dbm"),
}


@pytest.mark.parametrize("case", sorted(ISSUE_SCENARIOS))
def test_issue_scenarios_on_the_command_line(tmp_path, capsys, case):
    mutate, key = ISSUE_SCENARIOS[case]
    path = tmp_path / "x.toml"
    path.write_text(dump(mutate(paper())))
    with within():
        assert main(["oracle", str(path)]) == 2
    out = capsys.readouterr()
    assert out.out == "" and out.err.count("\n") == 1, out
    assert out.err.startswith(f"skyharvest: error: {path}: {key}: "), out.err


@pytest.mark.parametrize("kind", ["deep", "fifo", "oversized", "building at 1e12"])
def test_issue_files_on_the_command_line(tmp_path, capsys, kind):
    path = tmp_path / "x.toml"
    if kind == "building at 1e12":
        (tmp_path / "c.json").write_text('{"name": "c", "size": [600, 800], "buildings": [{"x_min": 1e12, '
                                         '"y_min": 0, "x_max": 1000000000010, "y_max": 10, "height": 20}]}')
        path.write_text(dump(setin(paper(), "city", {"file": "c.json"})))
    elif kind == "deep":
        path.write_text(_deep(paper()))
    elif kind == "fifo":
        os.mkfifo(path)
    else:
        with open(path, "wb") as fh:
            fh.truncate(limits.MAX_TEXT_FILE_BYTES + 1)
    with within():
        assert main(["oracle", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"skyharvest: error: {path}: "), err


ISSUE_SETTINGS = {
    "buffer_size 1e12": ("[dqn]\nbuffer_size = 1000000000000\n", "dqn.buffer_size"),
    "hidden 1e8": ("[dqn]\nhidden = [100000000, 100000000]\n", "dqn.hidden"),
    "deep": ("[dqn]\nhidden = " + "[" * 50_000 + "]" * 50_000 + "\n", None),
    "particles": ("[learning]\nn_particles = 1000000000\n", "learning.n_particles"),
    "lr nan": ("[map_dqn]\nlr = nan\n", "map_dqn.lr"),
}


@pytest.mark.parametrize("case", sorted(ISSUE_SETTINGS))
def test_issue_settings_on_the_command_line(tmp_path, capsys, case):
    text, key = ISSUE_SETTINGS[case]
    path = tmp_path / "c.toml"
    path.write_text(text)
    with within():
        assert main(["train", "paper", "--method", "dqn", "--real-episodes", "1", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith(f"skyharvest: error: --config {path}: " + (f"{key}: " if key else "")), err


def test_every_limit_is_documented():
    text = (Path(__file__).parents[1] / "docs" / "model.md").read_text()
    section = text[text.index("## 14. Limits"):]
    names = [n for n in dir(limits) if n.isupper()]
    assert len(names) >= 30
    for name in names:
        assert f"`{name}`" in section, f"{name} is not in docs/model.md section 14"


# ------------------------------------------------------------------------------------------------- fuzz

_PATHS = ["uav.battery", "uav.step", "uav.samples_per_step", "uav.altitude", "uav.start[0]", "uav.end[1]",
          "channel.tx_power_dbm", "channel.noise_dbm", "channel.node_height", "channel.los.alpha",
          "channel.nlos.beta_db", "channel.los.sigma_db", "nodes[1].position[0]", "nodes[5].position[1]",
          "nodes[0].known", "city.builtin", "uav", "channel.los", "nodes"]
_HUGE = st.sampled_from([1e308, -1e308, 10**18, 1e12, 5e-324, 1e-300])


def _mutation():
    value = st.one_of(_HUGE, st.just(math.nan), st.just(math.inf), st.just("x"), st.just(True),
                      st.floats(-1e4, 1e4, allow_nan=False), st.integers(-10**6, 10**6),
                      st.floats(0.5, 60.0).map(lambda x: round(x * 2) / 2),  # often valid: the other branch
                      st.just([[[[[[[[1.0]]]]]]]]), st.just("negate"), st.just("delete"))
    return st.tuples(st.sampled_from(_PATHS), value)


def _apply(d: dict, dotted: str, value):
    *parents, last = re.split(r"\.(?![^\[]*\])", dotted)
    node = d
    for p in parents:
        name, _, index = p.partition("[")
        node = node[name] if not index else node[name][int(index.rstrip("]"))]
    name, _, index = last.partition("[")
    holder, slot = (node[name], int(index.rstrip("]"))) if index else (node, name)
    if value == "delete":
        del holder[slot]
    elif value == "negate":
        old = holder[slot]
        holder[slot] = -old if isinstance(old, (int, float)) and not isinstance(old, bool) else "negated"
    else:
        holder[slot] = value


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutations=st.lists(_mutation(), min_size=1, max_size=2), deep=st.integers(0, 4).map(lambda i: i == 0))
def test_fuzzed_paper_scenario(tmp_path_factory, capsys, mutations, deep):
    d = paper()
    for dotted, value in mutations:
        with contextlib.suppress(KeyError, IndexError, TypeError):  # an earlier mutation removed the parent
            _apply(d, dotted, value)
    text = dump(d)
    if deep:
        text += "[extra]\nx = " + "[" * 5_000 + "]" * 5_000 + "\n"
    path = tmp_path_factory.mktemp("fuzz") / "x.toml"
    path.write_text(text)
    with within(30):
        code = main(["oracle", str(path)])
    out = capsys.readouterr()
    if code == 2:
        assert out.out == "" and out.err.count("\n") == 1 and out.err.startswith(f"skyharvest: error: {path}: "), out
        assert "Traceback" not in out.err
    else:
        assert code == 0 and "optimal expected data" in out.out, out
        s = load_scenario(path)  # a valid scenario stays within the limits it was checked against
        assert s.uav.battery <= limits.MAX_BATTERY_STEPS and len(s.spec.nodes) <= limits.MAX_NODES


@pytest.mark.parametrize("args, flag", [
    (["--size", "1e9", "1e9"], "--size[0]"),
    (["--block", "1e-300", "1e-300", "--street", "0"], "--block[0]"),
    (["--lots", "3572", "1"], "--lots"),  # 56 blocks in the bound, see test_generated_buildings_limit
])
def test_city_generator_command_limits(tmp_path, capsys, args, flag):
    out = tmp_path / "c.json"
    with within():
        assert main(["city", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"skyharvest: error: city: {flag}: "), err
    assert not out.exists()


def test_los_index_entries_are_bounded_before_allocation(monkeypatch):
    """Three boxes covering a 100 x 60 m map on a 10 m grid: 10 x 6 cells each, 180 (cell, box) pairs by hand."""
    import numpy as np

    from skyharvest import geometry
    from skyharvest.city import City

    boxes = np.array([[0.0, 0.0, 100.0, 60.0, 10.0 + k] for k in range(3)])
    city = City(name="t", size=(100.0, 60.0), boxes=boxes)
    monkeypatch.setattr(limits, "MAX_LOS_ENTRIES", 180)
    assert geometry.LosIndex(city, cell=10.0).cell_items.size == 180
    monkeypatch.setattr(limits, "MAX_LOS_ENTRIES", 179)
    with pytest.raises(ScenarioError, match="180 line-of-sight index entries"):
        geometry.LosIndex(city, cell=10.0)


@pytest.mark.parametrize("value", [0, -1, 2.0, True, "3", limits.MAX_ITERATIONS + 1])
def test_real_episodes_are_a_bounded_whole_number(value):
    from skyharvest.agents.train import train

    with pytest.raises(SkyharvestError, match=r"`real_episodes` must be a whole number 1\.\.10,000,000"):
        train("paper", "dqn", 0, value)


def test_a_prior_log_given_to_train_is_checked_against_the_map():
    """A MeasurementLog passed as `measurements` (not read from a file): a row at x = 700 on the paper's
    600 x 800 m map is refused (at (100, 700) it would be on the map: a swapped axis fails)."""
    import numpy as np

    from skyharvest.agents.train import train
    from skyharvest.learn.log import MeasurementLog

    sc = load_scenario("paper")
    log = MeasurementLog.for_scenario(sc)
    log.add(np.array([[700.0, 100.0]]), np.array([0]), np.array([-80.0]), np.array([0]))
    with pytest.raises(LearningError, match=r"`measurements`.*uav_xy"):
        train(sc, "model-aided-dp", 0, 1, measurements=log)


def test_scan_grid_cell_limit_is_four_million_exactly():
    """limits.MAX_CELLS (docs/model.md section 14): a coarse scan of exactly 4,000,000 points is allowed and
    one of 4,000,001 = 41 x 97,561 points is refused before anything is allocated. The scan grid counts
    (floor(lx / g) + 1) x (floor(ly / g) + 1) points; a stand-in scenario holds only the map size (the
    limit is checked before the map is read further)."""
    from types import SimpleNamespace

    from skyharvest.learn.learner import learning_config_from_dict as cfg_of
    from skyharvest.learn.localize import scan_grid

    cfg = cfg_of({"grid_step": 1.0, "posterior_step": 1.0, "posterior_fine_step": 1.0}).localize
    beyond = SimpleNamespace(uav_city=SimpleNamespace(size=(40.0, 97_560.0)), node_height=1.0)
    with within(), pytest.raises(LearningError, match=r"^learning\.grid_step: .*4,000,001 scan points"):
        scan_grid(beyond, cfg, 0)
    inside = SimpleNamespace(uav_city=SimpleNamespace(size=(999.0, 3_999.0)), node_height=1.0)  # 1000 x 4000
    with pytest.raises(AttributeError, match="boxes"):  # past the limit check: the stand-in has no buildings
        scan_grid(inside, cfg, 0)


def test_learning_hidden_widths_from_one_unit():
    """learning.hidden: a layer of one unit is allowed (the range is [1, MAX_HIDDEN]), zero units refused."""
    assert learning_config_from_dict({"hidden": [1, 1]}).channel.hidden == (1, 1)
    with within(), pytest.raises(LearningError, match=r"^learning.*hidden"):
        learning_config_from_dict({"hidden": [0, 0]})


def test_a_measured_gain_above_0_db_is_refused(tmp_path):
    """limits.MAX_GAIN_DB = 0 dB: a campaign's gain (received minus sent power) of 0 dB is read, 0.5 dB is
    refused naming the row and column (above 0 dB it is not a path-loss channel)."""
    from skyharvest.learn.campaign import read_campaign

    s = load_scenario("paper")
    p = tmp_path / "c.csv"
    p.write_text("flight,x,y,node,gain_db\n0,100,100,0,-80\n0,100,100,1,0\n")
    assert read_campaign(p, s).gain_db.tolist() == [-80.0, 0.0]
    p.write_text("flight,x,y,node,gain_db\n0,100,100,0,-80\n0,100,100,1,0.5\n")
    with within(), pytest.raises(LearningError, match=r"row 2 .*column gain_db.*above 0 dB is not a path-loss"):
        read_campaign(p, s)
