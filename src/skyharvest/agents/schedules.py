"""Exploration schedule of Algorithm 1, line 36."""

import math


def epsilon(t: int, eps_start: float, eps_final: float, kappa: float) -> float:
    """eps_final + (eps_start - eps_final) exp(-kappa t)."""
    return eps_final + (eps_start - eps_final) * math.exp(-kappa * t)
