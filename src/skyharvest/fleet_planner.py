"""The fleet's yardstick (docs/model.md section 15): the exact joint optimum where it fits, elsewhere the best
joint plan found and a certified upper bound.

- Exact: dynamic programming over the joint state (p_1, b_1, p_2, b_2) for two UAVs (one UAV: the planner's
  DP), when the joint states fit ``limits.MAX_JOINT_STATES`` and no node has finite data.
- Best known: iterated best response. A UAV's best response to the others' fixed flights is exact: a
  time-indexed DP over (t, p, b) whose step reward is what the UAV adds to the others' slots at step t,
  sum_k max(R_{u,k} - M_{t,k}, 0) / K, with the cells they hold at t + 1 forbidden. Starting from every
  order of placing the UAVs one after another (each best-responding to those placed), the UAVs best-respond
  in turn until no response improves the fleet's data.
- Upper bound: a Lagrangian relaxation of the slot assignment. With a price mu_{t,k} >= 0 on node k's slot
  at step t, L(mu) = sum_u max_path sum_t sum_k max(R_{u,k} - mu_{t,k}, 0) / K + sum_{t,k} mu_{t,k} / K
  bounds the optimum for every mu (separation and caps relaxed; caps add the bound sum_k cap_k); mu = 0 is
  the sum of the solo optima. The prices are improved by projected subgradient steps; the least L found is
  reported.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from . import limits, mdp
from .fleet import Fleet
from .fleet_response import best_response, horizon  # noqa: F401 (re-exported)
from .planner import follow, value_table

_TOL = 1e-9


@dataclass(frozen=True)
class FleetPlan:
    """The best joint plan known: its expected data, one action list per UAV, an upper bound on the optimum
    and whether the plan is the exact optimum."""

    best_expected_data: float
    actions: list[list[int]]
    upper_bound: float
    exact: bool
    trajectories: list[np.ndarray]

    def to_json(self) -> dict:
        return {
            "best_expected_data": float(self.best_expected_data),
            "upper_bound": float(self.upper_bound),
            "exact": bool(self.exact),
            "actions": [[int(a) for a in s] for s in self.actions],
            "trajectories": [[[float(x), float(y)] for x, y in t] for t in self.trajectories],
        }


# ---- one UAV against fixed others: fleet_response.best_response ------------------------------------
def _trace(fleet: Fleet, plans: dict[int, list[int]], skip: int):
    """The others' (T, K) best rates and (T + 1, cells) held cells per altitude, from their executed plans."""
    T = horizon(fleet)
    best = np.zeros((T, fleet.n_nodes))
    held = {}
    for v, acts in plans.items():
        if v == skip or acts is None:
            continue
        lat = fleet.worlds[v].lattice
        p, b = lat.start_index, int(fleet.battery_half[v])
        occ = held.setdefault(float(fleet.altitudes[v]), np.zeros((T + 1, fleet.n_cells), dtype=bool))
        occ[0, fleet.cell_of[v][p]] = True
        for t, a in enumerate(acts):
            best[t] = np.maximum(best[t], fleet.rates[v][p, a])
            p, b = mdp.step(lat, p, b, a)
            if b > 0:
                occ[t + 1, fleet.cell_of[v][p]] = True
    return best, held.get(float(fleet.altitudes[skip]))


def iterated_best_response(fleet: Fleet, orders=None, rounds: int = 20, seed: int = 0, starts=()):
    """The best joint plan of best-response dynamics from several placement orders (all of them up to 4
    UAVs, else 24 seeded random ones) and from ``starts`` (joint plans to improve, e.g. the Lagrangian
    bound's flights). Returns (value, actions per UAV)."""
    n = fleet.n
    if orders is None:
        if n <= 4:
            orders = list(itertools.permutations(range(n)))
        else:
            rng = np.random.default_rng(seed)
            orders = [tuple(range(n))] + [tuple(rng.permutation(n)) for _ in range(23)]
    best_val, best_plan = -np.inf, None
    begins = []
    for order in orders:
        plans: dict[int, list[int] | None] = {u: None for u in range(n)}
        try:
            for u in order:
                others, occ = _trace(fleet, plans, u)
                plans[u] = best_response(fleet, u, others, occ)[0]
        except ValueError:  # those placed first leave a UAV no flight clear of them: another order may not
            continue
        begins.append((order, plans))
    begins += [(tuple(range(n)), {u: list(p[u]) for u in range(n)}) for p in starts]
    for order, plans in begins:
        value, plans = _improve(fleet, plans, order, rounds)
        if np.isfinite(value) and value > best_val + _TOL:
            best_val, best_plan = value, [plans[u] for u in range(n)]
    if best_plan is None:
        raise ValueError("no joint plan found: every placement order leaves some UAV no flight clear of the others")
    return best_val, best_plan


