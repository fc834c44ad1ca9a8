"""The ray-traced true channel (Sionna RT) against closed forms, on scenes small enough to trace in seconds.

References: free space (lambda / 4 pi d)^2; the two-ray model (LoS + ground reflection with the Fresnel TM
coefficient of the ITU-R P.2040 ground, computed here from the recommendation's table); Sionna's own
PathSolver (an exact image-method solver, independent of the radio-map solver the channel uses) for the
presence and the gain of the LoS path. None of these tests is skipped: CI installs the raytracing extra
and LLVM 19 (``make setup``).
"""

import math

import numpy as np
import pytest

from skyharvest import gain_cache
from skyharvest.channel import expected_rate
from skyharvest.planner import optimal_plan
from skyharvest.raytracing import ITU_MATERIALS, free_space_gain, import_sionna, wavelength
from skyharvest.scenario import scenario_from_dict

EPS0 = 8.8541878128e-12
# ITU-R P.2040-3 Table 3, medium dry ground (1-10 GHz): eta' = a f^b, sigma = c f^d (f in GHz)
MEDIUM_DRY_GROUND = (15.0, -0.1, 0.035, 1.63)


pytestmark = pytest.mark.usefixtures("private_cache")  # conftest.py: every test its own cache


def rt_scenario(buildings=(), raytracing=None, nodes=((30.0, 40.0), (90.0, 10.0)), altitude=30.0, step=25.0,
                samples_per_step=5, node_height=1.5, size=(100.0, 100.0)):
    """A 100 m empty (or hand-built) city, lattice 5 x 5, 5 m between sample points."""
    city = ({"generator": {"size": list(size), "fill": 0.0}} if not buildings else None)
    d = {
        "uav": {"start": [0.0, 0.0], "end": [100.0, 100.0], "altitude": altitude, "step": step, "battery": 8.0,
                "samples_per_step": samples_per_step},
        "channel": {"model": "raytraced", "tx_power_dbm": 20.0, "noise_dbm": -80.0, "node_height": node_height,
                    "los": {"sigma_db": 1.0}, "nlos": {"sigma_db": 2.0}, "raytracing": dict(raytracing or {})},
        "nodes": [{"position": list(p), "known": i == 0} for i, p in enumerate(nodes)],
    }
    if city is not None:
        d["city"] = city
        return scenario_from_dict(d, origin="rt")
    import json
    import tempfile
    from pathlib import Path

    folder = Path(tempfile.mkdtemp())
    (folder / "city.json").write_text(json.dumps({"name": "hand", "size": list(size), "buildings": [
        dict(zip(("x_min", "y_min", "x_max", "y_max", "height"), map(float, b))) for b in buildings]}))
    d["city"] = {"file": "city.json"}
    return scenario_from_dict(d, origin="rt", base=folder)


def fs_db(distance, f_ghz=2.4):
    return 10 * np.log10((299_792_458.0 / (f_ghz * 1e9) / (4 * math.pi * distance)) ** 2)


@pytest.mark.parametrize("f_ghz", [2.4, 5.8])
def test_empty_city_without_ground_is_free_space_at_every_sample_point(f_ghz):
    """Defaults (diffraction, depth 3, smoothing, default samples) with ground = false: nothing to scatter off."""
    sc = rt_scenario(raytracing={"ground": False, "frequency_ghz": f_ghz})
    w = sc.world()
    assert w.los.all() and w.mean_gain_db.shape == (len(w.points_xy), 2)
    uav = np.column_stack([w.points_xy, np.full(len(w.points_xy), 30.0)])
    nodes = np.column_stack([sc.nodes_xy, np.full(2, 1.5)])
    d = np.linalg.norm(uav[:, None] - nodes[None], axis=-1)  # computed here, not taken from the world
    assert np.abs(w.mean_gain_db - fs_db(d, f_ghz)).max() <= 0.1
    assert wavelength(f_ghz) == pytest.approx(299_792_458.0 / (f_ghz * 1e9))


def _two_ray_reflected(xy, node_xy, h_uav, h_node, f_ghz=2.4):
    """Power of the ground-reflected ray (image method, Fresnel TM coefficient of a lossy half-space)."""
    a, b, c, d = MEDIUM_DRY_GROUND
    eta = a * f_ghz**b - 1j * c * f_ghz**d / (2 * math.pi * f_ghz * 1e9 * EPS0)
    rho = np.hypot(xy[..., 0] - node_xy[0], xy[..., 1] - node_xy[1])
    d2 = np.hypot(rho, h_uav + h_node)
    cos_i = (h_uav + h_node) / d2
    root = np.sqrt(eta - (1 - cos_i**2))
    gamma_tm = (eta * cos_i - root) / (eta * cos_i + root)  # vertical polarisation lies in the plane of incidence
    return np.abs(gamma_tm) ** 2 * (wavelength(f_ghz) / (4 * math.pi * d2)) ** 2


