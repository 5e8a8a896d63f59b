"""Shared handling of polygon inputs for licensed areas and restricted zones."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from app.errors import InvalidError, loc_of
from app.geo.crs import crs_label, parse_crs
from app.geo.errors import GeoError
from app.geo.polygons import area_to_wgs84, geodesic_area_m2, to_geojson
from app.services.datums import max_error_m, site_from_request


@dataclass(frozen=True)
class AreaInput:
    """A validated area: WGS84 GeoJSON, the CRS it came in, its transformation and area."""

    geojson: dict[str, Any]
    source_crs: str
    datum_transformation: dict[str, Any]
    area_m2: float

    def columns(self, geom_column: str) -> dict[str, Any]:
        """The row's columns for this area (`geom_column` holds the GeoJSON)."""
        return {
            geom_column: self.geojson,
            "source_crs": self.source_crs,
            "datum_transformation": self.datum_transformation,
            "area_m2": self.area_m2,
        }


def datum_needs_area(data: dict[str, Any], field: str, loc: tuple[str | int, ...]) -> None:
    """A CRS or site transformation only means something with the area it applies to."""
    if data.get(field) is not None:
        return
    for k in ("crs", "towgs84", "convention", "pipeline", "site_transformation"):
        if data.get(k) is not None:
            raise InvalidError(f"{k} applies to {field}: send them together", [*loc, k])


def set_area(row: Any, area: AreaInput, geom_column: str) -> dict[str, float]:
    """Store a new area on a row; the audit note of the change."""
    for k, v in area.columns(geom_column).items():
        setattr(row, k, v)
    return {"area_m2": round(area.area_m2, 1)}


def read_area(
    session: Session,
    data: dict[str, Any],
    field: str,
    loc_prefix: tuple[str | int, ...] = ("body",),
    close_rings: bool = False,
) -> AreaInput:
    """Validate and transform `data[field]` (in `data["crs"]`, with the request's site
    transformation if any); InvalidError names the place."""
    site = site_from_request(session, data, loc_prefix)
    try:
        crs = parse_crs(data.get("crs") or "EPSG:4326", "crs")
        geom, link = area_to_wgs84(
            data[field], crs, field, close_rings=close_rings, site=site, max_error_m=max_error_m()
        )
    except GeoError as exc:
        raise InvalidError(exc.message, [*loc_prefix, *loc_of(exc.field)]) from exc
    return AreaInput(to_geojson(geom), crs_label(crs), link.record(), geodesic_area_m2(geom))
