"""Model-aided DQN's simulated phase (issue 17): what it reports (sim_gap, sim_converged) and why it reaches
the learned world's optimum."""

import json

import numpy as np
import pytest

from skyharvest.agents.config import TrainConfig
from skyharvest.agents.evaluate import greedy_rollout
from skyharvest.agents.methods import ModelAidedDQN, RunContext
from skyharvest.agents.train import train
from skyharvest.planner import fly, optimal_plan

SMALL = {"dqn": {"hidden": [32, 32], "learning_starts": 32, "batch_size": 32},
         "model": {"sim_parallel": 8, "sim_max_episodes": 400, "exploration": "none"},
         "learning": {"max_iter": 60, "warm_iter": 20, "grid_step": 10.0}}


def _cfg(**model) -> TrainConfig:
    d = json.loads(json.dumps(SMALL))
    d["model"].update(model)
    return TrainConfig.from_dict(d)


def _gap_in_learned_world(m: ModelAidedDQN) -> float:
    """1 - the greedy flight's value in the method's learned world / that world's DP optimum, from scratch."""
    w, safety = m.learned_world, m.ctx.safety
    greedy = fly(w, greedy_rollout(lambda o: m.agent.greedy(m.encoder(o)), w, safety), safety).expected_data
    return 1.0 - greedy / optimal_plan(w, safety).expected_data


@pytest.mark.parametrize("cap, converged", [(0, False), (400, True)])
def test_simulated_phase_reports_its_gap_in_the_learned_world(tiny, cap, converged):
    """sim_gap is the greedy flight's shortfall in the learned world after the simulated phase, >= 0, and
    sim_converged says whether it is within sim_tolerance: an untrained net (cap 0) is not, a trained one is."""
    cfg = _cfg(sim_min_episodes=0, sim_max_episodes=cap)
    m = ModelAidedDQN(RunContext(tiny, 0, cfg))
    for e in (1, 2):
        m.real_episode(e)
        info = m.episode_info()
        assert set(info) >= {"sim_gap", "sim_converged", "sim_episodes"}
        assert isinstance(info["sim_gap"], float) and isinstance(info["sim_converged"], bool)
        assert info["sim_gap"] >= 0.0
        assert info["sim_gap"] == pytest.approx(max(0.0, _gap_in_learned_world(m)), abs=1e-12)
        assert info["sim_converged"] == (info["sim_gap"] <= cfg.model.sim_tolerance)
        assert info["sim_converged"] == converged, info
        assert info["sim_episodes"] <= cap


def test_fixed_schedule_reports_the_gap_too(tiny):
    """The paper's fixed I runs its episodes whatever the gap; the gap is still measured and reported."""
    cfg = _cfg(sim_schedule="fixed", sim_episodes=8)
    m = ModelAidedDQN(RunContext(tiny, 0, cfg))
    m.real_episode(1)
    info = m.episode_info()
    assert info["sim_episodes"] == 8
    assert info["sim_gap"] == pytest.approx(max(0.0, _gap_in_learned_world(m)), abs=1e-12)
    assert info["sim_converged"] == (info["sim_gap"] <= cfg.model.sim_tolerance)


def test_run_curve_carries_the_simulated_gap(tiny, tmp_path):
    """The keys land in every real episode's curve entry of result.json (JSON types: a number and a bool)."""
    train(tiny, "model-aided", 0, 2, _cfg(), out=tmp_path / "run")
    curve = json.loads((tmp_path / "run" / "result.json").read_text())["curve"]
    assert len(curve) == 2
    for c in curve:
        assert isinstance(c["sim_gap"], float) and c["sim_gap"] >= 0.0
        assert c["sim_converged"] is (c["sim_gap"] <= 0.005)
