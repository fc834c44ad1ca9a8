"""The ray-traced channel (``[channel] model = "raytraced"``): mean gains from Sionna RT over the city.

What the mean gain of a link (UAV sample point, node) is here, in the order it is computed:

1. **The LoS ray**, present exactly when the segment is LoS by the exact geometry (``geometry.py``, the
   same class that picks sigma and that the learner sees through the map): the free-space gain
   (lambda / 4 pi d)^2 of isotropic antennas. This is Sionna's LoS path for isotropic antennas (the tests
   check it against Sionna's ``PathSolver``), written in closed form so that the LoS ray and the LoS class
   never disagree on grazing segments and carry no Monte Carlo noise.
2. **Everything else**: one Sionna ``RadioMapSolver`` run per node (``los=False``: specular reflections
   up to ``max_depth`` interactions, first-order diffraction at building edges if ``diffraction``,
   transmission through walls if ``refraction``) over a mesh of the city (``city_mesh.py``: the boundary
   of the union of the boxes) and, if ``ground``, a ground plane. The node transmits (by reciprocity the
   gain is the UAV's), antennas are isotropic and vertically polarised, materials are ITU-R P.2040 (walls:
   slabs of ``wall_thickness``; the ground: a 10 m slab, i.e. a half-space). The radio map is computed
   on a plane at the UAV altitude with square cells of ``cell_size`` (default: the sample spacing
   step / samples_per_step, with cells centred on the sample points), over the lattice plus a margin.
   A cell's value is the incoherent (power) sum of the rays that cross it, per unit area: a local mean,
   without small-scale fading (the scenario's i.i.d. shadowing stays on top, per LoS class).
3. **Smoothing**: the map is a Monte Carlo estimate (``samples`` rays per node); a Gaussian window of
   standard deviation ``smoothing_m`` (in power) removes most of its noise (a wider window removes more
   but also blurs real structure, e.g. the ground reflection's Brewster dip; measurements:
   docs/design.md#ray-traced-smoothing) and is read back at each sample point by bilinear interpolation.
4. **Floor**: a link with neither a LoS ray nor any ray-traced power (or less than ``floor_db``) gets
   ``floor_db`` (default -150 dB: at the paper's 20 dBm / -80 dBm it carries no data).

Sionna is imported only here and only when a ray-traced world is first built, and the maps are cached
on disk (``gain_cache.py``), so ``import skyharvest`` and segmented scenarios never load it.
"""

from __future__ import annotations

import functools
import hashlib
import math
from dataclasses import dataclass
from importlib import metadata

import numpy as np

from . import _llvm, gain_cache
from .city import City
from .city_mesh import city_mesh, ground_mesh
from .errors import ScenarioError, SkyharvestError
from .limits import MAX_CELLS  # radio-map cells per node (memory: 8 bytes each, several copies)

SOLVER_VERSION = 1  # bump when the mesh or the solver call changes: cached maps of older code are then ignored
SPEED_OF_LIGHT = 299_792_458.0
GROUND_THICKNESS_M = 10.0
WALL_NUDGE_M = 0.01  # a node standing on a wall transmits from 1 cm in front of it
VARIANT = "llvm_ad_mono_polarized"
LIBRARIES = ("sionna-rt", "mitsuba", "drjit")

# ITU-R P.2040-3 Table 3 materials as implemented by Sionna RT 2.2.0 (sionna.rt.radio_materials.itu), with
# the frequency ranges (GHz) where each is defined; kept here so scenarios are validated without importing
# Sionna (a test holds this table to Sionna's).
ITU_MATERIALS: dict[str, tuple[tuple[float, float], ...]] = {
    "vacuum": ((0.001, 100.0),),
    "concrete": ((1.0, 100.0), (110.0, 330.0)),
    "brick": ((1.0, 40.0), (110.0, 330.0)),
    "plasterboard": ((1.0, 100.0), (110.0, 330.0), (100.0, 400.0)),
    "wood": ((0.001, 100.0), (110.0, 330.0), (100.0, 400.0)),
    "glass": ((0.1, 100.0), (220.0, 450.0), (100.0, 400.0)),
    "clear_acrylic": ((110.0, 330.0),),
    "ceiling_board": ((1.0, 100.0), (220.0, 450.0), (100.0, 400.0)),
    "chipboard": ((1.0, 100.0), (100.0, 200.0)),
    "plywood": ((1.0, 40.0), (110.0, 330.0), (100.0, 400.0)),
    "marble": ((1.0, 60.0), (110.0, 330.0), (100.0, 400.0)),
    "floorboard": ((50.0, 100.0), (220.0, 300.0), (300.0, 400.0), (400.0, 450.0), (100.0, 400.0)),
    "vinyl_tile": ((1.0, 40.0),),
    "carpet_tile": ((1.0, 40.0),),
    "asphalt_concrete": ((1.0, 40.0),),
    "metal": ((1.0, 100.0),),
    "very_dry_ground": ((1.0, 10.0),),
    "medium_dry_ground": ((1.0, 10.0),),
    "wet_ground": ((1.0, 10.0),),
}

