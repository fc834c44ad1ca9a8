"""The paper's comparison in one command: the methods and baselines, many seeds, then the report.

The baselines come as the paper makes them (``map-dqn``: Bayerlein et al. 2020's map-based agent;
``dqn-raw``: standard DQN on the raw state) and as our strong one (``dqn``: one-hot state).
"""

from __future__ import annotations

from pathlib import Path

from .report import make_report
from .sweep import sweep

# Longest runs first, so that the last worker is not left alone with a long run.
METHODS = ["map-dqn", "dqn", "dqn-raw", "model-aided", "model-aided-dp"]

# Real episodes per method: enough for the baselines to converge on the paper scenario (measured), and
# the model-aided methods' full budget. The quick plan gives the map-based agent (median 47 real episodes
# to 95 %, but ~3x the compute per episode of the MLP DQN) 60 episodes, to stay within ~3 minutes.
FULL = {"seeds": 10, "real_episodes": {"map-dqn": 300, "dqn": 300, "dqn-raw": 300, "model-aided": 20,
                                        "model-aided-dp": 20}}
QUICK = {"seeds": 3, "real_episodes": {"map-dqn": 60, "dqn": 150, "dqn-raw": 150, "model-aided": 5,
                                       "model-aided-dp": 5}}


def reproduce(out: str | Path, quick: bool = False, jobs: int = 2, backend: str = "local",
              ray_address: str | None = None, scenario: str = "paper", progress: bool = True) -> dict:
    plan = QUICK if quick else FULL
    episodes = ",".join(f"{m}={n}" for m, n in plan["real_episodes"].items())
    counts = sweep([scenario], METHODS, plan["seeds"], episodes, out, backend=backend, jobs=jobs,
                   ray_address=ray_address, progress=progress)
    written = make_report(out)
    return {"counts": counts, "report": {k: str(v) for k, v in written.items()}}
