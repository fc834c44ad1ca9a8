"""Model learning from real measurements (paper section IV-A): the measurement log, the channel network
psi_theta, PSO node localization, and the learned world the planner and the agent train in."""