# Settings that change the traced maps (and so enter the cache key); smoothing_m and floor_db act after it.
TRACE_SETTINGS = ("frequency_ghz", "max_depth", "ground", "diffraction", "refraction", "samples", "seed",
                  "wall_thickness", "materials")


def material_problem(name: str, frequency_ghz: float) -> str | None:
    """Why ``name`` cannot be used at ``frequency_ghz`` (None if it can)."""
    if name not in ITU_MATERIALS:
        return f"unknown ITU material {name!r} (one of: {', '.join(sorted(ITU_MATERIALS))})"
    ranges = ITU_MATERIALS[name]
    if not any(lo <= frequency_ghz <= hi for lo, hi in ranges):
        spans = ", ".join(f"{lo:g}-{hi:g}" for lo, hi in ranges)
        return f"ITU material {name!r} is defined for {spans} GHz only (frequency_ghz = {frequency_ghz:g})"
    return None


def margin_cells(smoothing_m: float, cell: float) -> int:
    """Cells traced beyond the sample points on each side, so the smoothing window never runs off the map."""
    return int(math.ceil(3.0 * smoothing_m / cell)) + 1


def wavelength(frequency_ghz: float) -> float:
    return SPEED_OF_LIGHT / (frequency_ghz * 1e9)


def free_space_gain(distance, frequency_ghz: float):
    """(lambda / 4 pi d)^2, linear: the LoS ray between isotropic antennas."""
    return (wavelength(frequency_ghz) / (4.0 * np.pi * np.asarray(distance, dtype=float))) ** 2


@dataclass(frozen=True)
class Shadowing:
    """A LoS class of the ray-traced channel: only its shadowing spread (the mean comes from the rays)."""

    sigma_db: float


@dataclass(frozen=True)
class RadioMapGrid:
    """Square cells of side ``cell`` at height ``altitude``; cell (i, j) is centred on origin + cell * (i, j)."""

    origin: tuple[float, float]
    cell: float
    shape: tuple[int, int]
    altitude: float

    @classmethod
    def covering(cls, points_xy: np.ndarray, anchor: tuple[float, float], cell: float, altitude: float,
                 margin_cells: int) -> "RadioMapGrid":
        """The grid aligned on ``anchor`` (cell centres at anchor + cell * k) covering the points plus a margin."""
        f = (np.asarray(points_xy, dtype=float) - np.asarray(anchor, dtype=float)) / cell
        lo = np.floor(f.min(axis=0) + 1e-9).astype(int) - margin_cells
        hi = np.ceil(f.max(axis=0) - 1e-9).astype(int) + margin_cells
        origin = (float(anchor[0] + cell * lo[0]), float(anchor[1] + cell * lo[1]))
        return cls(origin, float(cell), (int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)), float(altitude))

    def fractional_index(self, points_xy: np.ndarray) -> np.ndarray:
        """(2, n) cell coordinates of the points (integers at cell centres)."""
        p = np.asarray(points_xy, dtype=float)
        return np.stack([(p[:, 0] - self.origin[0]) / self.cell, (p[:, 1] - self.origin[1]) / self.cell])

    def to_json(self) -> dict:
        return {"origin": list(self.origin), "cell": self.cell, "shape": list(self.shape), "altitude": self.altitude}


