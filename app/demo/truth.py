"""What the demo's scenario knows that the server has to find out: where each machine
truly is (on the true terrain) at a script time, and the volumes dug between the base DEM
and the newest survey, inside a licence, outside it and below its floor."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry import shape

from app.demo.render import World
from app.demo.scenario import _TO_UTM, Machine, lonlat, utm


@dataclass(frozen=True)
class Truth:
    """A machine's true place: WGS84 lon/lat, the ground height under it (DEM datum) and
    the local east/north metres."""

    lon: float
    lat: float
    height_m: float
    e: float
    n: float


def machine_truth(world: World, fleet: list[Machine], t: float) -> dict[str, Truth]:
    """Every machine's true place at script time `t` (its ground on the true terrain)."""
    out = {}
    for m in fleet:
        e, n = m.at(t)
        lon, lat = lonlat(e, n)
        out[m.name] = Truth(lon, lat, world.ground(e, n), e, n)
    return out


@dataclass(frozen=True)
class VolumeTruth:
    """Excavated volume (m³) between the base DEM and the newest survey."""

    inside_m3: float
    outside_m3: float  # outside the licence, within `radius_m` of it
    below_floor_m3: float | None  # inside, under the licence floor (None: no floor)


def volume_truth(
    world: World, licensed_area: dict[str, Any], floor_m: float | None, radius_m: float = 500.0
) -> VolumeTruth:
    """The dug volumes for a licence, exactly: the two surfaces are defined on the same
    10 m grid, so the sum over its cells of the height removed is the volume."""
    if world.base is None:
        return VolumeTruth(0.0, 0.0, None if floor_m is None else 0.0)
    before, after = world.base.z, world.heights.z
    e, n = world.heights.en()
    x, y = utm(e, n)  # type: ignore[arg-type]
    ring = [_TO_UTM.transform(lon, lat) for lon, lat in licensed_area["coordinates"][0]]
    poly = shape({"type": "Polygon", "coordinates": [ring]})
    inside = shapely.contains_xy(poly, x, y)
    near = shapely.contains_xy(poly.buffer(radius_m), x, y) & ~inside
    cell = world.heights.cell_m**2
    cut = np.maximum(before - after, 0.0)
    below = None
    if floor_m is not None:
        below = float((np.maximum(np.minimum(before, floor_m) - after, 0.0) * inside).sum() * cell)
    return VolumeTruth(float(cut[inside].sum() * cell), float(cut[near].sum() * cell), below)
