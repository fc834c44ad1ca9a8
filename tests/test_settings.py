"""The settings tree: one strict parser for files, mappings and sweep manifests, one TOML writer.

Every section refuses a typo and a wrong type in one line naming where it came from and the key, before
anything is written; every form the settings travel in (TOML, JSON, a sweep manifest) reads back equal.
"""

import json
import tomllib

import pytest

from skyharvest.cli import main
from skyharvest.errors import SkyharvestError
from skyharvest.settings import (DQNConfig, MapDQNConfig, ModelAidedConfig, TrainConfig, load_settings,
                                 parse_settings, settings_to_toml)

# (settings, the start of the message after "<where>: "): a typo and a wrong type in every section
BAD = [
    ({"penalti": 2.0}, "penalti: unknown key or section"),
    ({"dqnn": {"lr": 1e-3}}, "dqnn: unknown key or section"),
    ({"penalty": "2"}, "penalty: must be float"),
    ({"torch_threads": 1.5}, "torch_threads: must be int"),
    ({"obs_encoding": 3}, "obs_encoding: must be str"),
    ({"dqn": {"lrr": 1}}, "dqn.lrr: unknown key"),
    ({"dqn": {"batch_size": 64.0}}, "dqn.batch_size: must be int"),
    ({"dqn": {"double_dqn": 1}}, "dqn.double_dqn: must be bool"),
    ({"dqn": {"hidden": [16, 1.5]}}, "dqn.hidden: must be a list of int"),
    ({"dqn": 3}, "dqn: must be a table"),
    ({"map_dqn": {"layer": ["radio"]}}, "map_dqn.layer: unknown key"),
    ({"map_dqn": {"local_size": "9"}}, "map_dqn.local_size: must be int"),
    ({"model": {"sim_episode": 10}}, "model.sim_episode: unknown key"),
    ({"model": {"sim_tolerance": "0.01"}}, "model.sim_tolerance: must be float"),
    ({"learning": {"zooom": [2.0]}}, "learning.zooom: unknown key"),
    ({"learning": {"n_particles": 8.5}}, "learning.n_particles: must be int"),
    ({"learning": {"zoom": [2.0, "x"]}}, "learning.zoom: must be a list of float"),
    ({"learning": {"joint": "yes"}}, "learning.joint: must be bool"),
    ({"learning": {"grid_step": -1.0}}, "learning: grid_step"),  # the learner's own cross-checks, at parse time
    ({"model": {"sim_tolerance": 1.5}}, "model.sim_tolerance: must be in [0, 1)"),  # and the tree's
]


@pytest.mark.parametrize("data, message", BAD)
def test_every_section_refuses_typos_and_wrong_types_in_one_line(data, message):
    with pytest.raises(SkyharvestError) as exc:
        parse_settings(data, where="config run.toml")
    text = str(exc.value)
    assert text.startswith(f"config run.toml: {message}") and "\n" not in text
    with pytest.raises(SkyharvestError, match="^settings: "):  # the Python API, by the same parser
        TrainConfig.from_dict(data)


def test_strict_but_not_fussy():
    cfg = parse_settings({"dqn": {"lr": 1, "hidden": [16]}, "penalty": 2, "learning": {"zoom": [2, 0.5]}})
    assert cfg.dqn.lr == 1.0 and isinstance(cfg.dqn.lr, float)  # an int is a float
    assert cfg.dqn.hidden == (16,)  # a list is a tuple
    assert cfg.penalty == 2.0 and cfg.learning == {"zoom": (2.0, 0.5)}
    assert parse_settings({}) == TrainConfig()


def _non_default() -> TrainConfig:
    return TrainConfig(dqn=DQNConfig(hidden=(32, 16), lr=5e-4, double_dqn=True),
                       map_dqn=MapDQNConfig(layers=("radio", "end"), local_size=5),
                       model=ModelAidedConfig(sim_tolerance=0.01, exploration="none"),
                       learning={"zoom": (2.0, 0.5), "n_particles": 8, "joint": False, "roughness": 0.02},
                       penalty=3.0, obs_encoding="onehot", torch_threads=2)