@functools.lru_cache(maxsize=1)
def library_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _city_key(city: City) -> dict:
    boxes = np.ascontiguousarray(city.boxes, dtype="<f8")
    return {"size": [float(s) for s in city.size], "boxes_sha256": hashlib.sha256(boxes.tobytes()).hexdigest()}


class RayTracedChannel:
    """The true channel of a ray-traced scenario: mean gains at positions, sigma per LoS class.

    It has no ``mean_gain_db(d, phi, los)``: a ray-traced gain depends on where the link is, not only on
    its length, so ``World`` asks it for ``link_gains_db(uav_xyz, nodes_xyz, los)`` instead.
    """

    def __init__(self, city: City, settings, sigma_los_db: float, sigma_nlos_db: float,
                 anchor: tuple[float, float], cell_size: float, cache: bool | None = None):
        self.city = city
        self.settings = settings  # scenario.RayTracingSpec
        self.los = Shadowing(float(sigma_los_db))
        self.nlos = Shadowing(float(sigma_nlos_db))
        self.anchor = (float(anchor[0]), float(anchor[1]))
        self.cell_size = float(cell_size)
        self.cache = cache
        self.last_build: dict = {}  # how the last link_gains_db call was served (cache hits, seconds traced)

    def sigma_db(self, los):
        return np.where(np.asarray(los, dtype=bool), self.los.sigma_db, self.nlos.sigma_db)

    def grid_for(self, uav_xyz: np.ndarray) -> RadioMapGrid:
        uav_xyz = np.asarray(uav_xyz, dtype=float).reshape(-1, 3)
        if len(uav_xyz) == 0:
            raise SkyharvestError("ray-traced channel: no UAV sample point to compute gains at")
        if np.ptp(uav_xyz[:, 2]) > 1e-9:
            raise SkyharvestError("ray-traced channel: every UAV sample point must be at one altitude")
        margin = margin_cells(self.settings.smoothing_m, self.cell_size)
        return RadioMapGrid.covering(uav_xyz[:, :2], self.anchor, self.cell_size, float(uav_xyz[0, 2]), margin)

    def scattered_maps(self, grid: RadioMapGrid, nodes_xyz: np.ndarray) -> np.ndarray:
        """(K, nx, ny) ray-traced power (linear, LoS ray excluded) per node, from the cache or traced."""
        nodes_xyz = np.asarray(nodes_xyz, dtype=float).reshape(-1, 3)
        use_cache = gain_cache.enabled(self.cache)
        base = self._key_base(grid)
        keys = [{**base, "node": [float(v) for v in n]} for n in nodes_xyz]
        maps: list[np.ndarray | None] = [gain_cache.load(k, grid.shape) if use_cache else None for k in keys]
        todo = [k for k, m in enumerate(maps) if m is None]
        self.last_build = {"nodes": len(keys), "from_cache": len(keys) - len(todo), "traced": len(todo)}
        if todo:
            import time

            t0 = time.perf_counter()
            traced = trace_radio_maps(self.city, self.settings, grid, nodes_xyz[todo])
            self.last_build["trace_seconds"] = time.perf_counter() - t0
            for k, m in zip(todo, traced):
                maps[k] = m
                if use_cache:
                    gain_cache.store(keys[k], m)
        return np.stack(maps)

    def link_gains_db(self, uav_xyz: np.ndarray, nodes_xyz: np.ndarray, los: np.ndarray) -> np.ndarray:
        """(U, K) mean gain in dB of every (sample point, node): LoS ray + smoothed ray-traced power, floored."""
        from scipy.ndimage import gaussian_filter, map_coordinates

        uav_xyz = np.asarray(uav_xyz, dtype=float).reshape(-1, 3)
        nodes_xyz = np.asarray(nodes_xyz, dtype=float).reshape(-1, 3)
        los = np.broadcast_to(np.asarray(los, dtype=bool), (len(uav_xyz), len(nodes_xyz)))
        grid = self.grid_for(uav_xyz)
        maps = self.scattered_maps(grid, nodes_xyz)
        s = self.settings.smoothing_m / grid.cell
        idx = grid.fractional_index(uav_xyz[:, :2])
        power = np.empty((len(uav_xyz), len(nodes_xyz)))
        for k, m in enumerate(maps):
            if s > 0:
                m = gaussian_filter(m, s, mode="nearest", truncate=3.0)
            power[:, k] = map_coordinates(m, idx, order=1, mode="nearest")
        d = np.linalg.norm(uav_xyz[:, None, :] - nodes_xyz[None, :, :], axis=-1)
        los_ray = free_space_gain(np.maximum(d, 1e-9), self.settings.frequency_ghz)
        power = np.maximum(power, 0.0) + np.where(los, los_ray, 0.0)
        floor = float(self.settings.floor_db)
        with np.errstate(divide="ignore"):
            return np.maximum(10.0 * np.log10(power), floor)

    def cache_key(self, grid: RadioMapGrid, node_xyz) -> dict:
        """Everything one node's radio map depends on (``gain_cache`` hashes it)."""
        return {**self._key_base(grid), "node": [float(v) for v in node_xyz]}

    def _key_base(self, grid: RadioMapGrid) -> dict:
        s = self.settings.model_dump()
        return {"format": gain_cache.FORMAT, "solver": SOLVER_VERSION, "libraries": dict(library_versions()),
                "city": _city_key(self.city), "grid": grid.to_json(), "raytracing": {k: s[k] for k in TRACE_SETTINGS}}


