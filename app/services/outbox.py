"""Webhook messages: enqueued in the unit of work of the change that caused them."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import event, select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm, Incident
from app.db.models import Camera, Mine
from app.db.webhook_models import OutboxMessage, WebhookEndpoint
from app.rules.kinds import EventType

UPDATE_THROTTLE_S = 60.0
PUBLIC = {"url": "http://127.0.0.1:8000"}  # set by the app: where receivers follow links


def configure(public_url: str) -> None:
    """Where links in messages point."""
    PUBLIC["url"] = public_url


_WAKE_KEY = "pitwatch_outbox_wake"
_EPS_KEY = "pitwatch_outbox_endpoints"
# session.info key (set on the app's session factory): the channels besides webhooks that
# get every event, each a callable (session, event_type, body, mine_id) that adds messages
FANOUT_KEY = "pitwatch_fanout"
Fanout = Callable[[Session, str, dict[str, Any], int | None], None]


def _matches(ep: WebhookEndpoint, event_type: str, mine_id: int | None) -> bool:
    """Whether the endpoint wants this event."""
    if "*" not in ep.event_types and event_type not in ep.event_types:
        return False
    return not ep.mine_ids or (mine_id is not None and mine_id in ep.mine_ids)


def enqueue(
    session: Session,
    event_type: str,
    data: dict[str, Any],
    mine_id: int | None = None,
    only: WebhookEndpoint | None = None,
) -> list[OutboxMessage]:
    """One message per enabled endpoint that wants it (or to `only`, for a test)."""
    now = datetime.now(UTC)
    if only is not None:
        eps = [only]
    else:
        if _EPS_KEY not in session.info:
            session.info[_EPS_KEY] = list(
                session.scalars(select(WebhookEndpoint).where(WebhookEndpoint.enabled.is_(True)))
            )
        eps = [e for e in session.info[_EPS_KEY] if _matches(e, event_type, mine_id)]
    out = []
    for ep in eps:
        msg_id = f"msg_{uuid.uuid4().hex}"
        body = body_of(event_type, data, now)
        m = OutboxMessage(
            msg_id=msg_id,
            endpoint_id=ep.id,
            event_type=event_type,
            payload=body,
            status="pending",
            attempts=0,
            next_attempt_at=now,
        )
        session.add(m)
        out.append(m)
    if only is None:
        for fan in session.info.get(FANOUT_KEY, ()):
            fan(session, event_type, body_of(event_type, data, now), mine_id)
    if out:
        session.info[_WAKE_KEY] = True
    return out


def body_of(event_type: str, data: dict[str, Any], now: datetime) -> dict[str, Any]:
    """The message body every channel carries: type, timestamp, data."""
    return {"type": event_type, "timestamp": now.isoformat(), "data": data}


def channel_message(
    session: Session,
    channel: str,
    target: str,
    event_type: str,
    payload: dict[str, Any],
    order_key: str | None = None,
) -> OutboxMessage:
    """One message of a channel other than webhooks (mqtt: target is the topic; email: the
    user id), in the caller's unit of work; messages of one `order_key` leave in id order."""
    m = OutboxMessage(
        msg_id=f"msg_{uuid.uuid4().hex}",
        channel=channel,
        endpoint_id=None,
        target=target[:300],
        order_key=order_key,
        event_type=event_type[:40],
        payload=payload,
        status="pending",
        attempts=0,
        next_attempt_at=datetime.now(UTC),
    )
    session.add(m)
    session.info[_WAKE_KEY] = True
    return m


def payload_now(session: Session, a: Alarm) -> dict[str, Any]:
    """The webhook body of an alarm as it stands now."""
    return alarm_payload(session, a, PUBLIC["url"])


