"""The fleet as a PettingZoo ``ParallelEnv`` (docs/model.md section 15): every UAV acts at once, one action each.

Observation of UAV u: every UAV's [x / Lx, y / Ly, b / b_max] in index order (3n; b_max each UAV's own
battery), then a one-hot of u (n): one network shared by all UAVs can tell which one it flies.
``state()`` is the 3n global part, for centralized training.
Reward: cooperative; every acting UAV gets the step's fleet data (node k's slot to the active UAV with the
largest expected rate, ties to the lowest index) minus the penalty if ITS action was overridden (by its
safety controller or the separation rule). The joint step is ``Fleet.step``, never re-implemented here.
``reward="expected"``: ``Fleet.step_data`` with the nodes' remaining data tracked on the expected stream;
``reward="sampled"``: each active UAV's step is flown for real (``World.sample_step``), node k's data is the
winning UAV's measured rate averaged over its S points, / K, capped by what the node still holds.
A UAV whose battery reaches 0 (at its end point, by its safety controller) is terminated that step and
leaves ``agents``; nothing is ever truncated.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from . import mdp
from .channel import rate_from_snr_db
from .fleet import Fleet


def agent_name(u: int) -> str:
    return f"uav_{u}"


class FleetHarvestEnv(ParallelEnv):
    metadata = {"name": "skyharvest_fleet_v0", "render_modes": []}

    def __init__(self, fleet: Fleet, penalty: float = 1.0, reward: str = "sampled", seed: int | None = None):
        if reward not in ("sampled", "expected"):
            raise ValueError(f"reward must be 'sampled' or 'expected' (got {reward!r})")
        if not penalty > 0:
            raise ValueError(f"penalty: the safety penalty lambda must be > 0 (got {penalty})")
        self.fleet = fleet
        self.penalty = float(penalty)
        self.reward_mode = reward
        self.n = fleet.n
        self.possible_agents = [agent_name(u) for u in range(self.n)]
        self.agent_index = {a: u for u, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        # position part of the observation of every lattice index, per UAV (its own lattice, the city's size)
        self._xy = [mdp.position_obs(w.lattice.positions, w.city.size) for w in fleet.worlds]
        self._bmax = fleet.battery_half.astype(np.float64)
        self._spaces = {a: spaces.Box(0.0, 1.0, shape=(4 * self.n,), dtype=np.float32) for a in self.possible_agents}
        self._actions = {a: spaces.Discrete(mdp.N_ACTIONS) for a in self.possible_agents}
        self.state_space = spaces.Box(0.0, 1.0, shape=(3 * self.n,), dtype=np.float32)
        self.rng = np.random.default_rng(seed)
        self.ps, self.bs = fleet.start_state()
        self.remaining = None

    # ---- spaces (the same object every call: PettingZoo seeds them) ---------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self._spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._actions[agent]

    # ---- observation ------------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """(3n,) float32: every UAV's [x / Lx, y / Ly, b / b_max] in index order."""
        return self.state_at(self.ps, self.bs)

    def state_at(self, ps, bs) -> np.ndarray:
        out = np.empty(3 * self.n, dtype=np.float32)
        for u in range(self.n):
            out[3 * u: 3 * u + 2] = self._xy[u][int(ps[u])]
            out[3 * u + 2] = bs[u] / self._bmax[u]
        return out

    def observe(self, agent: str) -> np.ndarray:
        """UAV ``agent``'s observation: the global state and the one-hot of its index."""
        return with_index(self.state(), self.agent_index[agent], self.n)

    def _observations(self, agents) -> dict:
        s = self.state()
        return {a: with_index(s, self.agent_index[a], self.n) for a in agents}

    def safe_action_mask(self, agent: str) -> np.ndarray:
        """(5,) the actions ``agent``'s safety controller allows now (the separation rule, which depends on
        the others' simultaneous actions, may still override one); all False once it is done."""
        u = self.agent_index[agent]
        return self.fleet.safeties[u].safe[int(self.ps[u]), int(self.bs[u])].copy()

    # ---- episode ----------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.ps, self.bs = self.fleet.start_state()
        self.remaining = self.fleet.caps.copy() if self.fleet.capped else None
        self.agents = [a for u, a in enumerate(self.possible_agents) if self.bs[u] > 0]
        return self._observations(self.agents), {a: {} for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() called after every UAV is done; call reset()")
        unknown = [a for a in actions if a not in self.agents]
        missing = [a for a in self.agents if a not in actions]
        if unknown or missing:
            raise ValueError(f"actions: one action per active agent {self.agents} "
                             f"(missing {missing}, not active {unknown})")
        chosen = [mdp.HOVER] * self.n
        for a, act in actions.items():
            act = int(act)
            if not 0 <= act < mdp.N_ACTIONS:
                raise ValueError(f"actions[{a!r}]: {act} is not one of 0..{mdp.N_ACTIONS - 1}")
            chosen[self.agent_index[a]] = act
        ps, bs, acting = self.ps, self.bs, list(self.agents)
        executed, over, _, nps, nbs = self.fleet.step(ps, bs, chosen)
        measurements = {}
        if self.reward_mode == "expected":
            data, per_node = self.fleet.step_data(ps, bs, executed, self.remaining)
        else:
            data, per_node, measurements = self._sampled(ps, bs, executed)
        if self.remaining is not None:
            self.remaining = self.remaining - per_node
        self.ps, self.bs = nps, nbs
        obs = self._observations(acting)
        rewards, terms, truncs, infos = {}, {}, {}, {}
        for a in acting:
            u = self.agent_index[a]
            rewards[a] = float(data - self.penalty * over[u])
            terms[a] = bool(nbs[u] <= 0)
            truncs[a] = False
            infos[a] = {"action": int(executed[u]), "overridden": bool(over[u]), "data": float(data),
                        "position": self.fleet.worlds[u].lattice.positions[int(nps[u])].copy(),
                        "battery": nbs[u] / 2}
            if u in measurements:
                infos[a]["measurements"] = measurements[u]
        self.agents = [a for a in acting if not terms[a]]
        return obs, rewards, terms, truncs, infos

    def _sampled(self, ps, bs, executed):
        """One real step: every active UAV measures its S points (index order, one RNG); node k's slot goes
        to the UAV with the largest EXPECTED rate, and gives that UAV's measured rate / K, capped."""
        f = self.fleet
        active = [u for u in range(self.n) if bs[u] > 0]
        measured = np.zeros((self.n, f.n_nodes))
        measurements = {}
        for u in active:
            w = f.worlds[u]
            xy, g, _ = w.sample_step(int(ps[u]), int(executed[u]), self.rng)
            measured[u] = rate_from_snr_db(w.radio.snr_db(g)).mean(axis=0)
            measurements[u] = {"uav_xy": xy, "gain_db": g}
        expected = f.step_rates(ps, bs, executed)
        expected[[u for u in range(self.n) if bs[u] <= 0]] = -np.inf  # a done UAV wins no slot
        winner = f.associate(expected)
        per_node = measured[winner, np.arange(f.n_nodes)] / f.n_nodes
        if self.remaining is not None:
            per_node = np.minimum(per_node, self.remaining)
        return float(per_node.sum()), per_node, measurements

    def render(self):
        return None

    def close(self):
        pass


def with_index(state: np.ndarray, u: int, n: int) -> np.ndarray:
    """The observation of UAV u from the (..., 3n) global state: the state, then the one-hot of u."""
    state = np.asarray(state, dtype=np.float32)
    out = np.zeros(state.shape[:-1] + (4 * n,), dtype=np.float32)
    out[..., : 3 * n] = state
    out[..., 3 * n + u] = 1.0
    return out