def test_ground_only_is_the_two_ray_model():
    """Ground plane, no building: LoS ray + ground reflection, each against its closed form.

    No smoothing, 5 m cells, 1e7 rays: the farthest cell (~71 m) still receives ~1e3 rays (Fibonacci
    lattice: count error well under 1 %), so the reflected part is held to 0.15 dB, the total to 0.05 dB.
    The cell is an area mean, so the reference is the closed form averaged over the cell (10 x 10 points).
    """
    sc = rt_scenario(raytracing={"ground": True, "samples": 10_000_000, "max_depth": 1, "smoothing_m": 0.0,
                                 "diffraction": False}, nodes=((50.0, 50.0),), altitude=20.0)
    w = sc.world()
    xy = w.points_xy
    off = (np.arange(10) + 0.5) / 10 * 5.0 - 2.5
    sub = xy[:, None, None, :] + np.stack(np.meshgrid(off, off, indexing="ij"), -1)[None]
    reflected_ref = _two_ray_reflected(sub, (50.0, 50.0), 20.0, 1.5).mean(axis=(1, 2))
    d1 = np.hypot(np.hypot(xy[:, 0] - 50.0, xy[:, 1] - 50.0), 20.0 - 1.5)
    los = 10 ** (fs_db(d1) / 10)
    got = 10 ** (w.mean_gain_db[:, 0] / 10)
    assert np.abs(10 * np.log10((got - los) / reflected_ref)).max() < 0.15
    point_two_ray = 10 * np.log10(los + _two_ray_reflected(xy, (50.0, 50.0), 20.0, 1.5))
    assert np.abs(w.mean_gain_db[:, 0] - point_two_ray).max() < 0.05
    # the reflection is really there (a dropped ground would pass the LoS part alone)
    assert (w.mean_gain_db[:, 0] - fs_db(d1)).max() > 0.8  # ~1.2 dB under the node (|Gamma|^2 ~ 0.33)


def _path_solver_los(sc, w):
    """Sionna PathSolver with LoS only: (U, K) LoS path gain (0 where it finds no LoS path)."""
    from skyharvest.raytracing import build_scene

    rt, mi, _ = import_sionna()
    scene = build_scene(sc.city, sc.spec.channel.raytracing)
    for k, (x, y) in enumerate(sc.nodes_xy):
        scene.add(rt.Transmitter(f"tx{k}", position=mi.Point3f(float(x), float(y), sc.node_height)))
    for i, (x, y) in enumerate(w.points_xy):
        scene.add(rt.Receiver(f"rx{i}", position=mi.Point3f(float(x), float(y), w.altitude)))
    paths = rt.PathSolver()(scene, max_depth=0, los=True, samples_per_src=1000)
    a = np.asarray(paths.a[0]) + 1j * np.asarray(paths.a[1])  # (rx, 1, tx, 1, paths)
    return (np.abs(a) ** 2).sum(axis=-1)[:, 0, :, 0]


def _touches_closed_box(a, points_xy, h, box):
    """Whether the segment a -> (x, y, h) meets the closed box (slab test with closed intervals)."""
    b = np.column_stack([points_xy, np.full(len(points_xy), h)])
    lo, hi = np.array([box[0], box[1], 0.0]), np.array([box[2], box[3], box[4]])
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - a) / d, (hi - a) / d
    flat = d == 0
    inside = (a >= lo) & (a <= hi)
    t_lo = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=1)
    t_hi = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=1)
    return np.maximum(t_lo, 0.0) <= np.minimum(t_hi, 1.0)


