"""Licensed mines: create, change, list, delete; whether a licence is valid today."""

from __future__ import annotations

from datetime import date
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.lookup import delete_audited, get_or_404
from app.db.models import Mine
from app.db.pagination import paginate
from app.errors import ConflictError, InvalidError
from app.rules import licences
from app.services import mine_elevations
from app.services.areas import datum_needs_area, read_area, set_area

MINE_FIELDS = (
    "name",
    "licence_no",
    "valid_from",
    "valid_to",
    "warning_band_m",
    "cross_border_radius_m",
    "alarm_inertia",
    "alarm_min_dwell_s",
    "suspected_excavator_alarms",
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


def create_mine(
    session: Session, data: dict[str, Any], actor: str, loc: tuple[str | int, ...] = ("body",)
) -> Mine:
    """A new mine from validated fields plus `licensed_area` and `crs`."""
    area = read_area(session, data, "licensed_area", loc, bool(data.get("_close_rings")))
    _check_dates(data.get("valid_from"), data.get("valid_to"), list(loc))
    _check_licence_free(session, data["licence_no"])
    mine = Mine(
        **{k: data[k] for k in MINE_FIELDS if data.get(k) is not None},
        **area.columns("licensed_area"),
    )
    mine_elevations.apply(mine, data, loc)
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
    return get_or_404(session, Mine, mine_id, "mine")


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
    datum_needs_area(data, "licensed_area", loc)
    if data.get("licensed_area") is not None:
        area = read_area(session, data, "licensed_area", loc, bool(data.get("_close_rings")))
        changes["licensed_area"] = set_area(mine, area, "licensed_area")
    if data.get("licence_no") is not None:
        _check_licence_free(session, data["licence_no"], mine.id)
    for k in MINE_FIELDS:
        if k in data and (data[k] is not None or k in ("valid_from", "valid_to")):
            if getattr(mine, k) != data[k]:
                changes[k] = str(data[k])
            setattr(mine, k, data[k])
    _check_dates(mine.valid_from, mine.valid_to, list(loc))
    changes.update(mine_elevations.apply(mine, data, loc))
    audit.record(session, actor, "mine.update", "mine", mine.id, changes)
    return mine


def delete_mine(session: Session, mine_id: int, actor: str) -> None:
    """Delete a mine; cameras stop monitoring it."""
    mine = get_mine(session, mine_id)
    details = {"name": mine.name, "licence_no": mine.licence_no}
    delete_audited(session, mine, actor, "mine.delete", "mine", details)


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


def licence_valid_today(mine: Mine) -> bool:
    """Whether the mine's licence is valid today (the server's date)."""
    return licences.valid_on(mine.valid_from, mine.valid_to, date.today())
