"""Map errors (``[map_errors]``): the 3D map the UAV knows is not the true city.

The true city stays the ground truth (LoS class of the true world, its gains, the scoring). The UAV's
map, ``Scenario.uav_city``, is what it reasons with:

- the learner's LoS/NLoS split of the anchors' measurements (``learn.channel_net.anchor_training_set``);
- the localizer's feasible positions (outside the map's buildings) and its per-candidate LoS split
  (``learn.localize.localize_nodes``);
- the learned world's LoS classes, hence the model-aided agents' simulated episodes and the DP plan
  (``learn.learned_world.learned_world``, via ``World.from_scenario(..., uav_map=True)``);
- any map-based agent's building layers (they should read ``scenario.uav_city``).
The ``map-dqn`` baseline is defined as *perfect knowledge* (the true radio map) and keeps it.

How the map is drawn from the true city, each step from its own stream of ``SeedSequence(seed)`` (so
changing one fraction does not redraw the others):

1. ``missing``: round(missing * n) of the n true buildings, chosen uniformly, are left out.
2. ``height_sd``: every building's height gets N(0, height_sd^2) added, clipped to [1 m, altitude - 1 m]
   (the map never shows a building the UAV would fly into, or a negative one).
3. ``added``: round(added * n) phantom buildings, each the footprint size and true height of a uniformly
   drawn true building, placed uniformly inside the map.

Consistency with what the UAV knows for sure: it knows where its anchors are, so no anchor is inside a
building of its map (a phantom over an anchor is redrawn, up to 100 times, then dropped; a building
whose noisy height would cover an anchor keeps its true height). Unknown nodes are *not* protected: one
may sit inside a phantom building, which the localizer then cannot place it in (it ends on the nearest
wall), exactly the kind of damage a wrong map does.
"""

from __future__ import annotations

import numpy as np

from .city import HEIGHT, X_MAX, X_MIN, Y_MAX, Y_MIN, City
from .errors import ScenarioError

MIN_HEIGHT_M = 1.0
PHANTOM_TRIES = 100


def _covers(boxes: np.ndarray, xy: np.ndarray, z: float) -> np.ndarray:
    """(B,) whether each box holds some point of xy (n, 2) at height z in its interior (``City.inside_building``)."""
    if len(xy) == 0 or len(boxes) == 0:
        return np.zeros(len(boxes), dtype=bool)
    inside = ((xy[None, :, 0] > boxes[:, None, X_MIN]) & (xy[None, :, 0] < boxes[:, None, X_MAX])
              & (xy[None, :, 1] > boxes[:, None, Y_MIN]) & (xy[None, :, 1] < boxes[:, None, Y_MAX])
              & (z < boxes[:, None, HEIGHT]))
    return inside.any(axis=1)


def uav_map(city: City, spec, anchors_xy: np.ndarray, node_height: float, altitude: float) -> City:
    """The UAV's map: ``city`` with the errors of ``spec`` (a ``scenario.MapErrorsSpec``) drawn from its seed."""
    anchors_xy = np.asarray(anchors_xy, dtype=float).reshape(-1, 2)
    true = city.boxes
    n = len(true)
    if spec.added > 0 and n == 0:
        raise ScenarioError("map_errors.added: the city has no buildings to copy phantom sizes from")
    drop_ss, height_ss, add_ss = np.random.SeedSequence(int(spec.seed)).spawn(3)

    keep = np.ones(n, dtype=bool)
    n_missing = int(round(spec.missing * n))
    if n_missing:
        keep[np.random.default_rng(drop_ss).choice(n, n_missing, replace=False)] = False

    boxes = true.copy()
    if spec.height_sd > 0 and n:
        top = max(MIN_HEIGHT_M, float(altitude) - 1.0)
        noisy = np.clip(true[:, HEIGHT] + spec.height_sd * np.random.default_rng(height_ss).standard_normal(n),
                        MIN_HEIGHT_M, top)
        trial = boxes.copy()
        trial[:, HEIGHT] = noisy
        protect = _covers(trial, anchors_xy, node_height) & ~_covers(true, anchors_xy, node_height)
        boxes[:, HEIGHT] = np.where(protect, true[:, HEIGHT], noisy)
    boxes = boxes[keep]

    n_added = int(round(spec.added * n))
    phantoms = []
    if n_added:
        rng = np.random.default_rng(add_ss)
        lx, ly = city.size
        for _ in range(n_added):
            for _ in range(PHANTOM_TRIES):
                t = true[rng.integers(n)]
                w, d = min(t[X_MAX] - t[X_MIN], lx), min(t[Y_MAX] - t[Y_MIN], ly)
                x0, y0 = rng.uniform(0.0, lx - w), rng.uniform(0.0, ly - d)
                box = np.array([x0, y0, x0 + w, y0 + d, min(t[HEIGHT], max(MIN_HEIGHT_M, altitude - 1.0))])
                if not _covers(box[None], anchors_xy, node_height)[0]:
                    phantoms.append(box)
                    break
    if phantoms:
        boxes = np.concatenate([boxes, np.array(phantoms)])
    meta = {"description": (f"UAV map of {city.name}: height_sd {spec.height_sd:g} m, {n_missing} missing, "
                            f"{len(phantoms)} added (seed {spec.seed})")}
    return City(f"{city.name} (UAV map)", city.size, boxes, meta)
