import os

# Under pytest-xdist each worker is one process per core: numba's parallel kernels then run on one thread
# each, else two workers run four threads on two cores and every parallel loop's barrier waits for a
# descheduled thread (the numbers do not depend on the thread count). Set before numba is imported.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from skyharvest import gain_cache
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


def ground_links(ground, height: float):
    """(distance, elevation) of the links from a node at the origin to a UAV ``height`` m up at each ground
    distance (channel-network tests, which query the network along one line)."""
    from skyharvest.channel import link_geometry

    ground = np.asarray(ground, dtype=float)
    return link_geometry(np.column_stack([ground, np.zeros_like(ground), np.full_like(ground, height)]), np.zeros(3))


def noise_free_training_set(scenario, n: int, max_ground: float, max_distance: float, height: float):
    """Exact mean gains of ``scenario``'s channel at n random ground distances in [0, max_ground], a random
    half in LoS, as a training set queried out to ``max_distance``."""
    from skyharvest.learn.channel_data import TrainingSet

    rng = np.random.default_rng(0)
    ground = rng.uniform(0.0, max_ground, n)
    los = rng.random(n) < 0.5
    d, phi = ground_links(ground, height)
    data = TrainingSet.from_measurements(d, phi, los, scenario.channel.mean_gain_db(d, phi, los))
    data.extent = (height, max_distance, height)
    return data


def measured_links(scenario, log, node: int, candidate):
    """The raw measurements of ``node`` in ``log`` as if the node stood at ``candidate``: gains, and per
    measurement the link's distance, elevation and LoS by the slab oracle (brute-force objectives)."""
    from skyharvest.channel import link_geometry
    from skyharvest.geometry import los_reference

    xy, _, g = log.select([node])
    uav = np.column_stack([xy, np.full(len(xy), scenario.uav.altitude)])
    at = np.tile([candidate[0], candidate[1], scenario.node_height], (len(xy), 1))
    d, phi = link_geometry(uav, at)
    return g, d, phi, los_reference(scenario.city.boxes, at, uav)


@pytest.fixture(scope="session")
def tiny():
    return scenario_from_dict(tiny_scenario_dict(), origin="tiny")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    """A ray-tracing cache of the test's own (its folder is yielded), enabled, with no in-process copies."""
    monkeypatch.setenv(gain_cache.ENV_DIR, str(tmp_path / "cache"))
    monkeypatch.setenv(gain_cache.ENV_DISABLE, "0")  # recorded, so a --no-cache run is undone afterwards
    gain_cache.forget_memory()
    yield tmp_path / "cache"
    gain_cache.forget_memory()
