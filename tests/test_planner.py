"""The DP optimum: the conformance value of docs/model.md section 9, brute-force enumeration, and flight evaluation."""

import numpy as np
import pytest

from skyharvest.planner import expected_data, fly, optimal_plan
from skyharvest.safety import SafetyController
from skyharvest.scenario import scenario_from_dict
from skyharvest.world import COST_HALF

from conftest import tiny_scenario_dict


def test_paper_conformance_value(paper_world):
    plan = optimal_plan(paper_world)
    assert plan.expected_data == pytest.approx(130.8009, abs=5e-5)  # docs/model.md section 9, to its printed digits
    assert plan.expected_data == pytest.approx(130.80092633, rel=1e-8)  # regression on our own value
    traj = plan.trajectory
    assert tuple(traj[0]) == (100.0, 100.0) and tuple(traj[-1]) == (300.0, 400.0)
    hovers = [tuple(a) for a, b in zip(traj[:-1], traj[1:]) if np.all(a == b)]
    assert hovers == [(200.0, 250.0)] * 20  # docs/model.md section 9: hover 20 steps at (200, 250)
    assert expected_data(paper_world, plan.actions) == pytest.approx(plan.expected_data, rel=1e-12)


def brute_force(world, safety):
    """Every safe action sequence, enumerated depth first."""
    nbr = world.lattice.neighbor
    best = [-np.inf, None]

    def go(p, b, acc, seq):
        if b == 0:
            assert p == world.lattice.end_index
            if acc > best[0]:
                best[:] = [acc, list(seq)]
            return
        for a in np.flatnonzero(safety.safe[p, b]):
            seq.append(int(a))
            go(int(nbr[p, a]), b - int(COST_HALF[a]), acc + world.step_data[p, a], seq)
            seq.pop()

    go(world.lattice.start_index, safety.battery_half, 0.0, [])
    return best


@pytest.mark.parametrize("battery,start,end", [(4.0, (50, 50), (100, 50)), (3.5, (0, 0), (50, 100)),
                                               (4.0, (100, 100), (100, 100)), (2.5, (0, 150), (50, 150))])
def test_dp_equals_brute_force(battery, start, end):
    world = scenario_from_dict(tiny_scenario_dict(battery=battery, start=start, end=end), "tiny").world()
    safety = SafetyController(world.lattice, world.battery_half)
    best, seq = brute_force(world, safety)
    plan = optimal_plan(world, safety)
    assert plan.expected_data == pytest.approx(best, rel=1e-12)
    assert expected_data(world, plan.actions) == pytest.approx(best, rel=1e-12)
    assert expected_data(world, seq) == pytest.approx(best, rel=1e-12)


def test_fly_applies_safety_controller(paper_world):
    # Always "left": the controller must override and bring the UAV to v_F anyway.
    f = fly(paper_world, [2] * 40, ignore_extra=True)
    assert tuple(f.trajectory[-1]) == (300.0, 400.0)
    assert any(f.overridden) and not all(f.overridden)
    assert sum(COST_HALF[a] for a in f.executed) == paper_world.battery_half
    total = 0.0
    p = paper_world.lattice.start_index
    for a in f.executed:
        total += paper_world.step_data[p, a]
        p = paper_world.lattice.neighbor[p, a]
    assert f.expected_data == pytest.approx(total)


def test_fly_rejects_wrong_lengths(paper_world):
    with pytest.raises(ValueError, match="battery"):
        fly(paper_world, [0] * 3)
    with pytest.raises(ValueError, match="longer"):
        fly(paper_world, [0] * 41)
    f = fly(paper_world, [0] * 41, ignore_extra=True)
    assert len(f.executed) < 41 and tuple(f.trajectory[-1]) == (300.0, 400.0)
    with pytest.raises(ValueError, match="not one of"):
        fly(paper_world, [7] * 40)


def test_optimum_bounds_every_flight(paper_world):
    rng = np.random.default_rng(3)
    opt = optimal_plan(paper_world).expected_data
    for _ in range(50):
        assert expected_data(paper_world, rng.integers(0, 5, 40), ignore_extra=True) <= opt + 1e-9
