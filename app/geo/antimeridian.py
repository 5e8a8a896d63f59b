"""Polygons that cross ±180° longitude: cut at the line on input, joined for metric use.

A ring whose consecutive vertices are more than 180° apart in longitude crosses the
antimeridian (the short way round, as every licence does). On input its longitudes are
made continuous (`unwrap`), and the polygon is cut at ±180° into parts that each lie in
[-180, 180] (`cut`, RFC 7946 §3.1.9), so containment on plain lon/lat is right on both
sides. Distances and drawings in a camera's metric frame use the parts joined again
(`joined_rings`, longitudes past 180° where needed), so the cut is no boundary there.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon, box

from app.geo.errors import GeoError
from app.geo.rings import geojson_polygons

Polys = list[list[np.ndarray]]
_SNAP_DEG = 1e-9  # cut vertices this close to ±180° are put on it exactly
_TURN = np.array([360.0, 0.0])  # one turn east, as an (x, y) offset
MAX_TURNS = 3  # `cut` refuses a polygon wider than this many sheets of 360°


def _continuous(lon: np.ndarray) -> np.ndarray | None:
    """Longitudes with every step taken the short way (< 180°); the input itself when no
    step crosses the line; None when the ring does not close that way (it circles a pole)."""
    step = np.diff(lon)
    jumps = np.where(step > 180.0, -1, np.where(step < -180.0, 1, 0))
    if not jumps.any():
        return lon
    turns = np.concatenate([[0], np.cumsum(jumps)])
    if turns[-1] != 0:
        return None
    return lon + 360.0 * turns


def unwrap(polys: Polys, where: Callable[[int, int], str]) -> Polys:
    """Each ring with continuous longitudes and each hole next to its shell; a GeoError
    (at `where(polygon, ring)`) for a ring that goes round a pole."""
    out: Polys = []
    for pi, rings in enumerate(polys):
        new: list[np.ndarray] = []
        for ri, ring in enumerate(rings):
            lon = _continuous(ring[:, 0].copy())
            if lon is None:
                raise GeoError(
                    "the ring goes all the way round the Earth (around a pole); give it as "
                    "parts that do not",
                    where(pi, ri),
                )
            if ri > 0:
                lon = lon - 360.0 * round((float(lon.mean()) - float(new[0][:, 0].mean())) / 360)
            new.append(np.column_stack([lon, ring[:, 1]]))
        out.append(new)
    return out


def _snap(xy: np.ndarray) -> np.ndarray:
    """Put x within _SNAP_DEG of ±180 exactly on it."""
    x = xy[:, 0]
    near = np.abs(np.abs(x) - 180.0) < _SNAP_DEG
    if near.any():
        xy = xy.copy()
        xy[near, 0] = np.copysign(180.0, x[near])
    return xy


def cut(polys: Polys) -> list[Polygon]:
    """Polygons (shell first, unwrapped longitudes) as parts within [-180, 180]: a polygon
    inside that range is kept as it is; one reaching past ±180° is cut there and each
    piece moved by whole turns into the range."""
    parts: list[Polygon] = []
    for rings in polys:
        poly = Polygon(rings[0], rings[1:])
        x0, _, x1, _ = poly.bounds
        if x0 >= -180.0 and x1 <= 180.0:
            parts.append(poly)
            continue
        first, last = math.floor((x0 + 180.0) / 360.0), math.floor((x1 + 180.0) / 360.0)
        if last - first >= MAX_TURNS:
            raise GeoError(f"a polygon spans over {MAX_TURNS} turns of longitude")
        for k in range(first, last + 1):
            sheet = box(-180.0 + 360.0 * k, -90.0, 180.0 + 360.0 * k, 90.0)
            piece = shapely.transform(poly.intersection(sheet), lambda c, k=k: c - k * _TURN)
            piece = shapely.transform(piece, _snap)
            parts.extend(
                p for p in shapely.get_parts(piece) if p.geom_type == "Polygon" and p.area > 0
            )
    return parts


def crosses(polys: Polys) -> bool:
    """Whether any ring reaches past ±180° (after `unwrap`)."""
    return any(np.abs(r[:, 0]).max() > 180.0 for rings in polys for r in rings)


def rings_of(geom: Polygon | MultiPolygon) -> list[np.ndarray]:
    """Every ring (shell first, then holes) of every part."""
    out = []
    for p in getattr(geom, "geoms", [geom]):
        out.append(np.asarray(p.exterior.coords))
        out.extend(np.asarray(h.coords) for h in p.interiors)
    return out


def joined_rings(geojson: dict[str, Any]) -> list[np.ndarray]:
    """The rings of a stored WGS84 (Multi)Polygon with parts cut at ±180° joined again
    (their western parts moved one turn east), for distances and drawing in a metric frame;
    the plain rings when no part touches both sides of the line."""
    polys = geojson_polygons(geojson)
    plain = [r for p in polys for r in p]
    xs = np.concatenate([r[:, 0] for r in plain])
    if not ((xs == 180.0).any() and (xs == -180.0).any()):
        return plain
    parts = [Polygon(p[0], p[1:]) for p in polys]
    moved = [
        shapely.transform(p, lambda c: c + _TURN) if p.bounds[0] == -180.0 else p for p in parts
    ]
    return rings_of(shapely.union_all(moved))