# ---- Sionna ------------------------------------------------------------------------------------------
def import_sionna():
    """(sionna.rt, mitsuba, drjit), importing them on first use; one clear error line if they cannot load."""
    import sys

    path = _llvm.configure()
    if sys.platform.startswith("linux") and path is None:
        # Dr.Jit would fall back to an older system LLVM and abort the process (LLVM 15 does).
        raise SkyharvestError(f"ray-traced channel: Dr.Jit needs LLVM >= 19 and none was found ({_llvm.INSTALL_HINT})")
    try:
        import mitsuba as mi

        if mi.variant() is None:
            mi.set_variant(VARIANT)
        import drjit as dr
        import sionna.rt as rt
    except ImportError as exc:
        raise SkyharvestError("ray-traced channel: needs the raytracing extra (pip install 'skyharvest[raytracing]', "
                              f"i.e. sionna-rt, mitsuba and drjit) ({' '.join(str(exc).split())})") from None
    except Exception as exc:  # Dr.Jit / Mitsuba start-up failures (no LLVM backend, bad variant)
        raise SkyharvestError(f"ray-traced channel: Sionna RT failed to start ({' '.join(str(exc).split())}); "
                              f"{_llvm.INSTALL_HINT}") from None
    if not mi.variant().endswith("mono_polarized"):
        raise SkyharvestError(f"ray-traced channel: Mitsuba variant {mi.variant()!r} is set; Sionna RT needs a "
                              f"*_mono_polarized one ({VARIANT})")
    return rt, mi, dr


