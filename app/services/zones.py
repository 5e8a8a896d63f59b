"""Restricted zones (areas no equipment may enter): create, change, list, delete."""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from app.db import audit
from app.db.lookup import delete_audited, get_or_404, page_of
from app.db.models import RestrictedZone
from app.services.areas import datum_needs_area, read_area, set_area


def create_zone(session: Session, data: dict[str, Any], actor: str) -> RestrictedZone:
    """A new restricted zone."""
    area = read_area(session, data, "area")
    zone = RestrictedZone(
        name=data["name"], description=data.get("description") or "", **area.columns("area")
    )
    session.add(zone)
    session.flush()
    audit.record(session, actor, "zone.create", "restricted_zone", zone.id, {"name": zone.name})
    return zone


def get_zone(session: Session, zone_id: int) -> RestrictedZone:
    """One restricted zone or NotFoundError."""
    return get_or_404(session, RestrictedZone, zone_id, "restricted zone")


def update_zone(session: Session, zone_id: int, data: dict[str, Any], actor: str) -> RestrictedZone:
    """Change the given fields of a restricted zone."""
    zone = get_zone(session, zone_id)
    changes: dict[str, Any] = {}
    datum_needs_area(data, "area", ("body",))
    if data.get("area") is not None:
        changes["area"] = set_area(zone, read_area(session, data, "area"), "area")
    for k in ("name", "description"):
        if data.get(k) is not None:
            changes[k] = data[k]
            setattr(zone, k, data[k])
    audit.record(session, actor, "zone.update", "restricted_zone", zone.id, changes)
    return zone


def delete_zone(session: Session, zone_id: int, actor: str) -> None:
    """Delete a restricted zone."""
    zone = get_zone(session, zone_id)
    delete_audited(session, zone, actor, "zone.delete", "restricted_zone", {"name": zone.name})


def list_zones(
    session: Session, cursor: str | None, limit: int
) -> tuple[list[RestrictedZone], str | None]:
    """One page of restricted zones."""
    return page_of(session, RestrictedZone, cursor, limit)
