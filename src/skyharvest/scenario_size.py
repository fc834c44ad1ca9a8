"""What a scenario would allocate, against the resource limits (limits.py), from its numbers alone.

Checked before any table is built: the lattice, planning and link tables of every UAV, and the ray-traced
radio map. A problem is one line "key: reason" naming the scenario key (``uav.step``, ``uavs[1].battery``).
"""

from __future__ import annotations

import math

from .limits import MAX_CELLS, MAX_CITY_EXTENT_M, MAX_LATTICE_CELLS, MAX_PLAN_STATES, MAX_SAMPLE_LINKS


def size_problem(spec, size: tuple[float, float]) -> str | None:
    """What the scenario would allocate over a city of ``size`` metres, against the limits: "key: reason",
    or None. Upper bounds computed from the numbers alone, before any table is built."""
    lx, ly = size
    if max(lx, ly) > MAX_CITY_EXTENT_M:
        return f"city: a {lx:g} x {ly:g} m map is over the limit of {MAX_CITY_EXTENT_M:g} m a side"
    uavs = spec.uav_list
    for i, u in enumerate(uavs):
        problem = _uav_size_problem(spec, u, size)
        if problem:
            return f"uavs[{i}].{problem}" if spec.uavs else f"uav.{problem}"
    return _radio_map_problem(spec, uavs[0], size)


def _uav_size_problem(spec, u, size: tuple[float, float]) -> str | None:
    """One UAV's lattice, planning and link tables against the limits: "key: reason" (key inside the UAV)."""
    lx, ly = size
    positions = (math.floor(lx / u.step) + 1) * (math.floor(ly / u.step) + 1)
    if positions > MAX_LATTICE_CELLS:
        return (f"step: {u.step:g} m over the {lx:g} x {ly:g} m map gives {positions:,} lattice positions "
                f"(at most {MAX_LATTICE_CELLS:,})")
    states = positions * (round(2 * u.battery) + 1)
    if states > MAX_PLAN_STATES:
        return (f"battery: {u.battery:g} over {positions:,} lattice positions gives {states:,} planning states "
                f"(at most {MAX_PLAN_STATES:,})")
    links = positions * (2 * u.samples_per_step - 1) * len(spec.nodes)
    if links > MAX_SAMPLE_LINKS:
        return (f"samples_per_step: {u.samples_per_step} samples per step to {len(spec.nodes)} nodes over "
                f"{positions:,} lattice positions give about {links:,} links (at most {MAX_SAMPLE_LINKS:,})")
    return None


def _radio_map_problem(spec, u, size: tuple[float, float]) -> str | None:
    lx, ly = size
    if spec.channel.model == "raytraced":
        from .raytracing import margin_cells

        rt = spec.channel.raytracing
        cell = rt.cell(u)
        margin = 2 * margin_cells(rt.smoothing_m, cell) + 2
        cells = (lx / cell + margin) * (ly / cell + margin)
        if cells > MAX_CELLS:
            return (f"channel.raytracing.cell_size: {cell:g} m gives about {cells:,.0f} radio-map cells per node "
                    f"over the map (at most {MAX_CELLS:,})")
    return None
