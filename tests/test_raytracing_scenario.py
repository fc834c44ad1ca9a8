"""Scenario files for the ray-traced channel and for map errors: what is accepted, and every refusal in one line.

No Sionna here: validation never imports it (checked in a fresh interpreter at the end).
"""

import json
import math
import subprocess
import sys
import tomllib
from importlib import resources

import pytest

from skyharvest.errors import ScenarioError
from skyharvest.scenario import load_scenario, scenario_from_dict


def rt_dict() -> dict:
    text = (resources.files("skyharvest") / "data" / "scenarios" / "paper-raytraced.toml").read_text()
    return tomllib.loads(text)


def refused(d: dict, key: str, *reason: str) -> str:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(d, origin="s.toml")
    msg = str(info.value)
    assert "\n" not in msg and "Traceback" not in msg
    assert msg.startswith(f"s.toml: {key}: "), f"expected key {key!r} in {msg!r}"
    for part in reason:
        assert part in msg, f"expected {part!r} in {msg!r}"
    return msg


def with_rt(**kw) -> dict:
    d = rt_dict()
    d["channel"]["raytracing"].update(kw)
    return d


def test_builtin_raytraced_paper_scenario():
    s = load_scenario("paper-raytraced")
    paper = load_scenario("paper")
    assert s.raytraced and not paper.raytraced
    assert s.spec.uav == paper.spec.uav and s.spec.nodes == paper.spec.nodes
    assert s.node_height == 1.5 and s.spec.channel.raytracing.frequency_ghz == 2.4
    ch = s.channel
    assert (ch.los.sigma_db, ch.nlos.sigma_db) == (paper.channel.los.sigma_db, paper.channel.nlos.sigma_db)
    assert ch.cell_size == 5.0 and ch.anchor == (100.0, 100.0)  # cells centred on the 5 m sample points


def test_defaults_of_the_raytracing_table():
    d = rt_dict()
    del d["channel"]["raytracing"]
    rt = scenario_from_dict(d).spec.channel.raytracing
    assert (rt.frequency_ghz, rt.max_depth, rt.ground, rt.diffraction, rt.refraction) == (2.4, 3, True, True, False)
    assert (rt.samples, rt.seed, rt.cell_size, rt.smoothing_m, rt.floor_db) == (4_000_000, 0, None, 5.0, -150.0)
    assert (rt.materials.buildings, rt.materials.ground, rt.wall_thickness) == ("concrete", "medium_dry_ground", 0.2)
    sc = scenario_from_dict(d)
    assert sc.channel.cell_size == sc.uav.step / sc.uav.samples_per_step


def test_segmented_is_the_default_model_and_its_fingerprint_is_unchanged():
    paper = load_scenario("paper")
    assert paper.spec.channel.model == "segmented"
    assert "model" not in paper.spec.channel.model_dump()  # the measurement-log fingerprint stays as it was
    d = tomllib.loads((resources.files("skyharvest") / "data" / "scenarios" / "paper.toml").read_text())
    d["channel"]["model"] = "segmented"
    assert scenario_from_dict(d).spec.channel == paper.spec.channel


@pytest.mark.parametrize("cls, key", [("los", "alpha"), ("nlos", "beta_db"), ("los", "beta_db")])
def test_alpha_and_beta_are_refused_for_a_raytraced_channel(cls, key):
    d = rt_dict()
    d["channel"][cls][key] = 2.0
    refused(d, f"channel.{cls}.{key}", "ray-traced channel has no alpha or beta_db")


def test_raytracing_table_needs_the_raytraced_model():
    d = tomllib.loads((resources.files("skyharvest") / "data" / "scenarios" / "paper.toml").read_text())
    d["channel"]["raytracing"] = {"frequency_ghz": 2.4}
    refused(d, "channel.raytracing", 'model = "raytraced"')


def test_unknown_model():
    d = rt_dict()
    d["channel"]["model"] = "magic"
    refused(d, "channel.model", '"segmented" or "raytraced"', "'magic'")


def test_node_height_must_be_above_a_ground_plane():
    d = rt_dict()
    d["channel"]["node_height"] = 0.0
    refused(d, "channel.node_height", "> 0 with a ground plane", "(got 0)")
    d["channel"]["raytracing"]["ground"] = False
    assert scenario_from_dict(d).node_height == 0.0  # no ground: a node may stand at z = 0


@pytest.mark.parametrize("key, value, reason", [
    ("frequency_ghz", 0.0, "greater than 0"),
    ("frequency_ghz", -2.4, "greater than 0"),
    ("frequency_ghz", "2.4", "number"),
    ("frequency_ghz", math.inf, "finite"),
    ("max_depth", -1, "greater than or equal to 0"),
    ("max_depth", 99, "less than or equal to 8"),
    ("max_depth", 2.5, "integer"),
    ("ground", "yes", "boolean"),
    ("diffraction", 1, "boolean"),
    ("samples", 10, "greater than or equal to 1000"),
    ("samples", 10**12, "less than or equal to"),
    ("seed", -1, "greater than or equal to 0"),
    ("cell_size", 0.0, "greater than 0"),
    ("smoothing_m", -1.0, "greater than or equal to 0"),
    ("wall_thickness", 0.0, "greater than 0"),
    ("floor_db", math.nan, "finite"),
    ("materials", "concrete", "table"),
    ("bogus", 1, "unknown key"),
])
def test_bad_raytracing_values_are_refused_in_one_line(key, value, reason):
    refused(with_rt(**{key: value}), f"channel.raytracing.{key}", reason)


