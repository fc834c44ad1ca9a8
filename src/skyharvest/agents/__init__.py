"""Agents: DQN (paper section III), the model-aided Algorithm 1, baselines, and model-aided planning."""
