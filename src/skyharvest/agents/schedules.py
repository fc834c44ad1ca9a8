"""Schedules of Algorithm 1 driven by its episode counter t: exploration (line 36) and target sync (37)."""

import math


def epsilon(t: int, eps_start: float, eps_final: float, kappa: float) -> float:
    """eps_final + (eps_start - eps_final) exp(-kappa t)."""
    return eps_final + (eps_start - eps_final) * math.exp(-kappa * t)


def count_episode(agent, t: int) -> int:
    """One more episode, real (line 5) or simulated (line 21), in t; sync the target when t mod N_target = 0.

    The one place of the rule. The paper's text says the target is updated "every N_target episodes" and t
    counts real and simulated episodes alike, so every increment of t is checked, the real one included
    (line 37 sits in the simulated loop only because that is where theta changes: checking line 5 too
    keeps the interval exactly N_target instead of skipping the multiples a real episode reaches).
    With soft target updates (``tau > 0``, the map-based agent) there is no hard sync. Returns the new t.
    """
    t += 1
    if agent.cfg.tau == 0 and t % agent.cfg.target_sync == 0:
        agent.sync_target()
    return t
