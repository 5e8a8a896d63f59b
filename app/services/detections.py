"""Detection rows: every statement that writes or lists them.

A batch's detections are plain rows while it is evaluated and go in one statement.

On PostgreSQL the rows go as one array per column into a fixed `INSERT ... SELECT FROM
unnest(...)`: the statement text is the same for every batch size, so psycopg converts it
once and the server runs it as a prepared statement (a multi-row VALUES list is a new,
long statement for every batch size, parsed again each time). Elsewhere it is one Core
multi-row INSERT.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from datetime import datetime
from functools import cache
from typing import Any

from sqlalchemy import JSON, insert, or_, select, update
from sqlalchemy.dialects import postgresql
from sqlalchemy.orm import Session

from app.db.base import utcnow
from app.db.detection_models import Detection
from app.db.pagination import paginate
from app.rules.physics import UNJUDGED, Plausibility

PLAUSIBLE = Plausibility.PLAUSIBLE.value


@dataclass
class DetRow:
    """The columns of one detection (id once inserted)."""

    camera_id: int
    frame_id: str | None
    captured_at: datetime
    cls: str
    confidence: float | None
    bbox: list[float]
    ground_u: float
    ground_v: float
    pan: float
    tilt: float
    zoom: float
    status: str
    reason: str | None
    latitude: float | None
    longitude: float | None
    height_m: float | None
    range_m: float | None
    uncertainty: dict[str, Any] | None
    relation: str
    mine_id: int | None
    zone_id: int | None
    distance_m: float | None
    p_outside: float | None
    track_id: int | None
    alarm_id: int | None = None
    site_track_id: int | None = None
    position_source: str | None = None  # fused | single, for a located row
    single_position: dict[str, Any] | None = None  # this camera's terrain hit, when fused
    plausibility: str | None = None  # the physics verdict (app/rules/physics.py)
    physics: dict[str, Any] | None = None  # its measured values and reason
    id: int | None = None
    fusion: dict[str, Any] | None = None  # how it was fused (answered, not stored)


_FIELDS = tuple(f.name for f in fields(DetRow) if f.name not in ("id", "fusion"))


@cache
def _pg_insert() -> tuple[str, tuple[str, ...]]:
    """The unnest INSERT of every DetRow column and created_at, and its JSON columns."""
    table = Detection.__table__
    cols = (*_FIELDS, "created_at")
    dialect = postgresql.dialect()  # type: ignore[no-untyped-call]
    json_cols = tuple(c for c in cols if isinstance(table.c[c].type, JSON))
    arrays = ", ".join(
        f"CAST(%({c})s AS text[])"
        if c in json_cols
        else f"CAST(%({c})s AS {table.c[c].type.compile(dialect=dialect)}[])"
        for c in cols
    )
    outs = ", ".join(f"CAST(u.{c} AS json)" if c in json_cols else f"u.{c}" for c in cols)
    sql = (
        f"INSERT INTO {table.name} ({', '.join(cols)}) SELECT {outs} "  # noqa: S608 (model names)
        f"FROM unnest({arrays}) WITH ORDINALITY AS u({', '.join(cols)}, n) "
        f"ORDER BY u.n RETURNING {table.name}.id"
    )
    return sql, json_cols


def insert_rows(session: Session, rows: list[DetRow]) -> None:
    """INSERT the rows (one statement) and set their ids."""
    if not rows:
        return
    conn = session.connection()
    if conn.dialect.name == "postgresql":
        sql, json_cols = _pg_insert()
        params: dict[str, list[Any]] = {
            f: [json.dumps(getattr(r, f)) for r in rows]
            if f in json_cols
            else [getattr(r, f) for r in rows]
            for f in _FIELDS
        }
        params["created_at"] = [utcnow()] * len(rows)
        # ids come from the sequence in the SELECT's order (ORDER BY the ordinality), so
        # sorted they are the rows' ids in order, as SQLAlchemy's own insertmanyvalues
        # assumes for integer keys
        ids = sorted(conn.exec_driver_sql(sql, params).scalars().all())
    else:
        values = [{f: getattr(r, f) for f in _FIELDS} for r in rows]
        table = Detection.__table__
        stmt = insert(table).returning(table.c.id, sort_by_parameter_order=True)
        ids = conn.execute(stmt, values).scalars().all()
    for r, i in zip(rows, ids, strict=True):
        r.id = i


def link_streak(
    session: Session,
    track_id: int,
    alarm_id: int,
    relation: str,
    mine_id: int | None,
    zone_id: int | None,
    since: datetime,
) -> int:
    """Give a new alarm the stored detections of its streak; how many there were."""
    res = session.execute(
        update(Detection)
        .where(
            Detection.track_id == track_id,
            Detection.alarm_id.is_(None),
            Detection.relation == relation,
            Detection.mine_id == mine_id,
            Detection.zone_id == zone_id,
            Detection.captured_at >= since,
            # an implausible sighting (a bird on the same track) is no evidence of the alarm
            or_(Detection.plausibility.is_(None), Detection.plausibility == PLAUSIBLE),
        )
        .values(alarm_id=alarm_id)
    )
    return int(res.rowcount or 0)  # type: ignore[attr-defined]


def list_detections(
    session: Session,
    camera_id: int | None,
    relation: str | None,
    since: datetime | None,
    cursor: str | None,
    limit: int,
    plausibility: frozenset[str] | None = None,
) -> tuple[list[Detection], str | None]:
    """Stored detections, newest first, filtered (`plausibility`: these verdicts only;
    `unjudged` in it: also those without one: off the DEM, no data, or stored before issue
    21; a box in the sky is judged airborne)."""
    stmt = select(Detection)
    if camera_id is not None:
        stmt = stmt.where(Detection.camera_id == camera_id)
    if relation is not None:
        stmt = stmt.where(Detection.relation == relation)
    if since is not None:
        stmt = stmt.where(Detection.captured_at >= since)
    if plausibility is not None:
        verdicts = sorted(plausibility - {UNJUDGED})
        judged = Detection.plausibility.in_(verdicts)
        if UNJUDGED in plausibility:
            judged = or_(judged, Detection.plausibility.is_(None))
        stmt = stmt.where(judged)
    return paginate(session, stmt, Detection.id, cursor, limit, descending=True)
