"""The map-based agent's observation, after Bayerlein et al. (Globecom 2020): UAV-centred map layers.

Each layer is one value per lattice cell. ``map_layers`` builds them: ``nfz`` (1 outside the map; our
scenarios have no no-fly zone inside it), ``buildings`` (the fraction of the cell's footprint under a
building: the obstacle mask averaged over the cell), ``heights`` (mean roof height over the footprint,
over the flight altitude), ``start`` and ``end`` (1 at v_I, v_F: the paper's start/landing zone) and
``radio`` (the mixed radio map: the true world's expected data of hovering in the cell, over its
maximum, i.e. perfect knowledge of nodes and channel). Centred on the UAV, outside the map is padded
with 1 for the obstacle-like layers (nfz, buildings, heights) and 0 for the others, as in that paper.

The agent sees a *local* map (an l x l crop around the UAV) and a *global* map (the whole centred map,
average-pooled in g x g blocks, the UAV in the centre block). Both depend only on the UAV's cell, so
``MapObservation`` builds them once per lattice cell; the network indexes them by cell (``cnn.py``).
"""

from __future__ import annotations

import numpy as np

from ..city import HEIGHT, X_MAX, X_MIN, Y_MAX, Y_MIN, City
from ..world import World

LAYERS = ("nfz", "buildings", "heights", "start", "end", "radio")
PAD = {"nfz": 1.0, "buildings": 1.0, "heights": 1.0, "start": 0.0, "end": 0.0, "radio": 0.0}


def known_city(scenario) -> City:
    """The city map the UAV is given: ``scenario.uav_city`` (the true city unless ``[map_errors]``)."""
    return getattr(scenario, "uav_city", scenario.city)


