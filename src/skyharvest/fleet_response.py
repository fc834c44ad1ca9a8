"""One UAV's best flight against the others' fixed flights (docs/model.md section 15), exact and compiled.

The fleet planner's building block: iterated best response calls it for every UAV in turn, and the upper
bound calls it with prices in place of the others' rates. A time-indexed DP over (t, p, b): the step
reward is what the UAV adds to the others' slots at step t, sum_k max(R_{u,k} - M_{t,k}, 0) / K, and the
cells the others hold after the step are forbidden while the UAV still flies. The numpy version of the
same DP is the test oracle (tests/reference.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import mdp
from .fleet import Fleet


def horizon(fleet: Fleet) -> int:
    """Steps the longest flight can take (every step costs at least half a unit)."""
    return int(fleet.battery_half.max())


@njit(cache=True)
def _best_response_kernel(R, solo, others, occupied, cells, nbr, safe, cost, end, B):
    """The time-indexed DP of ``best_response`` as loops: the same values and ties (tests)."""
    P, A, K = R.shape
    T = B
    V_next = np.full((B + 1, P), -np.inf)
    V_next[0, end] = 0.0
    policy = np.zeros((T, B + 1, P), dtype=np.int8)
    gain = np.empty((P, A))
    V = np.empty((B + 1, P))
    for t in range(T - 1, -1, -1):
        any_m = False
        if t < others.shape[0]:
            for k in range(K):
                if others[t, k] != 0.0:
                    any_m = True
        if any_m:
            for p in range(P):
                for a in range(A):
                    g = 0.0
                    for k in range(K):
                        d = R[p, a, k] - others[t, k]
                        if d > 0.0:
                            g += d
                    gain[p, a] = g / K
        else:
            gain[:, :] = solo
        check_occ = occupied.shape[0] > t + 1
        V[:, :] = -np.inf  # battery above B - t is unreachable at step t (every step costs >= 1 half unit)
        for b in range(min(B, B - t) + 1):
            for p in range(P):
                best, arg = -np.inf, 0
                if b > 0:
                    for a in range(A):
                        nb = b - cost[a]
                        nx = nbr[p, a]
                        if nb < 0 or nx < 0 or not safe[p, b, a]:
                            continue
                        if check_occ and nb > 0 and occupied[t + 1, cells[nx]]:
                            continue
                        val = V_next[nb, nx] + gain[p, a]
                        if val > best:
                            best, arg = val, a
                policy[t, b, p] = arg
                V[b, p] = best
        V[0, :] = -np.inf
        V[0, end] = 0.0
        V_next[:, :] = V
    return V_next, policy


def best_response(fleet: Fleet, u: int, others: np.ndarray, occupied: np.ndarray | None = None):
    """UAV u's best flight given ``others`` (T, K), the best rate of the other UAVs to each node at step t,
    and ``occupied`` (T + 1, cells): cells other UAVs at u's altitude hold after step t - 1 (None: none).
    Returns (actions, marginal data); exact (time-indexed DP over (t, p, b), ties to the lowest action).
    Compiled; the same DP in numpy is its test oracle (tests/reference.py)."""
    lat, s, B = fleet.worlds[u].lattice, fleet.safeties[u], int(fleet.battery_half[u])
    occ = np.zeros((0, 1), dtype=np.bool_) if occupied is None else np.ascontiguousarray(occupied, dtype=np.bool_)
    V, policy = _best_response_kernel(np.ascontiguousarray(fleet.rates[u]), np.ascontiguousarray(fleet.solo_step[u]),
                                      np.ascontiguousarray(others, dtype=float), occ, fleet.cell_of[u].astype(np.int64),
                                      lat.neighbor.astype(np.int64), s.safe, mdp.COST_HALF.astype(np.int64),
                                      int(lat.end_index), B)
    return _walk(fleet, u, V, policy)


def _walk(fleet: Fleet, u: int, V, policy):
    lat, B = fleet.worlds[u].lattice, int(fleet.battery_half[u])
    value = float(V[B, lat.start_index])
    if not np.isfinite(value):
        raise ValueError(f"UAV {u} has no safe flight clear of the others")
    p, b, t, actions = lat.start_index, B, 0, []
    while b > 0:
        a = int(policy[t, b, p])
        actions.append(a)
        p, b = mdp.step(lat, p, b, a)
        t += 1
    return actions, value