def _improve(fleet: Fleet, plans: dict, order, rounds: int):
    """Best responses in ``order`` until a round improves nothing (a plan with conflicts is worth -inf, so
    its first round replaces every UAV's flight by one clear of those before it)."""
    value = _joint_value(fleet, plans)
    for _ in range(rounds):
        improved = False
        for u in order:
            others, occ = _trace(fleet, plans, u)
            cand = dict(plans)
            try:
                cand[u] = best_response(fleet, u, others, occ)[0]
            except ValueError:  # no flight clear of the others as they fly now: u keeps its own
                continue
            v = _joint_value(fleet, cand)
            if v > value + _TOL or (not np.isfinite(value) and cand[u] != plans[u]):
                plans, value, improved = cand, v, True
        if not improved:
            break
    return value, plans


def _joint_value(fleet: Fleet, plans) -> float:
    """The fleet's data of a joint plan; -inf unless it flies as planned (no override, no conflict)."""
    try:
        flight = fleet.fly([plans[u] for u in range(fleet.n)])
    except ValueError:  # an override changed a battery: the plan does not fly as written
        return -np.inf
    return flight.expected_data if flight.conflicts == 0 and not any(any(o) for o in flight.overridden) else -np.inf


# ---- bounds ---------------------------------------------------------------------------------------
def solo_table(fleet: Fleet, u: int) -> tuple[np.ndarray, np.ndarray]:
    """UAV u flying alone: the planner's value and policy tables over its solo step data."""
    w = fleet.worlds[u]
    return value_table(SimpleNamespace(lattice=w.lattice, step_data=fleet.solo_step[u]), fleet.safeties[u])


def solo_optimum(fleet: Fleet, u: int) -> float:
    V, _ = solo_table(fleet, u)
    return float(V[fleet.battery_half[u], fleet.worlds[u].lattice.start_index])


def upper_bound(fleet: Fleet, iterations: int = 60, target: float | None = None, flights: list | None = None) -> float:
    """A certified upper bound on the joint optimum: the least Lagrangian dual value found (mu = 0: the sum of
    the solo optima), and sum_k cap_k when every node's data is finite. ``target``: the best plan's value,
    used for the step size (Polyak); the bound stops improving once it is within 1e-9 of it. ``flights``: a
    list that receives each iteration's joint flight (the UAVs' best flights at those prices), candidate
    plans for ``iterated_best_response``."""
    T, K = horizon(fleet), fleet.n_nodes
    mu = np.zeros((T, K))
    best = np.inf
    for it in range(iterations + 1):
        total, claims, joint = float(mu.sum()) / K, np.zeros((T, K)), []
        for u in range(fleet.n):
            acts, v = best_response(fleet, u, mu)
            total += v
            claims += _claims(fleet, u, acts, mu, T)
            joint.append(acts)
        if flights is not None:
            flights.append(joint)
        best = min(best, total)
        if target is not None and best - target <= 1e-9 * max(1.0, abs(target)):
            break
        g = (1.0 - claims) / K  # subgradient of L at mu
        norm = float((g * g).sum())
        if norm == 0 or it == iterations:
            break
        gap = (total - target) if target is not None else 0.05 * total
        mu = np.maximum(mu - max(gap, 1e-12) / norm * g, 0.0)
    if np.isfinite(fleet.caps).all():
        best = min(best, float(fleet.caps.sum()))
    return best


def _claims(fleet: Fleet, u: int, acts, mu, T) -> np.ndarray:
    """(T, K) 1 where UAV u's flight takes node k's slot at step t at price mu (R > mu)."""
    out = np.zeros((T, fleet.n_nodes))
    lat, p, b = fleet.worlds[u].lattice, fleet.worlds[u].lattice.start_index, int(fleet.battery_half[u])
    for t, a in enumerate(acts):
        out[t] = fleet.rates[u][p, a] > mu[t]
        p, b = mdp.step(lat, p, b, a)
    return out


# ---- exact ---------------------------------------------------------------------------------------
def joint_states(fleet: Fleet) -> int:
    return int(np.prod([w.lattice.n for w in fleet.worlds]) * np.prod(fleet.battery_half + 1))


def exact_fits(fleet: Fleet) -> bool:
    return fleet.n <= 2 and not fleet.capped and joint_states(fleet) <= limits.MAX_JOINT_STATES