def building_summary(city: City, centres: np.ndarray, side: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact footprint coverage and mean roof height of the union of boxes over each square cell.

    The cell of a lattice point is the square of side ``side`` centred on it, clipped to the map. The
    union is split into the rectangles of all box edges inside the cell, each covered or not as a whole.
    """
    lx, ly = city.size
    b = city.boxes
    cover, mean_h = np.zeros(len(centres)), np.zeros(len(centres))
    for k, (cx, cy) in enumerate(np.asarray(centres, dtype=float)):
        x0, x1 = max(cx - side / 2, 0.0), min(cx + side / 2, lx)
        y0, y1 = max(cy - side / 2, 0.0), min(cy + side / 2, ly)
        area = (x1 - x0) * (y1 - y0)
        sel = b[(b[:, X_MIN] < x1) & (b[:, X_MAX] > x0) & (b[:, Y_MIN] < y1) & (b[:, Y_MAX] > y0)]
        if area <= 0 or not len(sel):
            continue
        xs = np.unique(np.clip(np.concatenate([[x0, x1], sel[:, X_MIN], sel[:, X_MAX]]), x0, x1))
        ys = np.unique(np.clip(np.concatenate([[y0, y1], sel[:, Y_MIN], sel[:, Y_MAX]]), y0, y1))
        xm, ym = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
        inside = ((xm[None, :, None] > sel[:, X_MIN, None, None]) & (xm[None, :, None] < sel[:, X_MAX, None, None])
                  & (ym[None, None, :] > sel[:, Y_MIN, None, None]) & (ym[None, None, :] < sel[:, Y_MAX, None, None]))
        roof = np.where(inside, sel[:, HEIGHT, None, None], 0.0).max(axis=0)  # (X, Y)
        w = np.diff(xs)[:, None] * np.diff(ys)[None, :]
        cover[k] = float((w * inside.any(axis=0)).sum() / area)
        mean_h[k] = float((w * roof).sum() / area)
    return cover, mean_h


def map_layers(true_world: World, city: City, layers=LAYERS) -> tuple[np.ndarray, np.ndarray]:
    """(C, nx, ny) layers on the lattice (index [c, i, j], lattice p = i * ny + j) and their pad values."""
    unknown = sorted(set(layers) - set(LAYERS))
    if unknown:
        raise ValueError(f"unknown map layer {unknown[0]!r} (choose from {', '.join(LAYERS)})")
    lat = true_world.lattice
    nx, ny = lat.shape
    out = {}
    if {"buildings", "heights"} & set(layers):
        cover, mean_h = building_summary(city, lat.positions, lat.step)
        out["buildings"], out["heights"] = cover, mean_h / true_world.altitude
    out["nfz"] = np.zeros(lat.n)
    for name, p in (("start", lat.start_index), ("end", lat.end_index)):
        out[name] = np.zeros(lat.n)
        out[name][p] = 1.0
    radio = true_world.step_data[:, 0]  # hover: expected data of one step at the cell
    out["radio"] = radio / max(float(radio.max()), 1e-12)
    maps = np.stack([out[name].reshape(nx, ny) for name in layers]).astype(np.float32)
    return maps, np.array([PAD[name] for name in layers], np.float32)


def _pad(maps: np.ndarray, pad: np.ndarray, mx: int, my: int) -> np.ndarray:
    c, nx, ny = maps.shape
    out = np.broadcast_to(pad[:, None, None], (c, nx + 2 * mx, ny + 2 * my)).copy()
    out[:, mx : mx + nx, my : my + ny] = maps
    return out


def local_maps(maps: np.ndarray, pad: np.ndarray, size: int) -> np.ndarray:
    """(P, C, size, size): the size x size crop centred on each cell, padded outside the map."""
    if size < 1 or size % 2 != 1:
        raise ValueError(f"local map size must be odd and >= 1 (got {size})")
    c, nx, ny = maps.shape
    r = size // 2
    padded = _pad(maps, pad, r, r)
    return np.stack([padded[:, i : i + size, j : j + size] for i in range(nx) for j in range(ny)])


def global_shape(nx: int, ny: int, g: int, min_blocks: int = 1) -> tuple[int, int]:
    """Pooled blocks per axis: enough odd-count g-blocks around the centre block to see the whole map.

    At least ``min_blocks`` per axis (the valid convolutions need them on a small map): the extra blocks
    lie outside the map and hold its pad values.
    """
    h = (g - 1) // 2
    kmin = max(0, min_blocks // 2)
    kx, ky = (max(kmin, -(-(n - 1 - h) // g)) for n in (nx, ny))
    return 2 * kx + 1, 2 * ky + 1


def global_maps(maps: np.ndarray, pad: np.ndarray, g: int, min_blocks: int = 1) -> np.ndarray:
    """(P, C, Gx, Gy): the UAV-centred map average-pooled in g x g blocks, the UAV in the centre block."""
    if g < 1 or g % 2 != 1:
        raise ValueError(f"global map scaling must be odd and >= 1 (got {g})")
    c, nx, ny = maps.shape
    gx, gy = global_shape(nx, ny, g, min_blocks)
    wx, wy = gx * g, gy * g  # window of cells around the UAV, centred
    padded = _pad(maps, pad, wx // 2, wy // 2)
    out = np.empty((nx * ny, c, gx, gy), np.float32)
    for i in range(nx):
        for j in range(ny):
            win = padded[:, i : i + wx, j : j + wy]
            out[i * ny + j] = win.reshape(c, gx, g, gy, g).mean(axis=(2, 4))
    return out


class MapObservation:
    """The local and global maps of every lattice cell, and the encoder of env observations for them.

    The encoded observation is ``[p, b / b_max]``: the UAV's lattice cell (the network looks its maps
    up) and the battery, the paper's only scalar input. Buffers thus stay three floats per state.
    """

    def __init__(self, true_world: World, city: City, layers=LAYERS, local_size: int = 9,
                 global_scaling: int = 3, min_global: int = 1):
        self.layers = tuple(layers)
        maps, pad = map_layers(true_world, city, self.layers)
        self.maps, self.pad = maps, pad
        self.local = local_maps(maps, pad, local_size)
        self.global_ = global_maps(maps, pad, global_scaling, min_global)
        lat = true_world.lattice
        self.size = np.asarray(true_world.city.size, dtype=np.float64)
        self.origin = lat.positions.min(axis=0)
        self.step = lat.step
        self.nx, self.ny = lat.shape
        self.dim = 2

    def cell(self, obs: np.ndarray) -> np.ndarray:
        """Lattice index of env observations [x/Lx, y/Ly, b/b_max]."""
        xy = np.asarray(obs, np.float64)[..., :2] * self.size
        ij = np.rint((xy - self.origin) / self.step).astype(int)
        return np.clip(ij[..., 0], 0, self.nx - 1) * self.ny + np.clip(ij[..., 1], 0, self.ny - 1)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        out = np.empty(obs.shape[:-1] + (2,), np.float32)
        out[..., 0] = self.cell(obs)
        out[..., 1] = obs[..., 2]
        return out
