"""The alarm workflow and queries: list, detail, acknowledge, resolve (and its undo),
exports, statistics."""

from __future__ import annotations

import csv
import io
from collections import defaultdict
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta, tzinfo
from typing import Any

from sqlalchemy import Select, select, update
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import Detection
from app.db.lookup import get_or_404
from app.db.models import AuditEntry
from app.db.pagination import paginate
from app.errors import ConflictError, ForbiddenError
from app.rules.kinds import AlarmStatus
from app.services.announce import Change, alarm_changed


@dataclass(frozen=True)
class AlarmFilter:
    """Filters of the alarm list and exports."""

    status: str | None = None
    kind: str | None = None
    mine_id: int | None = None
    camera_id: int | None = None
    since: datetime | None = None
    until: datetime | None = None

    def apply(self, stmt: Select[Any]) -> Select[Any]:
        """Add the filters to a query on Alarm."""
        for col, val in (
            (Alarm.status, self.status),
            (Alarm.kind, self.kind),
            (Alarm.mine_id, self.mine_id),
            (Alarm.camera_id, self.camera_id),
        ):
            if val is not None:
                stmt = stmt.where(col == val)
        if self.since is not None:
            stmt = stmt.where(Alarm.opened_at >= self.since)
        if self.until is not None:
            stmt = stmt.where(Alarm.opened_at < self.until)
        return stmt


def list_alarms(
    session: Session, f: AlarmFilter, cursor: str | None, limit: int
) -> tuple[list[Alarm], str | None]:
    """Newest first, one page."""
    return paginate(session, f.apply(select(Alarm)), Alarm.id, cursor, limit, descending=True)


def get_alarm(session: Session, alarm_id: int) -> Alarm:
    """One alarm or 404."""
    return get_or_404(session, Alarm, alarm_id, "alarm")


def detail(session: Session, alarm_id: int) -> dict[str, Any]:
    """An alarm with its detections, the track path and the audit trail."""
    a = get_alarm(session, alarm_id)
    dets = list(
        session.scalars(
            select(Detection)
            .where(Detection.alarm_id == a.id)
            .order_by(Detection.captured_at, Detection.id)
        )
    )
    path = (
        session.execute(
            select(Detection.captured_at, Detection.longitude, Detection.latitude)
            .where(Detection.track_id == a.track_id, Detection.latitude.is_not(None))
            .order_by(Detection.captured_at, Detection.id)
            .limit(5000)
        ).all()
        if a.track_id is not None  # a camera_fault has no track
        else []
    )
    trail = list(
        session.scalars(
            select(AuditEntry)
            .where(AuditEntry.target_type == "alarm", AuditEntry.target_id == str(a.id))
            .order_by(AuditEntry.at, AuditEntry.id)
        )
    )
    return {
        "alarm": a,
        "detections": dets,
        "track_path": {
            "type": "LineString",
            "coordinates": [[p.longitude, p.latitude] for p in path],
            "times": [p.captured_at.isoformat() for p in path],
        },
        "audit": trail,
    }


def acknowledge(
    session: Session, alarm_id: int, actor: str, note: str, at: datetime | None = None
) -> Alarm:
    """open → acknowledged."""
    a = get_alarm(session, alarm_id)
    if a.status != AlarmStatus.OPEN:
        raise ConflictError(
            f"alarm {alarm_id} is {a.status}; only an open alarm can be acknowledged"
        )
    a.status, a.acknowledged_by = AlarmStatus.ACKNOWLEDGED.value, actor
    a.acknowledged_at = at or datetime.now(UTC)
    if note:
        a.note = note
    alarm_changed(session, a, Change.ACKNOWLEDGED, actor, {"note": note})
    return a


def resolve(
    session: Session,
    alarm_id: int,
    actor: str,
    disposition: str,
    note: str,
    at: datetime | None = None,
) -> Alarm:
    """open or acknowledged → resolved, with a disposition."""
    a = get_alarm(session, alarm_id)
    if a.status == AlarmStatus.RESOLVED:
        raise ConflictError(f"alarm {alarm_id} is already resolved")
    a.status, a.resolved_by = AlarmStatus.RESOLVED.value, actor
    a.resolved_at = at or datetime.now(UTC)
    a.disposition = disposition
    if note:
        a.note = note
    details = {"disposition": disposition, "note": note}
    alarm_changed(session, a, Change.RESOLVED, actor, details)
    return a


