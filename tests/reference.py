"""From-scratch references for the tests, written from docs/model.md sections 4-7 and never from the package's tables.

Nothing here touches ``World``, ``SafetyController``, ``planner`` or ``channel``: sample points, lattice
moves and the battery rule are recomputed in metres, LoS by the slab-test oracle (``los_reference``, held
to brute force in test_geometry), mean gains and rates from the formulas of docs/model.md, and the expected rate by
its own 80-point Gauss-Hermite rule (the package uses 32 points).
"""

from __future__ import annotations

import numpy as np

from skyharvest import mdp
from skyharvest.geometry import los_reference

MOVES = {0: (0, 0), 1: (1, 0), 2: (-1, 0), 3: (0, 1), 4: (0, -1)}


def step_points(scenario, xy, a) -> np.ndarray:
    """The S sample points v + (s/S) a c, s = 1..S, of one step (hover: S times v)."""
    u = scenario.uav
    s = np.arange(1, u.samples_per_step + 1)[:, None] / u.samples_per_step
    return np.asarray(xy, float)[None, :] + s * u.step * np.asarray(MOVES[int(a)], float)[None, :]


def links(scenario, points_xy, nodes_xy=None):
    """(mean gain dB, sigma dB, LoS) of every (point, node) link, shapes (S, K)."""
    ch = scenario.spec.channel
    nodes = np.asarray(scenario.nodes_xy if nodes_xy is None else nodes_xy, float)
    S, K = len(points_xy), len(nodes)
    uav = np.column_stack([points_xy, np.full(S, scenario.uav.altitude)])
    nod = np.column_stack([nodes, np.full(K, ch.node_height)])
    a = np.repeat(uav, K, axis=0)
    b = np.tile(nod, (S, 1))
    los = los_reference(scenario.city.boxes, a, b).reshape(S, K)
    d = np.linalg.norm(a - b, axis=1).reshape(S, K)
    alpha = np.where(los, ch.los.alpha, ch.nlos.alpha)
    beta = np.where(los, ch.los.beta_db, ch.nlos.beta_db)
    sigma = np.where(los, ch.los.sigma_db, ch.nlos.sigma_db)
    return beta - 10.0 * alpha * np.log10(d), sigma, los


def rate(gain_db, scenario) -> np.ndarray:
    ch = scenario.spec.channel
    return np.log2(1.0 + 10.0 ** ((ch.tx_power_dbm + np.asarray(gain_db) - ch.noise_dbm) / 10.0))


def expected_rate(mean_db, sigma_db, scenario, order: int = 80) -> np.ndarray:
    x, w = np.polynomial.hermite.hermgauss(order)
    g = np.asarray(mean_db)[..., None] + np.sqrt(2.0) * np.asarray(sigma_db)[..., None] * x
    return (rate(g, scenario) * w).sum(axis=-1) / np.sqrt(np.pi)


def step_expected_data(scenario, xy, a) -> float:
    """E[C] of one step: (1/S) sum_s sum_k (1/K) E log2(1 + SNR)."""
    mu, sigma, _ = links(scenario, step_points(scenario, xy, a))
    return float(expected_rate(mu, sigma, scenario).mean())


def step_sampled_data(scenario, xy, a, z) -> float:
    """C of one step for standard-normal shadowing draws z of shape (S, K): gain = mean + sigma z."""
    mu, sigma, _ = links(scenario, step_points(scenario, xy, a))
    return float(rate(mu + sigma * z, scenario).mean())


def on_lattice(scenario, xy) -> bool:
    lx, ly = scenario.city.size
    return -1e-9 <= xy[0] <= lx + 1e-9 and -1e-9 <= xy[1] <= ly + 1e-9


def moves_to_end(scenario, xy) -> int:
    u = scenario.uav
    return int(round(abs(xy[0] - u.end[0]) / u.step + abs(xy[1] - u.end[1]) / u.step))


def safe(scenario, xy, b_half, a) -> bool:
    """docs/model.md section 7: v + a on the map and b - cost(a) >= 2 * dist(v + a) (battery in half units)."""
    nxt = np.asarray(xy, float) + scenario.uav.step * np.asarray(MOVES[int(a)], float)
    cost = 1 if a == 0 else 2
    return on_lattice(scenario, nxt) and b_half - cost >= 2 * moves_to_end(scenario, nxt)


