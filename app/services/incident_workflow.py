"""The incident workflow and queries: list, detail, acknowledge, resolve (and its undo),
bulk actions. An incident's step is applied to its alarms too, each announced as before."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Select, select, update
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm, Incident
from app.db.lookup import get_or_404
from app.db.models import AuditEntry
from app.db.pagination import paginate
from app.errors import ConflictError, ForbiddenError, NotFoundError, ServiceError
from app.rules.kinds import AlarmStatus, Level
from app.services import alarms
from app.services.announce import IncidentChange, incident_changed, incident_event

__all__ = ["incident_event"]


@dataclass(frozen=True)
class IncidentFilter:
    """Filters of the incident list."""

    status: str | None = None
    level: str | None = None
    mine_id: int | None = None
    ongoing: bool | None = None
    needs_action: bool | None = None
    since: datetime | None = None
    until: datetime | None = None

    def apply(self, stmt: Select[Any]) -> Select[Any]:
        """Add the filters to a query on Incident."""
        for col, val in (
            (Incident.status, self.status),
            (Incident.level, self.level),
            (Incident.mine_id, self.mine_id),
        ):
            if val is not None:
                stmt = stmt.where(col == val)
        if self.ongoing is not None:
            c = Incident.ended_at
            stmt = stmt.where(c.is_(None) if self.ongoing else c.is_not(None))
        if self.needs_action is not None:
            open_violation = (Incident.status == AlarmStatus.OPEN.value) & (
                Incident.level == Level.VIOLATION.value
            )
            stmt = stmt.where(open_violation if self.needs_action else ~open_violation)
        if self.since is not None:
            stmt = stmt.where(Incident.last_seen_at >= self.since)
        if self.until is not None:
            stmt = stmt.where(Incident.opened_at < self.until)
        return stmt


def list_incidents(
    session: Session, f: IncidentFilter, cursor: str | None, limit: int
) -> tuple[list[dict[str, Any]], str | None]:
    """Newest first, one page."""
    rows, nxt = paginate(
        session, f.apply(select(Incident)), Incident.id, cursor, limit, descending=True
    )
    return [incident_event(i) for i in rows], nxt


def get_incident(session: Session, incident_id: int) -> Incident:
    """One incident or 404."""
    return get_or_404(session, Incident, incident_id, "incident")


def members(session: Session, incident_id: int) -> list[Alarm]:
    """The incident's alarm episodes, oldest first."""
    return list(
        session.scalars(
            select(Alarm)
            .where(Alarm.incident_id == incident_id)
            .order_by(Alarm.opened_at, Alarm.id)
        )
    )


def detail(session: Session, incident_id: int) -> dict[str, Any]:
    """An incident with its alarms and its audit trail."""
    inc = get_incident(session, incident_id)
    trail = session.scalars(
        select(AuditEntry)
        .where(AuditEntry.target_type == "incident", AuditEntry.target_id == str(inc.id))
        .order_by(AuditEntry.at, AuditEntry.id)
    )
    return {
        "incident": incident_event(inc),
        "alarms": members(session, inc.id),
        "audit": list(trail),
    }


def acknowledge(session: Session, incident_id: int, actor: str, note: str) -> Incident:
    """open → acknowledged, with every open alarm of it."""
    inc = get_incident(session, incident_id)
    if inc.status != AlarmStatus.OPEN:
        raise ConflictError(
            f"incident {incident_id} is {inc.status}; only an open incident can be acknowledged"
        )
    now = datetime.now(UTC)
    inc.status, inc.acknowledged_by, inc.acknowledged_at = (
        AlarmStatus.ACKNOWLEDGED.value,
        actor,
        now,
    )
    if note:
        inc.note = note
    for a in members(session, inc.id):
        if a.status == AlarmStatus.OPEN:
            alarms.acknowledge(session, a.id, actor, note, at=now)
    incident_changed(session, inc, IncidentChange.ACKNOWLEDGED, actor, {"note": note})
    return inc