def test_a_box_between_node_and_uav_removes_the_los_path():
    """One 30 m tower between the node and the far side of the map, no ground: behind it the LoS ray is gone
    (Sionna's PathSolver agrees with the exact geometry link by link), and what is left (diffraction) is well
    below free space; in front, the gain is at least free space (the LoS ray plus scattering)."""
    sc = rt_scenario(buildings=[(35.0, 35.0, 65.0, 65.0, 25.0)], nodes=((50.0, 20.0),),
                     raytracing={"ground": False, "samples": 1_000_000})
    w = sc.world()
    los = w.los[:, 0]
    assert 10 < (~los).sum() < len(los) - 10  # both classes present
    ps = _path_solver_los(sc, w)[:, 0]
    # Segments that only touch the tower (an edge or corner exactly) are LoS by docs/model.md section 4; Sionna's
    # float32 ray test may call them blocked. The LoS ray follows the exact geometry there (checked below).
    graze = _touches_closed_box(np.array([50.0, 20.0, 1.5]), w.points_xy, 30.0, (35.0, 35.0, 65.0, 65.0, 25.0)) & los
    assert graze.sum() >= 1  # the lattice does graze the tower's corner edges
    np.testing.assert_array_equal((ps > 0)[~graze], los[~graze])
    np.testing.assert_allclose(10 * np.log10(ps[ps > 0]), fs_db(w.distance[ps > 0, 0]), atol=0.01)  # LoS ray gain
    excess = w.mean_gain_db[:, 0] - fs_db(w.distance[:, 0])
    assert excess[los].min() >= -1e-9
    assert excess[~los].max() < -3.0 and np.median(excess[~los]) < -10.0


def test_links_without_any_path_get_the_floor():
    sc = rt_scenario(buildings=[(35.0, 35.0, 65.0, 65.0, 25.0)], nodes=((50.0, 20.0),),
                     raytracing={"ground": False, "diffraction": False, "max_depth": 0, "floor_db": -170.0,
                                 "samples": 10_000})
    w = sc.world()
    np.testing.assert_array_equal(w.mean_gain_db[~w.los], -170.0)
    np.testing.assert_allclose(w.mean_gain_db[w.los], fs_db(w.distance[w.los]), atol=1e-9)


def test_downstream_tables_use_the_ray_traced_gains_and_the_exact_classes():
    sc = rt_scenario(buildings=[(35.0, 35.0, 65.0, 65.0, 25.0)], nodes=((50.0, 20.0), (20.0, 80.0)),
                     raytracing={"samples": 200_000})
    w = sc.world()
    np.testing.assert_array_equal(w.los, sc.los_index.los_matrix(
        np.column_stack([w.points_xy, np.full(len(w.points_xy), 30.0)]),
        np.column_stack([sc.nodes_xy, np.full(2, 1.5)])))
    np.testing.assert_array_equal(w.sigma_db, np.where(w.los, 1.0, 2.0))
    np.testing.assert_allclose(w.expected_rate, expected_rate(w.mean_gain_db, w.sigma_db, sc.radio))
    plan = optimal_plan(w)
    assert plan.expected_data > 0 and len(plan.actions) > 0


def test_cache_serves_the_second_build_bit_for_bit(monkeypatch):
    sc = rt_scenario(raytracing={"samples": 100_000}, buildings=[(35.0, 35.0, 65.0, 65.0, 25.0)])
    first = sc.world()
    assert first.channel.last_build["traced"] == 2
    files = sorted((gain_cache.cache_dir() / "raytraced").glob("*.npz"))
    assert len(files) == 2  # one map per node

    import skyharvest.raytracing as rtmod

    def must_not_trace(*a, **k):
        raise AssertionError("traced although cached")

    monkeypatch.setattr(rtmod, "trace_radio_maps", must_not_trace)
    gain_cache.forget_memory()  # read the files, not the in-process copies
    second = rt_scenario(raytracing={"samples": 100_000}, buildings=[(35.0, 35.0, 65.0, 65.0, 25.0)]).world()
    np.testing.assert_array_equal(second.mean_gain_db, first.mean_gain_db)
    assert second.channel.last_build == {"nodes": 2, "from_cache": 2, "traced": 0}
    with pytest.raises(AssertionError, match="traced"):
        sc.world(cache=False)  # the API flag bypasses the cache


def test_itu_table_is_sionnas():
    import_sionna()
    from sionna.rt.radio_materials.itu import ITU_MATERIALS_PROPERTIES

    assert set(ITU_MATERIALS) == set(ITU_MATERIALS_PROPERTIES)
    for name, ranges in ITU_MATERIALS.items():
        assert set(ranges) == set(ITU_MATERIALS_PROPERTIES[name]), name
    a, b, c, d = ITU_MATERIALS_PROPERTIES["medium_dry_ground"][(1.0, 10.0)]
    assert (a, b, c, d) == MEDIUM_DRY_GROUND  # the two-ray reference uses the recommendation's numbers


def test_free_space_gain_closed_form():
    fspl_db = 20 * math.log10(0.1) + 20 * math.log10(2400.0) + 32.4478  # d in km, f in MHz: 80.05 dB
    assert 10 * math.log10(free_space_gain(100.0, 2.4)) == pytest.approx(-fspl_db, abs=1e-3)