def test_bad_materials():
    refused(with_rt(materials={"buildings": "cheese"}), "channel.raytracing.materials.buildings",
            "unknown ITU material 'cheese'")
    refused(with_rt(frequency_ghz=28.0), "channel.raytracing.materials.ground",
            "'medium_dry_ground' is defined for 1-10 GHz only", "28")
    refused(with_rt(materials={"roof": "metal"}), "channel.raytracing.materials.roof", "unknown key")
    assert scenario_from_dict(with_rt(frequency_ghz=28.0, ground=False)).spec.channel.raytracing.frequency_ghz == 28


def test_too_fine_a_radio_map_is_refused():
    refused(with_rt(cell_size=0.2), "channel.raytracing.cell_size", "radio-map cells", "at most 4,000,000")


@pytest.mark.parametrize("key, value, reason", [
    ("height_sd", -1.0, "greater than or equal to 0"),
    ("missing", 1.5, "less than or equal to 1"),
    ("added", -0.1, "greater than or equal to 0"),
    ("seed", -3, "greater than or equal to 0"),
    ("seed", 1.5, "integer"),
    ("typo", 1, "unknown key"),
])
def test_bad_map_errors_are_refused(key, value, reason):
    d = rt_dict()
    d["map_errors"] = {key: value}
    refused(d, f"map_errors.{key}", reason)


def test_phantoms_need_buildings_to_copy():
    d = rt_dict()
    d["city"] = {"generator": {"size": [600.0, 800.0], "fill": 0.0}}
    d["map_errors"] = {"added": 0.1}
    refused(d, "map_errors.added", "no buildings")


def test_cli_refuses_a_bad_raytraced_scenario_in_one_line(tmp_path):
    text = (resources.files("skyharvest") / "data" / "scenarios" / "paper-raytraced.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("max_depth = 3", "max_depth = -2"))
    r = subprocess.run([sys.executable, "-m", "skyharvest.cli", "oracle", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "channel.raytracing.max_depth" in r.stderr and "Traceback" not in r.stderr


def test_loading_and_segmented_worlds_never_import_sionna():
    code = ("import sys; from skyharvest.scenario import load_scenario; load_scenario('paper-raytraced'); "
            "load_scenario('paper').world(); import skyharvest.raytracing, skyharvest.map_errors; "
            "print(json.dumps([m for m in ('sionna', 'sionna.rt', 'mitsuba', 'drjit') if m in sys.modules]))")
    r = subprocess.run([sys.executable, "-c", "import json; " + code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == []


def test_llvm_is_configured_at_import():
    """CI installs libllvm19 (make setup): importing skyharvest points Dr.Jit at it unless the user chose one."""
    import os

    from skyharvest import _llvm

    code = "import os, skyharvest; print(os.environ.get('DRJIT_LIBLLVM_PATH', ''))"
    env = {k: v for k, v in os.environ.items() if k != _llvm.ENV}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    path = r.stdout.strip()
    assert path and os.path.isfile(path) and path == _llvm.find_libllvm()
    assert any(f"LLVM-{v}" in path or f"LLVM.so.{v}" in path or f"llvm-{v}" in path for v in _llvm.VERSIONS)
    env[_llvm.ENV] = "/my/own/libLLVM.so"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.stdout.strip() == "/my/own/libLLVM.so"  # never overridden
    assert json.dumps(path)  # a plain string


def test_missing_sionna_or_llvm_is_one_clear_line(monkeypatch):
    from skyharvest import _llvm
    from skyharvest.errors import SkyharvestError
    from skyharvest.raytracing import import_sionna

    monkeypatch.setitem(sys.modules, "sionna.rt", None)  # as if the extra were not installed
    with pytest.raises(SkyharvestError, match=r"raytracing extra") as info:
        import_sionna()
    assert "\n" not in str(info.value)
    monkeypatch.setattr(_llvm, "configure", lambda: None)
    monkeypatch.setattr(sys, "platform", "linux")
    with pytest.raises(SkyharvestError, match=r"LLVM >= 19 .*apt-get install libllvm19"):
        import_sionna()


def test_llvm_module_run_as_a_script_prints_the_chosen_path():
    """`python _llvm.py` (the Makefile's check) prints the LLVM in use, the user's DRJIT_LIBLLVM_PATH first, and
    exits 0; a real subprocess, since this is the module's __main__ block."""
    # catches: _llvm.py `print(found or "")` -> `print(found and "")` (an empty line for a found LLVM)
    import os

    from skyharvest import _llvm

    env = {**os.environ, _llvm.ENV: "/my/own/libLLVM.so"}
    r = subprocess.run([sys.executable, _llvm.__file__], capture_output=True, text=True, env=env)
    assert (r.returncode, r.stdout) == (0, "/my/own/libLLVM.so\n")
