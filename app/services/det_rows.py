"""Detections as plain rows while a batch is evaluated, inserted in one statement."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import insert
from sqlalchemy.orm import Session

from app.db.ingest_models import Detection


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
    id: int | None = None


def insert_rows(session: Session, rows: list[DetRow]) -> None:
    """INSERT the rows (one multi-row statement) and set their ids."""
    if not rows:
        return
    values = [{k: v for k, v in asdict(r).items() if k != "id"} for r in rows]
    table = Detection.__table__
    stmt = insert(table).returning(table.c.id, sort_by_parameter_order=True)
    # Core, not the ORM bulk path: one multi-row INSERT whatever the None pattern
    ids = session.connection().execute(stmt, values).scalars().all()
    for r, i in zip(rows, ids, strict=True):
        r.id = i