def fallback(scenario, xy) -> int:
    """First action of the shortest path of docs/model.md section 7: hover at v_F, else along x toward v_F, else along y."""
    ex, ey = scenario.uav.end
    if abs(xy[0] - ex) > 1e-9:
        return 1 if ex > xy[0] else 2
    if abs(xy[1] - ey) > 1e-9:
        return 3 if ey > xy[1] else 4
    return 0


def shield(scenario, xy, b_half, a) -> tuple[int, bool]:
    return (int(a), False) if safe(scenario, xy, b_half, a) else (fallback(scenario, xy), True)


def move(scenario, xy, a) -> np.ndarray:
    return np.asarray(xy, float) + scenario.uav.step * np.asarray(MOVES[int(a)], float)


def trajectory_value(scenario, actions, allow_override: bool = False) -> float:
    """Expected data of a chosen action sequence flown from v_I under the safety controller (docs/model.md sections 6-8)."""
    xy, b = np.asarray(scenario.uav.start, float), int(round(2 * scenario.uav.battery))
    total = 0.0
    for a in actions:
        assert b > 0, "the sequence is longer than the episode"
        a_exec, over = shield(scenario, xy, b, a)
        assert allow_override or not over, f"action {a} at {xy.tolist()} (battery {b / 2}) is unsafe"
        total += step_expected_data(scenario, xy, a_exec)
        xy, b = move(scenario, xy, a_exec), b - (1 if a_exec == 0 else 2)
    assert b == 0 and np.allclose(xy, scenario.uav.end), "the episode must end at v_F with an empty battery"
    return total


# ---- fleets (docs/model.md section 15) ----------------------------------------------------------------
def best_response_reference(fleet, u: int, others: np.ndarray, occupied: np.ndarray | None = None):
    """``fleet_response.best_response`` in numpy, vectorised over (b, p): its slow reference (same values to
    rounding, same ties)."""
    lat, s, B = fleet.worlds[u].lattice, fleet.safeties[u], int(fleet.battery_half[u])
    P, K = lat.n, fleet.n_nodes
    R = fleet.rates[u]  # (P, 5, K)
    T = B  # a flight of B half units takes at most B steps
    nbr = lat.neighbor
    cells = fleet.cell_of[u]
    V_next = np.full((B + 1, P), -np.inf)  # V at t = T: only "done at the end"
    V_next[0, lat.end_index] = 0.0
    policy = np.zeros((T, B + 1, P), dtype=np.int8)
    bs = np.arange(B + 1)
    for t in range(T - 1, -1, -1):
        m = others[t] if t < len(others) else np.zeros(K)
        gain = np.maximum(R - m, 0.0).sum(axis=2) / K if m.any() else fleet.solo_step[u]  # (P, 5)
        q = np.full((B + 1, P, mdp.N_ACTIONS), -np.inf)
        for a in range(mdp.N_ACTIONS):
            c = int(mdp.COST_HALF[a])
            nb = bs - c  # (B+1,)
            ok_b = nb >= 0
            nxt = nbr[:, a]  # (P,)
            ok = s.safe[:, :, a].T & ok_b[:, None] & (nxt >= 0)[None, :]  # (B+1, P)
            if occupied is not None and t + 1 < len(occupied):
                blocked = occupied[t + 1][cells[np.maximum(nxt, 0)]] & (nxt >= 0)  # (P,)
                ok &= ~(blocked[None, :] & (nb > 0)[:, None])
            val = V_next[np.clip(nb, 0, B)[:, None], np.maximum(nxt, 0)[None, :]] + gain[:, a][None, :]
            q[..., a] = np.where(ok, val, -np.inf)
        pol = np.argmax(q, axis=2)
        V = np.take_along_axis(q, pol[..., None], axis=2)[..., 0]
        V[0] = -np.inf
        V[0, lat.end_index] = 0.0  # done: battery 0 at the end
        policy[t] = pol
        V_next = V
    from skyharvest.fleet_response import _walk

    return _walk(fleet, u, V_next, policy)
