"""Restricted zones: areas no equipment may enter."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from fastapi import APIRouter
from fastapi.responses import Response
from pydantic import Field

from app.api.deps import DB, Admin, Reader
from app.api.params import DatumFields, DatumTransformationOut, Geometry, Id, Line, Paging
from app.api.schemas import ListOf, Out
from app.services import zones as zone_service

router = APIRouter(prefix="/restricted-zones", tags=["restricted zones"])


class ZoneIn(DatumFields):
    """A restricted zone."""

    name: Line = Field(min_length=1, max_length=200)
    description: str = Field(default="", max_length=5000)
    area: Geometry
    crs: str = Field(default="EPSG:4326", min_length=1, max_length=20000)


class ZonePatch(DatumFields):
    """Changes to a restricted zone."""

    name: Line | None = Field(default=None, min_length=1, max_length=200)
    description: str | None = Field(default=None, max_length=5000)
    area: Geometry | None = None
    crs: str | None = Field(default=None, min_length=1, max_length=20000)


class ZoneOut(Out):
    """A stored restricted zone (WGS84 GeoJSON)."""

    id: int
    name: str
    description: str
    area: dict[str, Any]
    crs: str
    datum_transformation: DatumTransformationOut | None = Field(
        description="how `crs` was transformed to WGS84 and how accurately"
    )
    area_m2: float
    created_at: datetime
    updated_at: datetime


def _out(z: Any) -> ZoneOut:
    """A ZoneOut from a row."""
    return ZoneOut.model_validate(
        {**{k: getattr(z, k) for k in ZoneOut.model_fields if k != "crs"}, "crs": z.source_crs}
    )


@router.post("", response_model=ZoneOut, status_code=201)
def create_zone(body: ZoneIn, db: DB, who: Admin) -> ZoneOut:
    """Create a restricted zone."""
    zone = zone_service.create_zone(db, body.model_dump(), who.actor)
    db.commit()
    return _out(zone)


@router.get("", response_model=ListOf[ZoneOut])
def list_zones(db: DB, _: Reader, page: Paging) -> dict[str, Any]:
    """All restricted zones."""
    items, nxt = zone_service.list_zones(db, page.cursor, page.limit)
    return {"items": [_out(z) for z in items], "next_cursor": nxt}


@router.get("/{zone_id}", response_model=ZoneOut)
def get_zone(zone_id: Id, db: DB, _: Reader) -> ZoneOut:
    """One restricted zone."""
    return _out(zone_service.get_zone(db, zone_id))


@router.put("/{zone_id}", response_model=ZoneOut)
def update_zone(zone_id: Id, body: ZonePatch, db: DB, who: Admin) -> ZoneOut:
    """Change a restricted zone."""
    zone = zone_service.update_zone(db, zone_id, body.model_dump(exclude_unset=True), who.actor)
    db.commit()
    return _out(zone)


@router.delete("/{zone_id}", status_code=204)
def delete_zone(zone_id: Id, db: DB, who: Admin) -> Response:
    """Delete a restricted zone."""
    zone_service.delete_zone(db, zone_id, who.actor)
    db.commit()
    return Response(status_code=204)
