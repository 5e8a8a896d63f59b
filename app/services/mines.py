"""Licensed mines and restricted zones: create, change, list, delete."""

from __future__ import annotations

from datetime import date
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.models import Mine, RestrictedZone
from app.db.pagination import paginate
from app.errors import ConflictError, InvalidError, NotFoundError
from app.services.areas import read_area

MINE_FIELDS = (
    "name",
    "licence_no",
    "valid_from",
    "valid_to",
    "warning_band_m",
    "cross_border_radius_m",
    "alarm_inertia",
    "alarm_min_dwell_s",
)


def _check_dates(valid_from: date | None, valid_to: date | None, loc: list[str | int]) -> None:
    """valid_from must not be after valid_to."""
    if valid_from and valid_to and valid_from > valid_to:
        raise InvalidError("valid_to is before valid_from", [*loc, "valid_to"])


def _check_licence_free(session: Session, licence_no: str, mine_id: int | None = None) -> None:
    """ConflictError when another mine holds this licence number."""
    other = session.scalar(select(Mine.id).where(Mine.licence_no == licence_no))
    if other is not None and other != mine_id:
        raise ConflictError(f"licence_no {licence_no!r} is already used by mine {other}")


def _datum_needs_area(data: dict[str, Any], field: str, loc: tuple[str | int, ...]) -> None:
    """A CRS or site transformation only means something with the area it applies to."""
    if data.get(field) is not None:
        return
    for k in ("crs", "towgs84", "convention", "pipeline", "site_transformation"):
        if data.get(k) is not None:
            raise InvalidError(f"{k} applies to {field}: send them together", [*loc, k])


def create_mine(
    session: Session, data: dict[str, Any], actor: str, loc: tuple[str | int, ...] = ("body",)
) -> Mine:
    """A new mine from validated fields plus `licensed_area` and `crs`."""
    area = read_area(session, data, "licensed_area", loc, bool(data.get("_close_rings")))
    _check_dates(data.get("valid_from"), data.get("valid_to"), list(loc))
    _check_licence_free(session, data["licence_no"])
    mine = Mine(
        **{k: data[k] for k in MINE_FIELDS if data.get(k) is not None},
        licensed_area=area.geojson,
        source_crs=area.source_crs,
        datum_transformation=area.datum_transformation,
        area_m2=area.area_m2,
    )
    session.add(mine)
    session.flush()
    audit.record(
        session,
        actor,
        "mine.create",
        "mine",
        mine.id,
        {"name": mine.name, "licence_no": mine.licence_no, "area_m2": round(mine.area_m2, 1)},
    )
    return mine


def get_mine(session: Session, mine_id: int) -> Mine:
    """One mine or NotFoundError."""
    mine = session.get(Mine, mine_id)
    if mine is None:
        raise NotFoundError(f"no mine {mine_id}")
    return mine


def update_mine(
    session: Session,
    mine_id: int,
    data: dict[str, Any],
    actor: str,
    loc: tuple[str | int, ...] = ("body",),
) -> Mine:
    """Change the given fields of a mine (others stay as they are)."""
    mine = get_mine(session, mine_id)
    changes: dict[str, Any] = {}
    _datum_needs_area(data, "licensed_area", loc)
    if data.get("licensed_area") is not None:
        area = read_area(session, data, "licensed_area", loc, bool(data.get("_close_rings")))
        mine.licensed_area, mine.source_crs, mine.area_m2 = (
            area.geojson,
            area.source_crs,
            area.area_m2,
        )
        mine.datum_transformation = area.datum_transformation
        changes["licensed_area"] = {"area_m2": round(area.area_m2, 1)}
    if data.get("licence_no") is not None:
        _check_licence_free(session, data["licence_no"], mine.id)
    for k in MINE_FIELDS:
        if k in data and (data[k] is not None or k in ("valid_from", "valid_to")):
            if getattr(mine, k) != data[k]:
                changes[k] = str(data[k])
            setattr(mine, k, data[k])
    _check_dates(mine.valid_from, mine.valid_to, list(loc))
    audit.record(session, actor, "mine.update", "mine", mine.id, changes)
    return mine


def delete_mine(session: Session, mine_id: int, actor: str) -> None:
    """Delete a mine; cameras stop monitoring it."""
    mine = get_mine(session, mine_id)
    session.delete(mine)
    audit.record(
        session,
        actor,
        "mine.delete",
        "mine",
        mine_id,
        {"name": mine.name, "licence_no": mine.licence_no},
    )


def create_zone(session: Session, data: dict[str, Any], actor: str) -> RestrictedZone:
    """A new restricted zone."""
    area = read_area(session, data, "area")
    zone = RestrictedZone(
        name=data["name"],
        description=data.get("description") or "",
        area=area.geojson,
        source_crs=area.source_crs,
        datum_transformation=area.datum_transformation,
        area_m2=area.area_m2,
    )
    session.add(zone)
    session.flush()
    audit.record(session, actor, "zone.create", "restricted_zone", zone.id, {"name": zone.name})
    return zone


def get_zone(session: Session, zone_id: int) -> RestrictedZone:
    """One restricted zone or NotFoundError."""
    zone = session.get(RestrictedZone, zone_id)
    if zone is None:
        raise NotFoundError(f"no restricted zone {zone_id}")
    return zone


def update_zone(session: Session, zone_id: int, data: dict[str, Any], actor: str) -> RestrictedZone:
    """Change the given fields of a restricted zone."""
    zone = get_zone(session, zone_id)
    changes: dict[str, Any] = {}
    _datum_needs_area(data, "area", ("body",))
    if data.get("area") is not None:
        area = read_area(session, data, "area")
        zone.area, zone.source_crs, zone.area_m2 = area.geojson, area.source_crs, area.area_m2
        zone.datum_transformation = area.datum_transformation
        changes["area"] = {"area_m2": round(area.area_m2, 1)}
    for k in ("name", "description"):
        if data.get(k) is not None:
            changes[k] = data[k]
            setattr(zone, k, data[k])
    audit.record(session, actor, "zone.update", "restricted_zone", zone.id, changes)
    return zone


def delete_zone(session: Session, zone_id: int, actor: str) -> None:
    """Delete a restricted zone."""
    zone = get_zone(session, zone_id)
    session.delete(zone)
    audit.record(session, actor, "zone.delete", "restricted_zone", zone_id, {"name": zone.name})


def list_mines(
    session: Session, cursor: str | None, limit: int, q: str | None = None
) -> tuple[list[Mine], str | None]:
    """One page of mines, optionally filtered by a name/licence substring."""
    stmt = select(Mine)
    if q:
        escaped = q.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
        like = f"%{escaped}%"
        stmt = stmt.where(
            Mine.name.ilike(like, escape="\\") | Mine.licence_no.ilike(like, escape="\\")
        )
    return paginate(session, stmt, Mine.id, cursor, limit)


def list_zones(
    session: Session, cursor: str | None, limit: int
) -> tuple[list[RestrictedZone], str | None]:
    """One page of restricted zones."""
    return paginate(session, select(RestrictedZone), RestrictedZone.id, cursor, limit)
