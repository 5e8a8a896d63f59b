"""Shared handling of polygon inputs for licensed areas and restricted zones."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from app.errors import InvalidError, loc_of
from app.geo.crs import crs_label, parse_crs
from app.geo.errors import GeoError
from app.geo.polygons import geodesic_area_m2, parse_area, to_geojson


@dataclass(frozen=True)
class AreaInput:
    """A validated area: WGS84 GeoJSON, the CRS it came in, and its area."""

    geojson: dict[str, Any]
    source_crs: str
    area_m2: float


def read_area(
    geojson: Any,
    crs_text: str,
    field: str,
    loc_prefix: tuple[str | int, ...] = ("body",),
    close_rings: bool = False,
) -> AreaInput:
    """Validate and transform an input polygon; InvalidError names the place."""
    try:
        crs = parse_crs(crs_text, "crs")
        geom = parse_area(geojson, crs, field, close_rings=close_rings)
    except GeoError as exc:
        raise InvalidError(exc.message, [*loc_prefix, *loc_of(exc.field)]) from exc
    return AreaInput(to_geojson(geom), crs_label(crs), geodesic_area_m2(geom))