def _scene_object(rt, mi, dr, name: str, vertices: np.ndarray, faces: np.ndarray, material):
    props = mi.Properties()
    props["face_normals"] = True
    props["bsdf"] = material
    mesh = mi.Mesh(name=name, vertex_count=len(vertices), face_count=len(faces), props=props,
                   has_vertex_normals=False, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(mi.Point3f(np.ascontiguousarray(vertices.T, dtype=np.float32)))
    params["faces"] = dr.ravel(mi.Point3u(np.ascontiguousarray(faces.T, dtype=np.uint32)))
    params.update()
    return rt.SceneObject(mi_mesh=mesh, name=name)


def build_scene(city: City, settings):
    """The Sionna scene: the city's mesh (one object), the ground plane if asked, isotropic V-pol antennas."""
    rt, mi, dr = import_sionna()
    scene = rt.load_scene(None)
    scene.frequency = float(settings.frequency_ghz) * 1e9
    scene.tx_array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    scene.rx_array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    objects = []
    vertices, faces = city_mesh(city)
    # Sionna strips a "mat-" prefix from material names and refuses a material named like an object.
    if len(faces):
        walls = rt.ITURadioMaterial("building-material", settings.materials.buildings,
                                    thickness=float(settings.wall_thickness))
        objects.append(_scene_object(rt, mi, dr, "buildings", vertices, faces, walls))
    if settings.ground:
        gv, gf = ground_mesh(city)
        soil = rt.ITURadioMaterial("ground-material", settings.materials.ground, thickness=GROUND_THICKNESS_M)
        objects.append(_scene_object(rt, mi, dr, "ground", gv, gf, soil))
    if objects:
        scene.edit(add=objects)
    return scene


def transmitter_position(city: City, node_xyz: np.ndarray) -> np.ndarray:
    """The node's position, moved WALL_NUDGE_M out of any wall it stands on (a source on a face is ill-posed)."""
    p = np.asarray(node_xyz, dtype=float).copy()
    for x0, y0, x1, y1, h in city.boxes:
        if p[2] >= h or not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
            continue
        for axis, lo, hi in ((0, x0, x1), (1, y0, y1)):
            if p[axis] == lo:
                p[axis] = lo - WALL_NUDGE_M
            elif p[axis] == hi:
                p[axis] = hi + WALL_NUDGE_M
    return p


def trace_radio_maps(city: City, settings, grid: RadioMapGrid, nodes_xyz: np.ndarray) -> np.ndarray:
    """(K, nx, ny) radio maps (linear power per unit area, LoS ray excluded), one Sionna run per node.

    One run per node (not all nodes in one run) keeps memory bounded and makes a node's map independent of
    which other nodes are traced with it, so cached maps are reusable node by node.
    """
    nx, ny = grid.shape
    if nx * ny > MAX_CELLS:
        raise ScenarioError(f"ray-traced channel: {nx} x {ny} radio-map cells per node is too many (at most "
                            f"{MAX_CELLS:,}); raise channel.raytracing.cell_size")
    rt, mi, dr = import_sionna()
    scene = build_scene(city, settings)
    c = grid.cell
    center = mi.Point3f(grid.origin[0] + c * (nx - 1) / 2, grid.origin[1] + c * (ny - 1) / 2, grid.altitude)
    # A size just under nx * c: Sionna rounds it up to a whole number of cells, never to one more.
    size = mi.Point2f((nx - 0.5) * c, (ny - 0.5) * c)
    solver = rt.RadioMapSolver()
    tx = rt.Transmitter("node", position=mi.Point3f(0.0, 0.0, 0.0))
    scene.add(tx)
    out = np.empty((len(nodes_xyz), nx, ny))
    for k, node in enumerate(np.asarray(nodes_xyz, dtype=float).reshape(-1, 3)):
        tx.position = mi.Point3f(*(float(v) for v in transmitter_position(city, node)))
        rm = solver(scene, center=center, orientation=mi.Point3f(0.0, 0.0, 0.0), size=size,
                    cell_size=mi.Point2f(c, c), samples_per_tx=int(settings.samples), max_depth=int(settings.max_depth),
                    los=False, specular_reflection=True, diffuse_reflection=False,
                    refraction=bool(settings.refraction), diffraction=bool(settings.diffraction),
                    edge_diffraction=False, diffraction_lit_region=True, seed=int(settings.seed), rr_depth=-1)
        gain = np.asarray(rm.path_gain, dtype=np.float64)  # (1, ny, nx)
        if gain.shape != (1, ny, nx):
            raise SkyharvestError(f"ray-traced channel: Sionna returned a {gain.shape} radio map, "
                                  f"expected (1, {ny}, {nx})")
        if k == 0:
            _check_cell_centres(np.asarray(rm.cell_centers, dtype=np.float64), grid)
        out[k] = gain[0].T
    return out


def _check_cell_centres(centres: np.ndarray, grid: RadioMapGrid) -> None:
    """Guard against a Sionna convention change: the map's cells must sit where the grid says."""
    nx, ny = grid.shape
    expect_x = grid.origin[0] + grid.cell * np.arange(nx)
    expect_y = grid.origin[1] + grid.cell * np.arange(ny)
    tol = 1e-3 + 1e-6 * max(abs(expect_x).max(), abs(expect_y).max())
    if (np.abs(centres[0, :, 0] - expect_x).max() > tol or np.abs(centres[:, 0, 1] - expect_y).max() > tol
            or np.abs(centres[..., 2] - grid.altitude).max() > tol):
        raise SkyharvestError("ray-traced channel: Sionna's radio-map cells are not where expected "
                              "(unsupported sionna-rt version?)")
