"""The paper's comparison in one command: the methods and baselines, many seeds, then the report.

The baselines come as the paper makes them (``map-dqn``: Bayerlein et al. 2020's map-based agent;
``dqn-raw``: standard DQN on the raw state) and as our strong one (``dqn``: one-hot state).
"""

from __future__ import annotations

from pathlib import Path

from .report import make_report
from .sweep import sweep

# Real episodes per method, longest runs first (so that the last worker is not left alone with a long run):
# enough for the baselines to converge on the paper scenario (measured), and the model-aided methods' full
# budget. The quick plan gives the map-based agent (median 47 real episodes
# to 95 %, but ~3x the compute per episode of the MLP DQN) 60 episodes, to stay within ~3 minutes.
FULL = {"seeds": 10, "real_episodes": {"map-dqn": 300, "dqn": 300, "dqn-raw": 300, "model-aided": 20,
                                        "model-aided-dp": 20}}
QUICK = {"seeds": 3, "real_episodes": {"map-dqn": 60, "dqn": 150, "dqn-raw": 150, "model-aided": 5,
                                       "model-aided-dp": 5}}
METHODS = list(FULL["real_episodes"])  # the methods compared, in that order


def reproduce(out: str | Path, quick: bool = False, jobs: int = 2, backend: str = "local",
              ray_address: str | None = None, scenario: str = "paper", progress: bool = True) -> dict:
    plan = QUICK if quick else FULL
    counts = sweep([scenario], METHODS, plan["seeds"], dict(plan["real_episodes"]), out, backend=backend, jobs=jobs,
                   ray_address=ray_address, progress=progress)
    written = make_report(out)
    return {"counts": counts, "report": {k: str(v) for k, v in written.items()}}