def test_settings_round_trip_through_toml_json_and_dict(tmp_path):
    cfg = _non_default()
    assert parse_settings(cfg.to_dict()) == cfg
    assert parse_settings(json.loads(json.dumps(cfg.to_dict()))) == cfg  # a sweep manifest is JSON
    path = tmp_path / "s.toml"
    path.write_text(settings_to_toml(cfg))
    assert load_settings(path) == cfg
    assert load_settings(None) == TrainConfig()


def test_config_command_prints_the_defaults_as_a_file_that_reads_back(capsys):
    assert main(["config"]) == 0
    assert parse_settings(tomllib.loads(capsys.readouterr().out)) == TrainConfig()


@pytest.mark.parametrize("section, body", [("learning", "zooom = [2.0]"), ("dqn", "lrr = 1"),
                                           ("model", "sim_episodes = 'many'")])
def test_train_refuses_bad_settings_before_creating_its_folder(tmp_path, capsys, section, body):
    conf = tmp_path / "run.toml"
    conf.write_text(f"[{section}]\n{body}\n")
    out = tmp_path / "run"
    assert main(["train", "paper", "--method", "model-aided", "--real-episodes", "1", "--config", str(conf),
                 "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(conf) in err and f"{section}." in err
    assert not out.exists()


def test_sweep_refuses_bad_settings_and_writes_nothing(tmp_path, capsys):
    conf = tmp_path / "sweep.toml"
    conf.write_text("[learning]\nn_particles = 8.5\n")
    out = tmp_path / "sw"
    assert main(["sweep", "paper", "--methods", "dqn", "--seeds", "1", "--real-episodes", "1", "--config",
                 str(conf), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "learning.n_particles: must be int" in err and str(conf) in err
    assert not out.exists()


def test_sweep_api_refuses_a_bad_mapping_and_writes_nothing(tmp_path):
    from skyharvest.experiments.sweep import sweep

    out = tmp_path / "sw"
    with pytest.raises(SkyharvestError, match=r"dqn\.lrr: unknown key"):
        sweep(["paper"], ["dqn"], 1, "1", out, config={"dqn": {"lrr": 1}}, progress=False)
    assert not out.exists()


def test_sweep_manifest_round_trips_the_full_settings(tmp_path):
    from conftest import write_tiny

    from skyharvest.experiments.sweep import MANIFEST, prepare_sweep

    cfg = _non_default()
    out = tmp_path / "sw"
    prepare_sweep([write_tiny(tmp_path)], ["dqn"], 1, 2, out, config=cfg.to_dict())
    stored = json.loads((out / MANIFEST).read_text())["settings"]["config"]
    assert parse_settings(stored, where="manifest") == cfg  # every section, the learning table included
    assert stored["learning"]["zoom"] == [2.0, 0.5] and stored["dqn"]["double_dqn"] is True
    # the same settings again are the same sweep; a changed one is refused, nothing overwritten
    prepare_sweep([write_tiny(tmp_path)], ["dqn"], 1, 2, out, config=cfg.to_dict())
    with pytest.raises(SkyharvestError, match="other settings"):
        prepare_sweep([write_tiny(tmp_path)], ["dqn"], 1, 2, out, config={**cfg.to_dict(), "penalty": 4.0})
    assert json.loads((out / MANIFEST).read_text())["settings"]["config"] == stored


def test_a_bad_item_of_a_list_is_named_as_an_item():
    """A wrong item inside a list says "in it" (the list itself was fine); a non-list does not."""
    # catches: _strict.py `len(err["loc"]) > 1` -> `> 2` (the item reported as if it were the whole value)
    with pytest.raises(SkyharvestError) as item:
        parse_settings({"dqn": {"hidden": [16, 1.5]}}, where="run.toml")
    assert str(item.value) == "run.toml: dqn.hidden: must be a list of int (got 1.5 in it)"
    with pytest.raises(SkyharvestError) as whole:
        parse_settings({"dqn": {"hidden": 16}}, where="run.toml")
    assert str(whole.value) == "run.toml: dqn.hidden: must be a list of int (got 16)"
