"""The fleet (docs/model.md section 15): several UAVs over one city, one set of nodes and one channel.

Each UAV keeps its own world (its altitude, sample points, battery) and safety controller; the fleet adds
what couples them, written once here: the slot association (node k's 1/K slot goes to the active UAV with
the highest expected rate to it, ties to the lowest index), the separation rule (UAVs at one altitude never
share a cell while both fly) and the nodes' finite data. ``Fleet.step`` is the joint MDP step the
planner, the multi-agent environment and every evaluation go through.

A fleet's rates come from the true worlds (``from_scenario``) or from a learned model (``with_rates``): the
planner and the agents see only this class, as they see only ``World`` for one UAV.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import mdp
from .safety import SafetyController
from .world import World


@dataclass(frozen=True)
class FleetFlight:
    """A joint flight as executed: per UAV its executed actions, overrides and cells (common cell ids, the
    start included, until it is done); the expected data of the fleet, and per UAV the data of the slots it
    won; ``conflicts``: steps where a UAV could not keep its separation safely (docs/model.md section 15)."""

    expected_data: float
    executed: list[list[int]]
    overridden: list[list[bool]]
    cells: list[np.ndarray]
    positions: list[np.ndarray]
    per_uav: np.ndarray
    per_node: np.ndarray
    conflicts: int


class Fleet:
    """UAVs 0..n-1: lattices, batteries, safety controllers, per-node step rates (P_u, 5, K) and node caps."""

    def __init__(self, worlds: list[World], safeties: list[SafetyController], rates: list[np.ndarray],
                 caps: np.ndarray, solo_step: list[np.ndarray] | None = None):
        if not worlds or len(worlds) != len(safeties) or len(worlds) != len(rates):
            raise ValueError("a fleet needs one world, safety controller and rate table per UAV")
        self.worlds, self.safeties = list(worlds), list(safeties)
        self.rates = [np.asarray(r, dtype=float) for r in rates]
        self.n, self.n_nodes = len(worlds), self.rates[0].shape[2]
        self.caps = np.broadcast_to(np.asarray(caps, dtype=float), (self.n_nodes,)).copy()
        self.capped = bool(np.isfinite(self.caps).any())
        # step data of a UAV flying alone: (1/K) sum_k R_{u,k}; for one UAV the world's own table (section 6)
        self.solo_step = ([np.asarray(s, dtype=float) for s in solo_step] if solo_step is not None
                          else [r.sum(axis=2) / self.n_nodes for r in self.rates])
        lat0 = worlds[0].lattice
        self.altitudes = np.array([w.altitude for w in worlds])
        self.battery_half = np.array([s.battery_half for s in safeties], dtype=int)
        # common cell ids: every UAV's lattice index mapped to UAV 0's (the starts lie on its lattice)
        self.cell_of = []
        for w in worlds:
            off = np.rint((w.lattice.positions - np.asarray(lat0.start)) / lat0.step).astype(int)
            ids = lat0.index_ij(off[:, 0], off[:, 1])
            if (ids < 0).any():
                raise ValueError("every UAV's lattice must lie on the first UAV's lattice")
            self.cell_of.append(ids)
        self.n_cells = lat0.n

    @classmethod
    def from_scenario(cls, scenario, penalty: float | None = None, cache: bool | None = None) -> "Fleet":
        """The true fleet of a scenario (one entry of [[uavs]], or its [uav], per UAV)."""
        worlds = [scenario.for_uav(u).world(cache) for u in range(len(scenario.uavs))]
        pen = scenario.penalty if penalty is None else penalty
        safeties = [SafetyController(w.lattice, w.battery_half, pen) for w in worlds]
        return cls.from_worlds(worlds, safeties, scenario.data_caps)

    @classmethod
    def from_worlds(cls, worlds, safeties, caps) -> "Fleet":
        rates = [step_rates(w) for w in worlds]
        solo = [w.step_data for w in worlds] if len(worlds) == 1 else None
        return cls(worlds, safeties, rates, caps, solo)

    def with_rates(self, rates: list[np.ndarray]) -> "Fleet":
        """The same UAVs in another world (a learned one): other per-node step rates."""
        return Fleet(self.worlds, self.safeties, rates, self.caps)

    # ---- the joint step ------------------------------------------------------------------------
    def start_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Lattice index and battery (half units) of every UAV at take-off."""
        return (np.array([w.lattice.start_index for w in self.worlds]), self.battery_half.copy())

    def shield(self, ps, bs, actions, separation: bool = True) -> tuple[list[int], list[bool], int]:
        """The actions the UAVs fly: each UAV's safety controller, then separation in index order (a UAV
        that would enter a cell a lower-index UAV at its altitude holds after the step, both still flying,
        takes its safety fallback if that cell is free, else its lowest free safe action; with none free
        it keeps its safe action and the step counts as a conflict). Done UAVs (battery 0) hover, unused."""
        executed, over, conflicts = [], [], 0
        claimed: dict[float, set[int]] = {}
        for u in range(self.n):
            p, b, a = int(ps[u]), int(bs[u]), int(actions[u])
            if b <= 0:
                executed.append(mdp.HOVER)
                over.append(False)
                continue
            s = self.safeties[u]
            a_exec, o = s.shield(p, b, a)
            taken = claimed.setdefault(float(self.altitudes[u]), set())
            if separation and self._cell_after(u, p, b, a_exec) in taken:
                safe = np.flatnonzero(s.safe[p, b])
                free = [int(c) for c in safe if self._cell_after(u, p, b, int(c)) not in taken]
                if free:
                    fb = int(s.fallback[p])
                    a_exec, o = (fb if fb in free else free[0]), True
                else:
                    conflicts += 1
            cell = self._cell_after(u, p, b, a_exec)
            if cell is not None:
                taken.add(cell)
            executed.append(int(a_exec))
            over.append(bool(o))
        return executed, over, conflicts

    def _cell_after(self, u: int, p: int, b: int, a: int):
        """The common cell UAV u holds after flying a from (p, b); None once it is done (it has landed)."""
        nxt, nb = mdp.step(self.worlds[u].lattice, p, b, a)
        return None if nb <= 0 or nxt < 0 else int(self.cell_of[u][nxt])

    def step_rates(self, ps, bs, actions) -> np.ndarray:
        """(n, K) each UAV's expected rate R_{u,k} in this step (0 for a done UAV), for flown actions."""
        out = np.zeros((self.n, self.n_nodes))
        for u in range(self.n):
            if bs[u] > 0:
                out[u] = self.rates[u][int(ps[u]), int(actions[u])]
        return out

    @staticmethod
    def associate(rates: np.ndarray) -> np.ndarray:
        """(K,) the UAV whose slot each node's is: highest expected rate, ties to the lowest index."""
        return np.argmax(rates, axis=0)

    def step_data(self, ps, bs, actions, remaining=None, rates=None) -> tuple[float, np.ndarray]:
        """The expected data of one joint step of flown actions, and per node what it gave (capped by
        ``remaining``, the nodes' data not yet collected; None: unlimited). ``rates``: the step's
        ``step_rates`` if the caller has them already."""
        active = [u for u in range(self.n) if bs[u] > 0]
        if len(active) == 1 and remaining is None:
            u = active[0]
            per_node = self.rates[u][int(ps[u]), int(actions[u])] / self.n_nodes
            return float(self.solo_step[u][int(ps[u]), int(actions[u])]), per_node
        r = self.step_rates(ps, bs, actions) if rates is None else rates
        per_node = r.max(axis=0) / self.n_nodes
        if remaining is not None:
            per_node = np.minimum(per_node, remaining)
        return float(per_node.sum()), per_node

    def step(self, ps, bs, actions, separation: bool = True):
        """One joint MDP step: (executed, overridden, conflicts, next positions, next batteries).
        ``separation=False`` relaxes the separation rule (bounds and rankings only)."""
        executed, over, conflicts = self.shield(ps, bs, actions, separation)
        nps, nbs = np.array(ps, dtype=int).copy(), np.array(bs, dtype=int).copy()
        for u in range(self.n):
            if bs[u] > 0:
                nps[u], nbs[u] = mdp.step(self.worlds[u].lattice, int(ps[u]), int(bs[u]), executed[u])
        return executed, over, conflicts, nps, nbs

    # ---- whole flights -------------------------------------------------------------------------
    def fly(self, actions: list, separation: bool = True) -> FleetFlight:
        """Fly one action sequence per UAV (each until its battery is empty) under the safety controllers and
        the separation rule, and sum the expected data (caps applied to the expected stream, section 15)."""
        seqs = [[int(a) for a in s] for s in actions]
        if len(seqs) != self.n:
            raise ValueError(f"actions: one sequence per UAV ({self.n}) needed (got {len(seqs)})")
        ps, bs = self.start_state()
        remaining = self.caps.copy() if self.capped else None
        nxt = [0] * self.n
        executed = [[] for _ in range(self.n)]
        over = [[] for _ in range(self.n)]
        cells = [[int(self.cell_of[u][ps[u]])] for u in range(self.n)]
        lat_cells = [[int(ps[u])] for u in range(self.n)]
        per_uav, per_node, total, conflicts = np.zeros(self.n), np.zeros(self.n_nodes), 0.0, 0
        while (bs > 0).any():
            chosen = []
            for u in range(self.n):
                if bs[u] <= 0:
                    chosen.append(mdp.HOVER)
                    continue
                if nxt[u] >= len(seqs[u]):
                    raise ValueError(f"actions[{u}]: ends with battery {bs[u] / 2:g} left; the episode is not over")
                a = seqs[u][nxt[u]]
                if not 0 <= a < mdp.N_ACTIONS:
                    raise ValueError(f"actions[{u}]: action {a} at step {nxt[u]} is not one of 0..{mdp.N_ACTIONS - 1}")
                chosen.append(a)
                nxt[u] += 1
            ex, ov, c, nps, nbs = self.step(ps, bs, chosen, separation)
            r = self.step_rates(ps, bs, ex)
            d, node_data = self.step_data(ps, bs, ex, remaining, rates=r)
            if remaining is not None:
                remaining = remaining - node_data
            np.add.at(per_uav, self.associate(r), node_data)  # each node's data to its slot's UAV, in node order
            per_node += node_data
            total += d
            conflicts += c
            for u in range(self.n):
                if bs[u] > 0:
                    executed[u].append(ex[u])
                    over[u].append(ov[u])
                    cells[u].append(int(self.cell_of[u][nps[u]]))
                    lat_cells[u].append(int(nps[u]))
            ps, bs = nps, nbs
        for u in range(self.n):
            if nxt[u] != len(seqs[u]):
                raise ValueError(f"actions[{u}]: sequence is longer than the episode ({nxt[u]} steps)")
        positions = [self.worlds[u].lattice.positions[np.array(lat_cells[u])] for u in range(self.n)]
        return FleetFlight(float(total), executed, over, [np.array(c) for c in cells], positions, per_uav,
                           per_node, conflicts)

    def expected_data(self, actions: list) -> float:
        return self.fly(actions).expected_data


def step_rates(world: World) -> np.ndarray:
    """(P, 5, K) the expected rate to each node of every lattice step, averaged over its S points (0 off the
    lattice): R_{u,k} of docs/model.md section 15 for every (p, a)."""
    r = world.expected_rate[world.point_index].mean(axis=2)
    return np.where(world.valid[..., None], r, 0.0)
