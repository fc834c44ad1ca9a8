"""Agents: DQN (paper section III), the model-aided Algorithm 1 (``algorithm1``), the baselines
(``baselines``), model-aided planning (``planning``), and the one list of them (``registry``)."""