def alarm_payload(session: Session, a: Alarm, public_url: str) -> dict[str, Any]:
    """What a receiver needs to act on an alarm."""
    mine = session.get(Mine, a.mine_id) if a.mine_id else None
    cam = session.get(Camera, a.camera_id)
    base = public_url.rstrip("/")
    return {
        "alarm": {
            "id": a.id,
            "kind": a.kind,
            "status": a.status,
            "latitude": a.latitude,
            "longitude": a.longitude,
            "uncertainty": a.uncertainty,
            "max_distance_outside_m": a.max_distance_outside_m,
            "detection_count": a.detection_count,
            "opened_at": a.opened_at.isoformat(),
            "last_seen_at": a.last_seen_at.isoformat(),
            "ended_at": a.ended_at.isoformat() if a.ended_at else None,
            "disposition": a.disposition,
            "note": a.note,
            "track_id": a.track_id,
            "zone_id": a.zone_id,
            "incident_id": a.incident_id,
            "url": f"{base}/api/v1/alarms/{a.id}",
            "evidence_url": f"{base}/api/v1/alarms/{a.id}/evidence.jpg"
            if a.evidence_frame_id
            else None,
        },
        "mine": {"id": mine.id, "name": mine.name, "licence_no": mine.licence_no} if mine else None,
        "camera": {"id": cam.id, "name": cam.name} if cam else None,
    }


def alarm_event(
    session: Session,
    event_type: str,
    a: Alarm,
    force: bool = True,
    payload: dict[str, Any] | None = None,
) -> None:
    """Enqueue an alarm message (`payload`: as taken when the change happened, else now);
    alarm.updated at most once a minute per alarm unless forced."""
    now = datetime.now(UTC)
    recent = a.last_webhook_at and now - a.last_webhook_at < timedelta(seconds=UPDATE_THROTTLE_S)
    if event_type == EventType.ALARM_UPDATED and not force and recent:
        return
    a.last_webhook_at = now
    body = payload if payload is not None else alarm_payload(session, a, PUBLIC["url"])
    enqueue(session, event_type, body, a.mine_id)


def incident_message(
    session: Session,
    event_type: str,
    inc: Incident,
    data: dict[str, Any],
    details: dict[str, Any],
) -> None:
    """Enqueue an incident message: the incident as it stood, its mine and cameras, links."""
    mine = session.get(Mine, inc.mine_id) if inc.mine_id else None
    base = PUBLIC["url"].rstrip("/")
    cams = [session.get(Camera, c) for c in data.get("camera_ids", [])]
    body = {
        "incident": {**data, "url": f"{base}/api/v1/incidents/{inc.id}"},
        "mine": {"id": mine.id, "name": mine.name, "licence_no": mine.licence_no} if mine else None,
        "cameras": [{"id": c.id, "name": c.name} for c in cams if c is not None],
        "cause": {k: v for k, v in details.items() if k in ("alarm_id", "kind", "reason")},
    }
    enqueue(session, event_type, body, inc.mine_id)


def camera_offline(session: Session, now: datetime, offline_s: float) -> int:
    """camera.offline for cameras silent longer than `offline_s` (once per silence)."""
    cutoff = now - timedelta(seconds=offline_s)
    cams = list(
        session.scalars(
            select(Camera).where(
                Camera.last_activity_at.is_not(None),
                Camera.last_activity_at < cutoff,
                Camera.offline_notified_at.is_(None),
            )
        )
    )
    for c in cams:
        c.offline_notified_at = now
        last = c.last_activity_at.isoformat() if c.last_activity_at else None
        enqueue(
            session,
            EventType.CAMERA_OFFLINE.value,
            {"camera": {"id": c.id, "name": c.name, "last_activity_at": last}},
        )
    return len(cams)


def wake_after_commit(session: Session) -> None:
    """Have this process's worker look at the outbox right after the commit."""
    session.info[_WAKE_KEY] = True


WAKE = threading.Event()  # set when a commit of this process enqueued messages
_WAKERS: list[threading.Event] = []  # the channel workers' own (see wake_event)


def wake_event() -> threading.Event:
    """A wake-up of a channel worker of its own, set with WAKE after each enqueuing commit."""
    ev = threading.Event()
    _WAKERS.append(ev)
    return ev


def drop_wake_event(ev: threading.Event) -> None:
    """Forget a stopped worker's wake-up."""
    if ev in _WAKERS:
        _WAKERS.remove(ev)


@event.listens_for(Session, "after_commit")
def _wake(session: Session) -> None:
    """Wake this process's delivery worker after a commit that enqueued messages."""
    session.info.pop(_EPS_KEY, None)
    if session.info.pop(_WAKE_KEY, False):
        WAKE.set()
        for ev in list(_WAKERS):
            ev.set()


@event.listens_for(Session, "after_rollback")
def _forget(session: Session) -> None:
    """A rolled-back unit of work enqueued nothing."""
    session.info.pop(_WAKE_KEY, None)
    session.info.pop(_EPS_KEY, None)
