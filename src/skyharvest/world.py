"""The world: city + nodes + channel, and everything fixed about it tabulated per lattice step.

A ``World`` answers, for every lattice position p and action a (docs/model.md section 6), the S sample points of
the step, their LoS flags and mean gains towards every node, and the step's expected data E[C]. The true
world holds the true nodes and the true channel; a learned world (``learn.learned_world``) holds anchors,
estimated positions and a learned channel. The environment and the planner see only this class.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from .channel import (Channel, PositionalChannel, Radio, expected_rate, expected_rate_interpolated, link_geometry,
                      rate_from_snr_db)
from .city import City
# The actions live in mdp; ACTION_NAMES, COST_HALF and HOVER are re-exported for modules importing them from here.
from .mdp import ACTION_NAMES, ACTIONS, COST_HALF, HOVER  # noqa: F401

_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class Lattice:
    """UAV positions start + step*(i, j) inside the map, with moves, and Manhattan distance to the end."""

    start: tuple[float, float]
    end: tuple[float, float]
    step: float
    size: tuple[float, float]

    @cached_property
    def _ij_range(self):
        (sx, sy), (lx, ly), c = self.start, self.size, self.step
        i0, i1 = -int(np.floor(sx / c + _TOL)), int(np.floor((lx - sx) / c + _TOL))
        j0, j1 = -int(np.floor(sy / c + _TOL)), int(np.floor((ly - sy) / c + _TOL))
        return i0, i1, j0, j1

    @property
    def shape(self) -> tuple[int, int]:
        i0, i1, j0, j1 = self._ij_range
        return i1 - i0 + 1, j1 - j0 + 1

    @cached_property
    def ij(self) -> np.ndarray:
        """(P, 2) integer offsets from the start; p = (i - i0) * ny + (j - j0)."""
        i0, i1, j0, j1 = self._ij_range
        gi, gj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        return np.stack([gi.ravel(), gj.ravel()], axis=1)

    @cached_property
    def positions(self) -> np.ndarray:
        return np.asarray(self.start) + self.step * self.ij

    @property
    def n(self) -> int:
        return len(self.ij)

    def index_ij(self, i, j):
        """Lattice index of offsets (i, j), -1 where off the lattice."""
        i0, i1, j0, j1 = self._ij_range
        i, j = np.asarray(i), np.asarray(j)
        ok = (i >= i0) & (i <= i1) & (j >= j0) & (j <= j1)
        return np.where(ok, (i - i0) * (j1 - j0 + 1) + (j - j0), -1)

    def index(self, xy) -> int:
        k = (np.asarray(xy, dtype=float) - np.asarray(self.start)) / self.step
        if np.any(np.abs(k - np.round(k)) > 1e-6):
            raise ValueError(f"{list(xy)} is not on the lattice")
        p = int(self.index_ij(int(round(k[0])), int(round(k[1]))))
        if p < 0:
            raise ValueError(f"{list(xy)} is outside the map")
        return p

    @cached_property
    def start_index(self) -> int:
        return self.index(self.start)

    @cached_property
    def end_index(self) -> int:
        return self.index(self.end)

    @cached_property
    def neighbor(self) -> np.ndarray:
        """(P, 5) lattice index after each action, -1 where the move leaves the map."""
        nij = self.ij[:, None, :] + ACTIONS[None, :, :]
        return self.index_ij(nij[..., 0], nij[..., 1])

    @cached_property
    def dist_to_end(self) -> np.ndarray:
        """Moves (|di| + |dj|) from each position to the end."""
        return np.abs(self.ij - self.ij[self.end_index]).sum(axis=1)


def _step_points(lat: Lattice, S: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unique sample points of every step (U, 2), each step's S of them as indices (P, 5, S), and which
    steps stay on the lattice (P, 5); cached, read-only: every world drawn on one lattice shares them."""
    return _step_points_of(tuple(lat.start), tuple(lat.end), float(lat.step), tuple(lat.size), int(S))


@lru_cache(maxsize=16)
def _step_points_of(start, end, step, size, S):
    lat = Lattice(start, end, step, size)
    valid = lat.neighbor >= 0  # (P, 5)
    # Sample points on a (P, 5, S) grid of lattice offsets, in units of step/S, so shared points match:
    # sample s of a step sits at v + (s/S) a.
    sub = lat.ij[:, None, None, :] * S + ACTIONS[None, :, None, :] * np.arange(1, S + 1)[None, None, :, None]
    sub = np.where(valid[..., None, None], sub, lat.ij[:, None, None, :] * S)
    keys, point_index = np.unique(sub.reshape(-1, 2), axis=0, return_inverse=True)
    out = (point_index.reshape(valid.shape + (S,)), np.asarray(lat.start) + keys * (lat.step / S), valid)
    for a in out:
        a.setflags(write=False)
    return out


