"""Licensed-area polygons: strict GeoJSON validation, CRS transform, area."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely
from pyproj import CRS, Geod
from shapely.geometry import MultiPolygon, Polygon, mapping

from app.geo import antimeridian
from app.geo.crs import crs_label, normalize_gk_eastings
from app.geo.datums import (
    DEFAULT_MAX_ERROR_M,
    DatumLink,
    SiteTransformation,
    approx_lonlat,
    link_for,
)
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
    """Validate a GeoJSON Polygon/MultiPolygon in `crs` and return it in WGS84 lon/lat."""
    return area_to_wgs84(geojson, crs, field, close_rings)[0]


def area_to_wgs84(
    geojson: Any,
    crs: CRS,
    field: str = "licensed_area",
    close_rings: bool = False,
    site: SiteTransformation | None = None,
    max_error_m: float = DEFAULT_MAX_ERROR_M,
) -> tuple[Polygon | MultiPolygon, DatumLink]:
    """Validate a GeoJSON Polygon/MultiPolygon in `crs`; return it in WGS84 lon/lat and the
    datum transformation used (chosen for the polygon's extent, see `app.geo.datums`).

    Nothing is repaired: an unclosed ring, too few corners, a self-intersection or a hole
    outside its shell is a GeoError naming the place. `close_rings` closes rings given as
    corner lists (CSV import), which is the format, not a repair. Positions outside the
    CRS's area of use are refused, and when swapping x and y would put them inside, the
    message says the axes look swapped. A polygon crossing ±180° longitude is cut there
    into a MultiPolygon (`app.geo.antimeridian`).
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

    def where(pi: int, ri: int) -> str:
        return (
            f"{field}.coordinates[{pi}][{ri}]"
            if kind == "MultiPolygon"
            else f"{field}.coordinates[{ri}]"
        )

    if crs.is_geographic:
        polys = antimeridian.unwrap(polys, where)
    src_geom = _build(polys)
    reason = shapely.is_valid_reason(src_geom)
    if reason != "Valid Geometry":
        raise GeoError(f"invalid polygon: {_describe(reason)} (in {crs_label(crs)})", field)

    if crs.is_projected:
        try:
            polys = [
                [
                    np.column_stack(
                        [normalize_gk_eastings(crs, r[:, 0], f"{field}.coordinates"), r[:, 1]]
                    )
                    for r in rings
                ]
                for rings in polys
            ]
        except GeoError:
            allx = np.concatenate([r[:, 0] for rings in polys for r in rings])
            ally = np.concatenate([r[:, 1] for rings in polys for r in rings])
            _check_area_of_use(crs, allx, ally, field, only_swapped=True)
            raise
    for pi, rings in enumerate(polys):
        for ri, ring in enumerate(rings):
            xs, ys = approx_lonlat(crs, ring[:, 0], ring[:, 1])
            bad = ~(np.isfinite(xs) & np.isfinite(ys) & (np.abs(ys) <= 90))
            if bad.any():
                i = int(np.argmax(bad))
                raise GeoError(
                    f"position {ring[i].tolist()} is not a place on Earth in {crs_label(crs)}"
                    " (wrong crs, or latitude and longitude swapped?)",
                    f"{field}.coordinates[{pi}][{ri}][{i}]"
                    if kind == "MultiPolygon"
                    else f"{field}.coordinates[{ri}][{i}]",
                )
    allx = np.concatenate([r[:, 0] for rings in polys for r in rings])
    ally = np.concatenate([r[:, 1] for rings in polys for r in rings])
    _check_area_of_use(crs, allx, ally, field)
    link = link_for(crs, allx, ally, site, max_error_m, field="crs")
    out = [[np.column_stack(link.to_wgs84(r[:, 0], r[:, 1])) for r in rings] for rings in polys]
    out = antimeridian.unwrap(out, where)
    for pi, rings in enumerate(out):
        for ri, ring in enumerate(rings):
            far = ~(np.abs(ring[:, 0]) <= 540.0) | ~(np.abs(ring[:, 1]) <= 90.0)
            if far.any():
                i = int(np.argmax(far))
                raise GeoError(
                    f"position {polys[pi][ri][i].tolist()} is not a place on Earth in "
                    f"{crs_label(crs)}",
                    f"{where(pi, ri)}[{i}]",
                )
    geom = _build(out)
    if antimeridian.crosses(out):
        parts = antimeridian.cut(out)
        geom = parts[0] if len(parts) == 1 else MultiPolygon(parts)
    if not geom.is_valid:
        raise GeoError(
            f"polygon becomes invalid in WGS84: {_describe(shapely.is_valid_reason(geom))}", field
        )
    return geom, link


AREA_OF_USE_MARGIN_DEG = 1.0


def _inside_area_of_use(crs: CRS, xs: np.ndarray, ys: np.ndarray) -> bool | None:
    """Whether every point lies in the CRS's area of use (with a margin); None if unknown."""
    aou = crs.area_of_use
    if aou is None:
        return None
    lon, lat = approx_lonlat(crs, xs, ys)
    if not np.all(np.isfinite(lon) & np.isfinite(lat)):
        return False
    m = AREA_OF_USE_MARGIN_DEG
    # longitude east of the area's west edge, in [0, 360): inside when within its width
    width = (aou.east - aou.west) % 360.0 or 360.0
    off = (lon - (aou.west - m)) % 360.0
    return bool(
        np.all(off <= width + 2 * m) and np.all((lat >= aou.south - m) & (lat <= aou.north + m))
    )


def _check_area_of_use(
    crs: CRS, xs: np.ndarray, ys: np.ndarray, field: str, only_swapped: bool = False
) -> None:
    """Refuse positions far outside the CRS's area of use; say so when x and y look swapped
    (with `only_swapped`, refuse only then)."""
    try:
        inside = _inside_area_of_use(crs, normalize_gk_eastings(crs, xs), ys)
    except GeoError:
        inside = False
    if inside is not False:
        return
    aou = crs.area_of_use
    assert aou is not None
    where = (
        f"the area of use of {crs_label(crs)} ({aou.name}: lon {aou.west:g}..{aou.east:g}, "
        f"lat {aou.south:g}..{aou.north:g})"
    )
    sx, sy = ys, xs
    if crs.is_projected:
        try:
            sx = normalize_gk_eastings(crs, sx)
        except GeoError:
            sx = ys
    if _inside_area_of_use(crs, sx, sy):
        order = (
            "send xy_order=northing_easting for a corner list whose X is the northing (as "
            "Chinese licences print it), or give GeoJSON positions as [easting, northing]"
            if crs.is_projected
            else "GeoJSON positions are [longitude, latitude]"
        )
        raise GeoError(
            f"the coordinates lie outside {where}, but inside it with x and y swapped: the "
            f"axes look swapped; {order}",
            f"{field}.coordinates",
        )
    if only_swapped:
        return
    raise GeoError(
        f"the coordinates lie outside {where}: wrong crs, or a zone prefix missing?",
        f"{field}.coordinates",
    )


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
