"""One function for "this alarm changed": the audit row, the live event and the outbox
message of every alarm transition, written in the caller's transaction.

| change            | audit action       | live event    | webhook                      |
|-------------------|--------------------|---------------|------------------------------|
| raised            | alarm.raise        | alarm.raised  | alarm.raised                 |
| updated           | (none)             | alarm.updated | alarm.updated, once a minute |
| ended             | alarm.episode_end  | alarm.updated | alarm.updated                |
| acknowledged      | alarm.acknowledge  | alarm.updated | alarm.acknowledged           |
| resolved          | alarm.resolve      | alarm.updated | alarm.resolved               |
| resolution undone | alarm.resolve_undo | alarm.updated | alarm.updated (status back)  |

and of every incident transition (app/rules/incidents.py):

| change            | audit action          | live event         | webhook               |
|-------------------|-----------------------|--------------------|-----------------------|
| raised            | incident.raise        | incident.raised    | incident.raised       |
| escalated         | incident.escalate     | incident.escalated | incident.escalated    |
| updated (joined)  | (none)                | incident.updated   | incident.updated      |
| ended             | incident.end          | incident.ended     | incident.ended        |
| acknowledged      | incident.acknowledge  | incident.updated   | incident.acknowledged |
| resolved          | incident.resolve      | incident.updated   | incident.resolved     |
| resolution undone | incident.resolve_undo | incident.updated   | incident.updated      |
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

from sqlalchemy.orm import Session

from app.db import audit
from app.db.alarm_models import Alarm, Incident
from app.rules.incidents import needs_action
from app.rules.kinds import EventType
from app.services import events, outbox

SYSTEM = "system"


@dataclass(frozen=True)
class _Effects:
    """What one kind of change writes."""

    action: str | None
    live: EventType
    webhook: EventType
    throttled: bool = False


class Change(Enum):
    """The transitions of an alarm's life."""

    RAISED = _Effects("alarm.raise", EventType.ALARM_RAISED, EventType.ALARM_RAISED)
    UPDATED = _Effects(None, EventType.ALARM_UPDATED, EventType.ALARM_UPDATED, throttled=True)
    ENDED = _Effects("alarm.episode_end", EventType.ALARM_UPDATED, EventType.ALARM_UPDATED)
    ACKNOWLEDGED = _Effects(
        "alarm.acknowledge", EventType.ALARM_UPDATED, EventType.ALARM_ACKNOWLEDGED
    )
    RESOLVED = _Effects("alarm.resolve", EventType.ALARM_UPDATED, EventType.ALARM_RESOLVED)
    # receivers that acted on alarm.resolved see the alarm back as open or acknowledged
    RESOLUTION_UNDONE = _Effects(
        "alarm.resolve_undo", EventType.ALARM_UPDATED, EventType.ALARM_UPDATED
    )


@dataclass(frozen=True)
class Snapshot:
    """An alarm as it stood when it changed: its live event and its webhook body."""

    event: dict[str, Any]
    payload: dict[str, Any]


def snapshot(session: Session, alarm: Alarm) -> Snapshot:
    """Take the alarm's announced forms now (for an announcement made later)."""
    return Snapshot(alarm_event(alarm), outbox.payload_now(session, alarm))


def alarm_changed(
    session: Session,
    alarm: Alarm,
    change: Change,
    actor: str = SYSTEM,
    details: dict[str, Any] | None = None,
    taken: Snapshot | None = None,
) -> None:
    """Record, publish and enqueue one change of an alarm (the caller commits); `taken`:
    the alarm as it stood at the change, when it is announced later."""
    fx: _Effects = change.value
    if fx.action is not None:
        audit.record(session, actor, fx.action, "alarm", alarm.id, details or {})
    events.publish(session, fx.live.value, taken.event if taken else alarm_event(alarm))
    payload = taken.payload if taken else None
    outbox.alarm_event(session, fx.webhook.value, alarm, not fx.throttled, payload)