class World:
    """Everything the environment and the planner need, for one set of node positions and one channel."""

    def __init__(
        self,
        city: City,
        lattice: Lattice,
        altitude: float,
        samples_per_step: int,
        battery: float,
        nodes_xy: np.ndarray,
        known: np.ndarray,
        node_height: float,
        channel: Channel | PositionalChannel,
        radio: Radio,
        los_index=None,
        name: str = "world",
        rates: str = "exact",
        base: "World | None" = None,
    ):
        """``rates``: "exact" quadrature (the true world) or "interpolated" (``expected_rate_interpolated``,
        within 1e-8: learned and posterior-sampled worlds, where the many links share two sigmas).
        ``base``: a world on the same lattice, altitude and map whose LoS columns are reused for the nodes
        that sit where its nodes sit (a posterior draw moves only the unknown nodes); same flags either way."""
        from .geometry import LosIndex

        self.city = city
        self.lattice = lattice
        self.altitude = float(altitude)
        self.samples_per_step = int(samples_per_step)
        self.battery = float(battery)
        self.battery_half = int(round(2 * battery))
        self.nodes_xy = np.asarray(nodes_xy, dtype=float).reshape(-1, 2)
        self.known = np.asarray(known, dtype=bool)
        self.node_height = float(node_height)
        self.channel = channel
        self.radio = radio
        self.los_index = los_index if los_index is not None else LosIndex(city)
        self.name = name
        if rates not in ("exact", "interpolated"):
            raise ValueError(f"rates must be 'exact' or 'interpolated' (got {rates!r})")
        self.rates = rates
        self._tabulate(base)

    @classmethod
    def from_scenario(cls, scenario, nodes_xy=None, channel=None, name: str = "true world",
                      uav_map: bool = False, rates: str = "exact", base: "World | None" = None) -> "World":
        """The true world of a scenario, or the same scenario with other node positions or channel.

        ``uav_map``: LoS against the map the UAV knows (``scenario.uav_city``) instead of the true city: the
        world the UAV believes in (a learned world). Both are the same city without [map_errors].
        """
        u = scenario.uav
        return cls(
            city=scenario.uav_city if uav_map else scenario.city,
            lattice=Lattice(tuple(u.start), tuple(u.end), u.step, scenario.city.size),
            altitude=u.altitude,
            samples_per_step=u.samples_per_step,
            battery=u.battery,
            nodes_xy=scenario.nodes_xy if nodes_xy is None else nodes_xy,
            known=scenario.known,
            node_height=scenario.node_height,
            channel=scenario.channel if channel is None else channel,
            radio=scenario.radio,
            los_index=scenario.uav_los_index if uav_map else scenario.los_index,
            name=name,
            rates=rates,
            base=base,
        )

    def with_nodes(self, nodes_xy, channel=None, name: str = "world") -> "World":
        return World(self.city, self.lattice, self.altitude, self.samples_per_step, self.battery,
                     nodes_xy, self.known, self.node_height, self.channel if channel is None else channel,
                     self.radio, self.los_index, name)

    @property
    def n_nodes(self) -> int:
        return len(self.nodes_xy)

    @property
    def nodes_xyz(self) -> np.ndarray:
        return np.column_stack([self.nodes_xy, np.full(self.n_nodes, self.node_height)])

    def _tabulate(self, base: "World | None" = None) -> None:
        self.point_index, self.points_xy, self.valid = _step_points(self.lattice, self.samples_per_step)
        uav = np.column_stack([self.points_xy, np.full(len(self.points_xy), self.altitude)])
        nodes = self.nodes_xyz
        self.los = self._los(uav, nodes, base)  # (U, K)
        d, phi = link_geometry(uav[:, None, :], nodes[None, :, :])
        self.distance, self.elevation = d, phi
        link_gains = getattr(self.channel, "link_gains_db", None)
        if link_gains is not None:  # a channel known only at positions (ray tracing) tabulates itself
            self.mean_gain_db = np.asarray(link_gains(uav, nodes, self.los), dtype=float)
        else:
            self.mean_gain_db = np.asarray(self.channel.mean_gain_db(d, phi, self.los), dtype=float)
        self.sigma_db = np.broadcast_to(np.asarray(self.channel.sigma_db(self.los), dtype=float), d.shape)
        rate_of = expected_rate_interpolated if self.rates == "interpolated" else expected_rate
        self.expected_rate = rate_of(self.mean_gain_db, self.sigma_db, self.radio)  # (U, K)
        per_point = self.expected_rate.mean(axis=1)  # (1/K) sum_k
        step = per_point[self.point_index].mean(axis=2)  # (1/S) sum_s
        self.step_data = np.where(self.valid, step, 0.0)  # E[C] per (p, a); 0 off the lattice

    def _los(self, uav: np.ndarray, nodes: np.ndarray, base: "World | None") -> np.ndarray:
        """(U, K) LoS flags; the columns of nodes where ``base`` has the same node are copied from it (when
        ``base`` has the same lattice, altitude, map and node count; else all are traced)."""
        key = lambda w: (w.lattice.start, w.lattice.end, w.lattice.step, w.lattice.size, w.altitude,  # noqa: E731
                         w.samples_per_step, w.node_height, w.n_nodes)
        if base is None or base.los_index is not self.los_index or key(base) != key(self):
            return self.los_index.los_matrix(uav, nodes)
        moved = np.flatnonzero((self.nodes_xy != base.nodes_xy).any(axis=1))
        los = base.los.copy()
        if len(moved):
            los[:, moved] = self.los_index.los_matrix(uav, nodes[moved])
        return los

    # ---- one real step -------------------------------------------------------------------------
    def sample_step(self, p: int, a: int, rng: np.random.Generator):
        """Fly one step for real: measured gains (S, K) in dB with i.i.d. shadowing, and the data C."""
        idx = self.point_index[p, a]
        mu = self.mean_gain_db[idx]
        g = mu + self.sigma_db[idx] * rng.standard_normal(mu.shape)
        data = float(rate_from_snr_db(self.radio.snr_db(g)).mean())  # (1/S) sum_s (1/K) sum_k
        return self.points_xy[idx], g, data

    def step_points(self, p: int, a: int) -> np.ndarray:
        return self.points_xy[self.point_index[p, a]]
