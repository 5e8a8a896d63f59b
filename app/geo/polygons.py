"""Licensed-area polygons: strict GeoJSON validation, CRS transform, area."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely
from pyproj import CRS, Geod
from shapely.geometry import MultiPolygon, Polygon, mapping

from app.geo.crs import WGS84, crs_label, normalize_gk_eastings, transformer
from app.geo.errors import GeoError

_GEOD = Geod(ellps="WGS84")
Ring = list[tuple[float, float]]


def _ring(raw: Any, where: str, close: bool) -> np.ndarray:
    """One ring as an (n, 2) array, checked for numbers, closure and size."""
    if not isinstance(raw, list):
        raise GeoError("a ring must be a list of [x, y] positions", where)
    pts = []
    for i, pos in enumerate(raw):
        if not isinstance(pos, list | tuple) or len(pos) not in (2, 3):
            raise GeoError("a position must be [x, y] or [x, y, z]", f"{where}[{i}]")
        try:
            x, y = float(pos[0]), float(pos[1])
        except (TypeError, ValueError) as exc:
            raise GeoError("a position must hold numbers", f"{where}[{i}]") from exc
        if isinstance(pos[0], bool) or isinstance(pos[1], bool):
            raise GeoError("a position must hold numbers", f"{where}[{i}]")
        if not (math.isfinite(x) and math.isfinite(y)):
            raise GeoError("a position must hold finite numbers", f"{where}[{i}]")
        pts.append((x, y))
    arr = np.asarray(pts, dtype=float).reshape(-1, 2)
    if close and len(arr) >= 1 and not np.array_equal(arr[0], arr[-1]):
        arr = np.vstack([arr, arr[:1]])
    if len(arr) >= 2 and not np.array_equal(arr[0], arr[-1]):
        raise GeoError(
            f"ring is not closed: first position {arr[0].tolist()} differs from last "
            f"{arr[-1].tolist()}",
            where,
        )
    if len(np.unique(arr[:-1], axis=0)) < 3:
        raise GeoError(f"ring needs at least 3 distinct corners, has {len(arr) - 1}", where)
    return arr


def _polygon_rings(raw: Any, where: str, close: bool) -> list[np.ndarray]:
    """The rings of one polygon (shell first)."""
    if not isinstance(raw, list) or not raw:
        raise GeoError("a polygon must be a non-empty list of rings", where)
    return [_ring(r, f"{where}[{i}]", close) for i, r in enumerate(raw)]


def parse_area(
    geojson: Any, crs: CRS, field: str = "licensed_area", close_rings: bool = False
) -> Polygon | MultiPolygon:
    """Validate a GeoJSON Polygon/MultiPolygon in `crs` and return it in WGS84 lon/lat.

    Nothing is repaired: an unclosed ring, too few corners, a self-intersection or a hole
    outside its shell is a GeoError naming the place. `close_rings` closes rings given as
    corner lists (CSV import), which is the format, not a repair.
    """
    if not isinstance(geojson, dict):
        raise GeoError("must be a GeoJSON object", field)
    kind = geojson.get("type")
    coords = geojson.get("coordinates")
    if kind == "Polygon":
        polys = [_polygon_rings(coords, f"{field}.coordinates", close_rings)]
    elif kind == "MultiPolygon":
        if not isinstance(coords, list) or not coords:
            raise GeoError("a MultiPolygon needs at least one polygon", f"{field}.coordinates")
        polys = [
            _polygon_rings(p, f"{field}.coordinates[{i}]", close_rings)
            for i, p in enumerate(coords)
        ]
    else:
        raise GeoError(f"type must be Polygon or MultiPolygon, not {kind!r}", f"{field}.type")

    src_geom = _build(polys)
    reason = shapely.is_valid_reason(src_geom)
    if reason != "Valid Geometry":
        raise GeoError(f"invalid polygon: {_describe(reason)} (in {crs_label(crs)})", field)

    out = []
    tr = transformer(crs, WGS84) if not crs.equals(WGS84) else None
    for pi, rings in enumerate(polys):
        moved = []
        for ri, ring in enumerate(rings):
            xs, ys = ring[:, 0], ring[:, 1]
            if crs.is_projected:
                xs = normalize_gk_eastings(crs, xs, f"{field}.coordinates")
            if tr is not None:
                xs, ys = tr.transform(xs, ys)
            xs, ys = np.asarray(xs), np.asarray(ys)
            bad = ~(np.isfinite(xs) & np.isfinite(ys) & (np.abs(xs) <= 180) & (np.abs(ys) <= 90))
            if bad.any():
                i = int(np.argmax(bad))
                raise GeoError(
                    f"position {ring[i].tolist()} is not a place on Earth in {crs_label(crs)}"
                    " (wrong crs?)",
                    f"{field}.coordinates[{pi}][{ri}][{i}]"
                    if kind == "MultiPolygon"
                    else f"{field}.coordinates[{ri}][{i}]",
                )
            moved.append(np.column_stack([xs, ys]))
        out.append(moved)
    geom = _build(out)
    if not geom.is_valid:
        raise GeoError(
            f"polygon becomes invalid in WGS84: {_describe(shapely.is_valid_reason(geom))}", field
        )
    return geom


def _build(polys: list[list[np.ndarray]]) -> Polygon | MultiPolygon:
    """A shapely geometry from lists of rings."""
    shapes = [Polygon(rings[0], rings[1:]) for rings in polys]
    return shapes[0] if len(shapes) == 1 else MultiPolygon(shapes)


def _describe(reason: str) -> str:
    """Turn GEOS's 'Self-intersection[x y]' into 'self-intersection at (x, y)'."""
    if "[" in reason and reason.endswith("]"):
        what, where = reason[:-1].split("[", 1)
        parts = where.split()
        if len(parts) >= 2:
            return f"{what.lower()} at ({parts[0]}, {parts[1]})"
    return reason.lower()


def geodesic_area_m2(geom: Polygon | MultiPolygon) -> float:
    """Area on the WGS84 ellipsoid in square metres."""
    area, _ = _GEOD.geometry_area_perimeter(geom)
    return abs(float(area))


def to_geojson(geom: Polygon | MultiPolygon) -> dict[str, Any]:
    """A GeoJSON dict with lists (not tuples) for JSON columns."""
    gj = mapping(geom)

    def lists(v: Any) -> Any:
        return [lists(x) for x in v] if isinstance(v, list | tuple) else v

    return {"type": gj["type"], "coordinates": lists(gj["coordinates"])}


def from_geojson(gj: dict[str, Any]) -> Polygon | MultiPolygon:
    """A shapely geometry from a stored WGS84 GeoJSON dict."""
    return shapely.geometry.shape(gj)  # type: ignore[return-value]