def undo_resolve(
    session: Session,
    alarm_id: int,
    actor: str,
    window_s: float,
    note: str = "",
    now: datetime | None = None,
) -> Alarm:
    """resolved → the status it had before (open or acknowledged), by the resolver only and
    within `window_s` seconds of the resolution (server clock)."""
    a = get_alarm(session, alarm_id)
    if a.status != AlarmStatus.RESOLVED or a.resolved_at is None:
        raise ConflictError(
            f"alarm {alarm_id} is {a.status}; only a resolved alarm can be put back"
        )
    if a.resolved_by != actor:
        raise ForbiddenError(f"alarm {alarm_id} was resolved by someone else; only they can undo")
    age = ((now or datetime.now(UTC)) - a.resolved_at).total_seconds()
    if age >= window_s:
        raise ConflictError(
            f"a resolution can be undone within {window_s:g} s; alarm {alarm_id} was "
            f"resolved {age:.0f} s ago"
        )
    # acknowledge is the only way to acknowledged_at, and resolve keeps it: the status before
    back = AlarmStatus.ACKNOWLEDGED if a.acknowledged_at is not None else AlarmStatus.OPEN
    disposition = a.disposition
    # compare-and-set: of two undos at once, only one still finds this resolution
    done = session.execute(
        update(Alarm)
        .where(
            Alarm.id == a.id,
            Alarm.status == AlarmStatus.RESOLVED.value,
            Alarm.resolved_at == a.resolved_at,
        )
        .values(status=back.value, disposition=None, resolved_by=None, resolved_at=None)
        .execution_options(synchronize_session=False)
    )
    if done.rowcount != 1:  # type: ignore[attr-defined]
        raise ConflictError(f"alarm {alarm_id} is no longer resolved")
    session.refresh(a)
    if note:
        a.note = note
    details = {"status": back.value, "disposition": disposition, "note": note}
    alarm_changed(session, a, Change.RESOLUTION_UNDONE, actor, details)
    return a


EXPORT_FIELDS = (
    "id",
    "kind",
    "status",
    "mine_id",
    "zone_id",
    "camera_id",
    "track_id",
    "opened_at",
    "last_seen_at",
    "ended_at",
    "detection_count",
    "latitude",
    "longitude",
    "max_distance_outside_m",
    "acknowledged_by",
    "resolved_by",
    "disposition",
    "note",
)
EXPORT_LIMIT = 100_000


def _rows(session: Session, f: AlarmFilter) -> list[Alarm]:
    """Every alarm the filter selects (oldest first, capped)."""
    return list(session.scalars(f.apply(select(Alarm)).order_by(Alarm.id).limit(EXPORT_LIMIT)))


def _value(a: Alarm, k: str) -> Any:
    """A field for export (times as ISO 8601)."""
    v = getattr(a, k)
    return v.isoformat() if isinstance(v, datetime) else v


def export_csv(session: Session, f: AlarmFilter) -> str:
    """The alarms as CSV (formula-looking text is quoted with a leading apostrophe)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(EXPORT_FIELDS)
    for a in _rows(session, f):
        w.writerow([_csv_safe(_value(a, k)) for k in EXPORT_FIELDS])
    return buf.getvalue()


def _csv_safe(v: Any) -> Any:
    """A cell that a spreadsheet would take for a formula gets a leading apostrophe."""
    if isinstance(v, str) and v and v[0] in "=+-@\t\r":
        return "'" + v
    return v


def export_geojson(session: Session, f: AlarmFilter) -> dict[str, Any]:
    """The alarms as a GeoJSON FeatureCollection of points."""
    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "id": a.id,
                "geometry": {"type": "Point", "coordinates": [a.longitude, a.latitude]},
                "properties": {
                    k: _value(a, k) for k in EXPORT_FIELDS if k not in ("latitude", "longitude")
                },
            }
            for a in _rows(session, f)
        ],
    }


def stats_per_day(
    session: Session, days: int, now: datetime | None = None, zone: tzinfo | None = None
) -> dict[str, Any]:
    """Alarms opened per mine per day (in `zone`, default UTC) over the last `days` days
    (zeros included)."""
    zone = zone or UTC
    now = (now or datetime.now(UTC)).astimezone(zone)
    start = (now - timedelta(days=days - 1)).date()
    since = datetime(start.year, start.month, start.day, tzinfo=zone)
    counts: dict[int | None, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for mine_id, opened in session.execute(
        select(Alarm.mine_id, Alarm.opened_at).where(Alarm.opened_at >= since.astimezone(UTC))
    ):
        counts[mine_id][opened.astimezone(zone).date().isoformat()] += 1
    day_list = [(start + timedelta(days=i)).isoformat() for i in range(days)]
    return {
        "days": day_list,
        "time_zone": str(zone),
        "series": [
            {
                "mine_id": mine_id,
                "counts": [per.get(d, 0) for d in day_list],
                "total": sum(per.values()),
            }
            for mine_id, per in sorted(counts.items(), key=lambda kv: (kv[0] is None, kv[0] or 0))
        ],
    }