def alarm_event(a: Alarm) -> dict[str, Any]:
    """The compact form of an alarm sent with live events."""
    return {
        "id": a.id,
        "kind": a.kind,
        "status": a.status,
        "mine_id": a.mine_id,
        "zone_id": a.zone_id,
        "camera_id": a.camera_id,
        "track_id": a.track_id,
        "site_track_id": a.site_track_id,
        "camera_ids": a.camera_ids,
        "latitude": a.latitude,
        "longitude": a.longitude,
        "detection_count": a.detection_count,
        "max_distance_outside_m": a.max_distance_outside_m,
        "opened_at": a.opened_at.isoformat(),
        "last_seen_at": a.last_seen_at.isoformat(),
        "ended_at": a.ended_at.isoformat() if a.ended_at else None,
        "disposition": a.disposition,
        "note": a.note,
        "incident_id": a.incident_id,
    }


class IncidentChange(Enum):
    """The transitions of an incident's life."""

    RAISED = _Effects("incident.raise", EventType.INCIDENT_RAISED, EventType.INCIDENT_RAISED)
    ESCALATED = _Effects(
        "incident.escalate", EventType.INCIDENT_ESCALATED, EventType.INCIDENT_ESCALATED
    )
    UPDATED = _Effects(None, EventType.INCIDENT_UPDATED, EventType.INCIDENT_UPDATED)
    ENDED = _Effects("incident.end", EventType.INCIDENT_ENDED, EventType.INCIDENT_ENDED)
    ACKNOWLEDGED = _Effects(
        "incident.acknowledge", EventType.INCIDENT_UPDATED, EventType.INCIDENT_ACKNOWLEDGED
    )
    RESOLVED = _Effects("incident.resolve", EventType.INCIDENT_UPDATED, EventType.INCIDENT_RESOLVED)
    RESOLUTION_UNDONE = _Effects(
        "incident.resolve_undo", EventType.INCIDENT_UPDATED, EventType.INCIDENT_UPDATED
    )


def incident_changed(
    session: Session,
    inc: Incident,
    change: IncidentChange,
    actor: str = SYSTEM,
    details: dict[str, Any] | None = None,
    taken: dict[str, Any] | None = None,
) -> None:
    """Record, publish and enqueue one change of an incident (the caller commits); `taken`:
    the incident's event form as it stood at the change, when it is announced later."""
    fx: _Effects = change.value
    if fx.action is not None:
        audit.record(session, actor, fx.action, "incident", inc.id, details or {})
    data = taken or incident_event(inc)
    events.publish(session, fx.live.value, data)
    outbox.incident_message(session, fx.webhook.value, inc, data, details or {})


def _iso(t: Any) -> str | None:
    return t.isoformat() if t is not None else None


def incident_event(inc: Incident) -> dict[str, Any]:
    """An incident as live events, webhooks and the API give it."""
    return {
        "id": inc.id,
        "status": inc.status,
        "level": inc.level,
        "needs_action": needs_action(inc.status, inc.level),
        "kind": inc.kind,
        "kinds": list(inc.kinds or []),
        "mine_id": inc.mine_id,
        "zone_id": inc.zone_id,
        "camera_ids": list(inc.camera_ids or []),
        "track_ids": list(inc.track_ids or []),
        "opened_at": inc.opened_at.isoformat(),
        "last_seen_at": inc.last_seen_at.isoformat(),
        "ended_at": _iso(inc.ended_at),
        "ongoing": inc.ended_at is None,
        "episode_count": inc.episode_count,
        "detection_count": inc.detection_count,
        "time_outside_s": round(inc.time_outside_s or 0.0, 3),
        "max_distance_outside_m": inc.max_distance_outside_m,
        "latitude": inc.latitude,
        "longitude": inc.longitude,
        "acknowledged_by": inc.acknowledged_by,
        "acknowledged_at": _iso(inc.acknowledged_at),
        "resolved_by": inc.resolved_by,
        "resolved_at": _iso(inc.resolved_at),
        "disposition": inc.disposition,
        "note": inc.note or "",
    }
