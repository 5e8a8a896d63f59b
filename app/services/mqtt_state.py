"""What MQTT derives from the database rather than from the outbox: Home Assistant
discovery configs, each camera's violation / open-incident state, tracked machines'
positions, detections from the live-event log, and the clearing of resolved incidents.

All of it is idempotent state, recomputed and published when it changes (and all of it
again after each reconnect), so nothing is lost when the broker was away."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.alarm_models import Incident
from app.db.detection_models import SiteTrack, SiteTrackPoint
from app.db.event_models import LiveEvent
from app.db.models import Camera
from app.db.webhook_models import OutboxMessage
from app.rules.kinds import AlarmStatus, EventType, Level
from app.services import mqtt_topics as mt
from app.services.events import PER_ROW
from app.services.outbox import channel_message

# a 2-D normal's 95 % circle: sqrt(chi-square(2 dof, 0.95)) = sqrt(-2 ln 0.05) sigmas
R95 = math.sqrt(-2.0 * math.log(0.05))
CLEARED = "incident.cleared"


def last_body(session: Session, topic: str) -> str | None:
    """The body last enqueued for an MQTT topic (None: never)."""
    p = session.scalar(
        select(OutboxMessage.payload)
        .where(OutboxMessage.channel == "mqtt", OutboxMessage.target == topic)
        .order_by(OutboxMessage.id.desc())
        .limit(1)
    )
    return None if p is None else str(p.get("body", ""))


def before_of(session: Session, t: mt.Topics, event_type: str, body: dict[str, Any]) -> Any:
    """The incident as the previous message of it said (Frigate's `before`), or None."""
    if not event_type.startswith("incident."):
        return None
    inc = (body.get("data") or {}).get("incident") or {}
    if inc.get("id") is None:
        return None
    prev = last_body(session, t.incident(int(inc["id"])))
    return json.loads(prev) if prev else None


def camera_states(session: Session) -> dict[int, tuple[str, bool, int]]:
    """Per camera: its name, whether it has an unresolved violation incident, how many
    unresolved incidents it has."""
    out = {cid: [name, False, 0] for cid, name in session.execute(select(Camera.id, Camera.name))}
    rows = session.execute(
        select(Incident.camera_ids, Incident.level).where(
            Incident.status != AlarmStatus.RESOLVED.value
        )
    )
    for cams, level in rows:
        for cid in cams or []:
            if cid in out:
                out[cid][2] = int(out[cid][2]) + 1
                if level == Level.VIOLATION.value:
                    out[cid][1] = True
    return {k: (str(v[0]), bool(v[1]), int(v[2])) for k, v in out.items()}


def camera_messages(
    t: mt.Topics, states: dict[int, tuple[str, bool, int]], discovery: bool
) -> list[mt.Message]:
    """Discovery configs (when on) and the retained states of every camera."""
    out: list[mt.Message] = []
    for cid, (name, violation, count) in sorted(states.items()):
        if discovery:
            for topic, cfg in mt.camera_configs(t, cid, name).items():
                out.append(mt.Message(topic, mt.dumps(cfg), 1, True))
        out.append(mt.Message(t.camera(cid, "violation"), "ON" if violation else "OFF", 1, True))
        out.append(mt.Message(t.camera(cid, "open_incidents"), str(count), 1, True))
    return out


def machines(session: Session, now: datetime, active_s: float) -> list[dict[str, Any]]:
    """Machines seen within `active_s`: id, class, last position, its 95 % radius."""
    cutoff = now - timedelta(seconds=active_s)
    last = (
        select(func.max(SiteTrackPoint.id).label("pid"))
        .join(SiteTrack, SiteTrack.id == SiteTrackPoint.site_track_id)
        .where(SiteTrack.last_seen_at >= cutoff)
        .group_by(SiteTrackPoint.site_track_id)
        .subquery()
    )
    rows = session.execute(
        select(SiteTrack.id, SiteTrack.cls, SiteTrack.last_seen_at, SiteTrackPoint)
        .join(SiteTrackPoint, SiteTrackPoint.site_track_id == SiteTrack.id)
        .where(SiteTrackPoint.id.in_(select(last.c.pid)))
    )
    out = []
    for tid, cls, seen, p in rows:
        radius = p.sigma_m * R95 if p.sigma_m is not None else None
        out.append(
            mt.machine_attributes(tid, cls, p.latitude, p.longitude, radius, seen.isoformat())
        )
    return out


def gone_machines(session: Session, now: datetime, active_s: float, lookback_s: float) -> list[int]:
    """Machines that left in the `lookback_s` before the active window (to remove)."""
    end = now - timedelta(seconds=active_s)
    q = select(SiteTrack.id).where(
        SiteTrack.last_seen_at < end, SiteTrack.last_seen_at >= end - timedelta(seconds=lookback_s)
    )
    return list(session.scalars(q.order_by(SiteTrack.id.desc()).limit(500)))


def clear_resolved(session: Session, t: mt.Topics, start: datetime, end: datetime) -> int:
    """Enqueue the empty retained message of incidents resolved in [start, end) whose topic
    is not cleared yet (ordered after the incident's other messages); how many."""
    ids = session.scalars(
        select(Incident.id).where(
            Incident.status == AlarmStatus.RESOLVED.value,
            Incident.resolved_at >= start,
            Incident.resolved_at < end,
        )
    )
    n = 0
    for iid in list(ids):
        m = mt.clear_incident(t, iid)
        if last_body(session, m.topic) in (None, ""):
            continue  # never published, or already cleared
        channel_message(session, "mqtt", m.topic, CLEARED, m.payload(), m.order_key)
        n += 1
    return n


def newest_event_id(session: Session) -> int:
    """Where a detection relay starts: after the newest logged row."""
    return int(session.scalar(select(func.max(LiveEvent.id))) or 0)


def detections_since(
    session: Session, t: mt.Topics, row: int, limit: int = 200
) -> tuple[list[mt.Message], int]:
    """detection.located events of rows after `row` as QoS 0 messages; the last row read."""
    out: list[mt.Message] = []
    rows = session.execute(
        select(LiveEvent.id, LiveEvent.events)
        .where(LiveEvent.id > row)
        .order_by(LiveEvent.id)
        .limit(limit)
    )
    for rid, evs in rows:
        row = rid
        for e in evs if isinstance(evs, list) else json.loads(evs):
            if e.get("type") == EventType.DETECTION_LOCATED.value:
                d = e.get("data") or {}
                if d.get("camera_id") is not None:
                    body = {"type": "detection", "id": f"{rid * PER_ROW}", **d}
                    out.append(
                        mt.Message(
                            t.camera(int(d["camera_id"]), "detections"), mt.dumps(body), 0, False
                        )
                    )
    return out, row


def utcnow() -> datetime:
    """Now, aware."""
    return datetime.now(UTC)