def joint_optimum(fleet: Fleet) -> tuple[float, list[list[int]]]:
    """The exact joint optimum of one or two UAVs (no finite data): DP over (b_1, b_2, p_1, p_2)."""
    if not exact_fits(fleet):
        raise ValueError("the exact joint DP needs at most 2 UAVs, no finite node data and at most "
                         f"{limits.MAX_JOINT_STATES:,} joint states (got {joint_states(fleet):,})")
    tables = [solo_table(fleet, u) for u in range(fleet.n)]  # each UAV alone: also once the other is done
    if fleet.n == 1:
        (V, pol), lat, B = tables[0], fleet.worlds[0].lattice, int(fleet.battery_half[0])
        return float(V[B, lat.start_index]), [follow(lat, pol, lat.start_index, B)]
    (l1, l2), (s1, s2) = [w.lattice for w in fleet.worlds], fleet.safeties
    B1, B2 = (int(b) for b in fleet.battery_half)
    P1, P2, K = l1.n, l2.n, fleet.n_nodes
    solo = [V for V, _ in tables]
    R1, R2 = fleet.rates
    same_alt = fleet.altitudes[0] == fleet.altitudes[1]
    c1, c2 = fleet.cell_of
    V = np.full((B1 + 1, B2 + 1, P1, P2), -np.inf)
    pol = np.zeros((B1 + 1, B2 + 1, P1, P2), dtype=np.int8)
    V[0, :, l1.end_index, :] = solo[1]  # UAV 0 done: UAV 1 alone
    V[:, 0, :, l2.end_index] = solo[0]
    V[0, 0] = -np.inf
    V[0, 0, l1.end_index, l2.end_index] = 0.0
    # joint step data of every (p1, a1, p2, a2), both flying
    J = np.zeros((P1, mdp.N_ACTIONS, P2, mdp.N_ACTIONS))
    for k in range(K):
        J += np.maximum(R1[:, :, k][:, :, None, None], R2[:, :, k][None, None, :, :])
    J /= K
    n1, n2 = l1.neighbor, l2.neighbor
    for tot in range(2, B1 + B2 + 1):
        for b1 in range(max(1, tot - B2), min(B1, tot - 1) + 1):
            b2 = tot - b1
            q = np.full((P1, P2, mdp.N_ACTIONS * mdp.N_ACTIONS), -np.inf)
            for a1 in range(mdp.N_ACTIONS):
                nb1 = b1 - mdp.COST_HALF[a1]
                if nb1 < 0:
                    continue
                ok1 = s1.safe[:, b1, a1]
                for a2 in range(mdp.N_ACTIONS):
                    nb2 = b2 - mdp.COST_HALF[a2]
                    if nb2 < 0:
                        continue
                    ok = ok1[:, None] & s2.safe[:, b2, a2][None, :]
                    x1, x2 = np.maximum(n1[:, a1], 0), np.maximum(n2[:, a2], 0)
                    if same_alt and nb1 > 0 and nb2 > 0:
                        ok &= c1[x1][:, None] != c2[x2][None, :]
                    val = J[:, a1, :, a2] + V[nb1, nb2][x1[:, None], x2[None, :]]
                    q[:, :, a1 * mdp.N_ACTIONS + a2] = np.where(ok, val, -np.inf)
            pol[b1, b2] = np.argmax(q, axis=2)
            V[b1, b2] = np.take_along_axis(q, pol[b1, b2][..., None].astype(np.int64), axis=2)[..., 0]
    p1, p2 = l1.start_index, l2.start_index
    value = float(V[B1, B2, p1, p2])
    acts = [[], []]
    b1, b2 = B1, B2
    while b1 > 0 and b2 > 0:
        j = int(pol[b1, b2, p1, p2])
        a1, a2 = divmod(j, mdp.N_ACTIONS)
        acts[0].append(a1)
        acts[1].append(a2)
        p1, b1 = mdp.step(l1, p1, b1, a1)
        p2, b2 = mdp.step(l2, p2, b2, a2)
    for u, (p, b) in ((0, (p1, b1)), (1, (p2, b2))):  # the one still flying finishes alone
        acts[u] += follow(fleet.worlds[u].lattice, tables[u][1], p, b)
    return value, acts


PRIMAL_STARTS = 8  # the bound's flights improved into joint plans (the best of them by their relaxed value)


def json_key(plans) -> tuple:
    return tuple(tuple(int(a) for a in p) for p in plans)


def _relaxed_value(fleet: Fleet, plans) -> float:
    """A joint flight's data with separation ignored (conflicting flights are ranked, not refused)."""
    return fleet.fly(plans, separation=False).expected_data


# ---- the yardstick ------------------------------------------------------------------------------------
def best_plan(fleet: Fleet, exact: bool | None = None, bound_iterations: int = 60) -> FleetPlan:
    """The fleet's yardstick: the exact optimum where ``exact_fits`` (or ``exact`` asks), else the best joint
    plan of iterated best response, with the upper bound (equal to the value when exact)."""
    use_exact = exact_fits(fleet) if exact is None else bool(exact)
    if use_exact:
        value, actions = joint_optimum(fleet)
        value = fleet.fly(actions).expected_data
        bound = value
    else:
        value, actions = iterated_best_response(fleet)
        flights: list = []
        bound = upper_bound(fleet, bound_iterations, target=value, flights=flights)
        # the bound's flights coordinate through the prices: improved by best responses, they are more starts
        distinct = {json_key(f): f for f in flights[1:]}
        ranked = sorted(distinct.values(), key=lambda f: -_relaxed_value(fleet, f))[:PRIMAL_STARTS]
        try:
            v2, a2 = iterated_best_response(fleet, orders=[], starts=ranked)
        except ValueError:  # none of the bound's flights could be made clear
            v2 = -np.inf
        if v2 > value + _TOL:
            value, actions = v2, a2
        bound = max(bound, value)
    flight = fleet.fly(actions)
    return FleetPlan(float(value), actions, float(bound), bool(use_exact or bound - value <= 1e-9 * max(1, value)),
                     flight.positions)
