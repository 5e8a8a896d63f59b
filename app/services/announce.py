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
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

from sqlalchemy.orm import Session

from app.db import audit
from app.db.alarm_models import Alarm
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
        "latitude": a.latitude,
        "longitude": a.longitude,
        "detection_count": a.detection_count,
        "max_distance_outside_m": a.max_distance_outside_m,
        "opened_at": a.opened_at.isoformat(),
        "last_seen_at": a.last_seen_at.isoformat(),
        "ended_at": a.ended_at.isoformat() if a.ended_at else None,
        "disposition": a.disposition,
        "note": a.note,
    }
