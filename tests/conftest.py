import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from skyharvest.scenario import load_scenario, scenario_from_dict


@pytest.fixture(scope="session")
def paper():
    return load_scenario("paper")


@pytest.fixture(scope="session")
def paper_world(paper):
    return paper.world()


# The paper scenario as distributed beside the paper (docs/model.md section 9): its city one folder up,
# in data/. Written out here so the tests need nothing outside the repository.
PAPER_TOML = """\
# The paper scenario: EURECOM city, six ground nodes (u1, u2 anchors), start [100,100], end [300,400].
[city]
file = "../data/eurecom-urban-600x800.json"

[uav]
start = [100.0, 100.0]
end = [300.0, 400.0]
altitude = 60.0
step = 50.0
battery = 20.0
samples_per_step = 10

[channel]
tx_power_dbm = 20.0
noise_dbm = -80.0
node_height = 0.0
los = { alpha = 2.27, beta_db = -30.0, sigma_db = 1.4142135623730951 }
nlos = { alpha = 3.64, beta_db = -35.0, sigma_db = 2.23606797749979 }

[[nodes]]
position = [200.0, 80.0]
known = true
[[nodes]]
position = [460.0, 200.0]
known = true
[[nodes]]
position = [60.0, 320.0]
[[nodes]]
position = [320.0, 120.0]
[[nodes]]
position = [195.0, 250.0]
[[nodes]]
position = [450.0, 450.0]
"""


def paper_layout(root: Path) -> Path:
    """root/scenarios/paper.toml and root/data/<city>.json, as the paper's scenario is distributed."""
    (root / "scenarios").mkdir(parents=True)
    (root / "data").mkdir()
    city = resources.files("skyharvest") / "data" / "cities" / "eurecom-urban-600x800.json"
    (root / "data" / "eurecom-urban-600x800.json").write_bytes(city.read_bytes())
    path = root / "scenarios" / "paper.toml"
    path.write_text(PAPER_TOML)
    return path


def tiny_scenario_dict(battery=4.0, start=(50.0, 50.0), end=(100.0, 50.0), samples=4, seed=1):
    """A 150 m x 150 m generated city with a 4x4 lattice: small enough to enumerate every flight."""
    return {
        "city": {"generator": {"size": [150.0, 150.0], "block": [40.0, 40.0], "street": 20.0, "lots": [1, 1],
                               "seed": seed}},
        "uav": {"start": list(start), "end": list(end), "altitude": 60.0, "step": 50.0, "battery": battery,
                "samples_per_step": samples},
        "channel": {"tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": 0.0,
                    "los": {"alpha": 2.27, "beta_db": -30.0, "sigma_db": 1.4142135623730951},
                    "nlos": {"alpha": 3.64, "beta_db": -35.0, "sigma_db": 2.23606797749979}},
        "nodes": [{"position": [10.0, 10.0], "known": True}, {"position": [140.0, 75.0]},
                  {"position": [70.0, 130.0]}],
    }


def write_tiny(tmp_path: Path, name="tiny.toml", **kw) -> str:
    d = tiny_scenario_dict(**kw)
    lines = []
    for section in ("uav", "channel"):
        lines.append(f"[{section}]")
        for k, v in d[section].items():
            if isinstance(v, dict):
                v = "{ " + ", ".join(f"{a} = {b}" for a, b in v.items()) + " }"
            lines.append(f"{k} = {json.dumps(v) if not isinstance(v, str) else v}")
    g = d["city"]["generator"]
    lines.append("[city.generator]")
    lines += [f"{k} = {json.dumps(v)}" for k, v in g.items()]
    for n in d["nodes"]:
        lines.append("[[nodes]]")
        lines.append(f"position = {json.dumps(n['position'])}")
        lines.append(f"known = {'true' if n.get('known') else 'false'}")
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return str(p)


@pytest.fixture(scope="session")
def tiny():
    return scenario_from_dict(tiny_scenario_dict(), origin="tiny")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