def resolve(
    session: Session, incident_id: int, actor: str, disposition: str, note: str
) -> Incident:
    """open or acknowledged → resolved with a disposition, with every unresolved alarm of it."""
    inc = get_incident(session, incident_id)
    if inc.status == AlarmStatus.RESOLVED:
        raise ConflictError(f"incident {incident_id} is already resolved")
    now = datetime.now(UTC)
    inc.status, inc.resolved_by, inc.resolved_at = AlarmStatus.RESOLVED.value, actor, now
    inc.disposition = disposition
    if note:
        inc.note = note
    for a in members(session, inc.id):
        if a.status != AlarmStatus.RESOLVED:
            alarms.resolve(session, a.id, actor, disposition, note, at=now)
    details = {"disposition": disposition, "note": note}
    incident_changed(session, inc, IncidentChange.RESOLVED, actor, details)
    return inc


def undo_resolve(
    session: Session, incident_id: int, actor: str, window_s: float, note: str = ""
) -> Incident:
    """resolved → the status before, with the alarms this resolution resolved; by the
    resolver, within `window_s` seconds (server clock)."""
    inc = get_incident(session, incident_id)
    if inc.status != AlarmStatus.RESOLVED or inc.resolved_at is None:
        raise ConflictError(
            f"incident {incident_id} is {inc.status}; only a resolved incident can be put back"
        )
    if inc.resolved_by != actor:
        raise ForbiddenError(
            f"incident {incident_id} was resolved by someone else; only they can undo"
        )
    now = datetime.now(UTC)
    age = (now - inc.resolved_at).total_seconds()
    if age >= window_s:
        raise ConflictError(
            f"a resolution can be undone within {window_s:g} s; incident {incident_id} was "
            f"resolved {age:.0f} s ago"
        )
    back = AlarmStatus.ACKNOWLEDGED if inc.acknowledged_at is not None else AlarmStatus.OPEN
    at, disposition = inc.resolved_at, inc.disposition
    done = session.execute(
        update(Incident)
        .where(
            Incident.id == inc.id,
            Incident.status == AlarmStatus.RESOLVED.value,
            Incident.resolved_at == at,
        )
        .values(status=back.value, disposition=None, resolved_by=None, resolved_at=None)
        .execution_options(synchronize_session=False)
    )
    if done.rowcount != 1:  # type: ignore[attr-defined]
        raise ConflictError(f"incident {incident_id} is no longer resolved")
    session.refresh(inc)
    if note:
        inc.note = note
    for a in members(session, inc.id):
        if a.status == AlarmStatus.RESOLVED and a.resolved_at == at and a.resolved_by == actor:
            alarms.undo_resolve(session, a.id, actor, window_s, note, now=now)
    details = {"status": back.value, "disposition": disposition, "note": note}
    incident_changed(session, inc, IncidentChange.RESOLUTION_UNDONE, actor, details)
    return inc


def bulk(
    session: Session,
    ids: list[int],
    action: str,
    actor: str,
    disposition: str | None,
    note: str,
) -> tuple[list[Incident], list[dict[str, Any]]]:
    """Acknowledge or resolve several incidents; each stands alone (one that cannot be
    changed is reported and the others go ahead)."""
    done: list[Incident] = []
    errors: list[dict[str, Any]] = []
    for i in dict.fromkeys(ids):  # each once, in the order given
        try:
            with session.begin_nested():
                if action == "acknowledge":
                    done.append(acknowledge(session, i, actor, note))
                else:
                    done.append(resolve(session, i, actor, disposition or "", note))
        except ServiceError as e:
            errors.append({"id": i, "status": _status(e), "detail": e.message})
    return done, errors


def _status(e: ServiceError) -> int:
    """The HTTP status a failed item of a bulk action would have had on its own."""
    return 404 if isinstance(e, NotFoundError) else 403 if isinstance(e, ForbiddenError) else 409
