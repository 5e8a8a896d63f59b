"""Webhook endpoints, their delivery log, test messages and resends."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Response
from pydantic import Field

from app.api.deps import DB, Admin, get_settings
from app.api.params import DbId, Id, Paging
from app.api.schemas import In, ListOf, Out
from app.config import Settings
from app.rules.kinds import WebhookEventName
from app.services import outbox
from app.services import webhooks as wh

router = APIRouter(prefix="/webhooks", tags=["webhooks"])
TEST_EVENT = "webhook.test"
# what an endpoint subscribes to: webhook events, or "*" for all
EventType = Literal[WebhookEventName, "*"]
# what a message carries: a webhook event, or the test message
MessageEvent = Literal[WebhookEventName, "webhook.test"]
Url = Annotated[str, Field(min_length=8, max_length=2000)]
Cfg = Annotated[Settings, Depends(get_settings)]


class WebhookIn(In):
    """A receiver."""

    url: Url
    event_types: list[EventType] = Field(min_length=1, max_length=10)
    mine_ids: list[DbId] | None = Field(default=None, max_length=1000)
    enabled: bool = True
    description: str = Field(default="", max_length=2000)


class WebhookPatch(In):
    """Changes; fields left out stay."""

    url: Url | None = None
    event_types: list[EventType] | None = Field(default=None, min_length=1, max_length=10)
    mine_ids: list[DbId] | None = Field(default=None, max_length=1000)
    enabled: bool | None = None
    description: str | None = Field(default=None, max_length=2000)


class WebhookOut(Out):
    """An endpoint (never its secret)."""

    id: int
    url: str
    description: str
    event_types: list[EventType]
    mine_ids: list[int] | None
    enabled: bool
    disabled_reason: str | None
    previous_secret_until: datetime | None
    created_by: str
    created_at: datetime


class WebhookCreated(WebhookOut):
    """The new endpoint with its secret, shown this once."""

    secret: str


class RotateIn(In):
    """How long the old secret keeps signing."""

    grace_s: float = Field(default=86400.0, ge=0, le=30 * 86400)


class AttemptOut(Out):
    """One delivery attempt."""

    id: int
    message_id: int
    attempt: int
    at: datetime
    status_code: int | None
    duration_ms: float
    error: str | None
    worker: str


class MessageOut(Out):
    """One outbox message."""

    id: int
    msg_id: str
    event_type: MessageEvent
    status: str
    attempts: int
    next_attempt_at: datetime
    last_status_code: int | None
    last_error: str | None
    created_at: datetime
    delivered_at: datetime | None


class WebhookList(Out):
    """Every endpoint (not paged: there are few)."""

    items: list[WebhookOut]


def _created(ep: Any, secret: str) -> dict[str, Any]:
    """The endpoint with its secret."""
    return {**WebhookOut.model_validate(ep).model_dump(), "secret": secret}


@router.post("", response_model=WebhookCreated, status_code=201)
def create(body: WebhookIn, db: DB, who: Admin, cfg: Cfg) -> dict[str, Any]:
    """Register a receiver; the answer holds its signing secret, shown only now."""
    ep, secret = wh.create(db, body.model_dump(), who.actor, cfg.webhook_allow_private)
    db.commit()
    return _created(ep, secret)


@router.get("", response_model=WebhookList)
def list_webhooks(db: DB, _: Admin) -> dict[str, Any]:
    """Every receiver."""
    return {"items": wh.list_all(db)}


@router.get("/{webhook_id}", response_model=WebhookOut)
def get_webhook(webhook_id: Id, db: DB, _: Admin) -> Any:
    """One receiver."""
    return wh.get(db, webhook_id)


@router.put("/{webhook_id}", response_model=WebhookOut)
def update(webhook_id: Id, body: WebhookPatch, db: DB, who: Admin, cfg: Cfg) -> Any:
    """Change a receiver (enabling it again clears why it was disabled)."""
    ep = wh.update(
        db, webhook_id, body.model_dump(exclude_unset=True), who.actor, cfg.webhook_allow_private
    )
    db.commit()
    return ep


@router.delete("/{webhook_id}", status_code=204, response_class=Response)
def delete(webhook_id: Id, db: DB, who: Admin) -> Response:
    """Remove a receiver and its log."""
    wh.delete(db, webhook_id, who.actor)
    db.commit()
    return Response(status_code=204)


@router.post("/{webhook_id}/rotate-secret", response_model=WebhookCreated)
def rotate(webhook_id: Id, body: RotateIn, db: DB, who: Admin) -> dict[str, Any]:
    """A new secret, shown once; the old one also signs for `grace_s` seconds."""
    ep, secret = wh.rotate(db, webhook_id, body.grace_s, who.actor)
    db.commit()
    return _created(ep, secret)


@router.post("/{webhook_id}/test", response_model=MessageOut, status_code=202)
def test(webhook_id: Id, db: DB, _: Admin) -> Any:
    """Queue a `webhook.test` message to this receiver."""
    ep = wh.get(db, webhook_id)
    (m,) = outbox.enqueue(
        db, TEST_EVENT, {"webhook_id": ep.id, "message": "PitWatch test"}, only=ep
    )
    db.commit()
    return m


@router.get("/{webhook_id}/deliveries", response_model=ListOf[AttemptOut])
def deliveries(webhook_id: Id, db: DB, _: Admin, page: Paging) -> dict[str, Any]:
    """Every attempt, newest first."""
    rows, nxt = wh.attempts(db, webhook_id, page.cursor, page.limit)
    return {"items": rows, "next_cursor": nxt}


@router.get("/{webhook_id}/messages", response_model=ListOf[MessageOut])
def messages(webhook_id: Id, db: DB, _: Admin, page: Paging) -> dict[str, Any]:
    """The outbox of this receiver, newest first."""
    rows, nxt = wh.messages(db, webhook_id, page.cursor, page.limit)
    return {"items": rows, "next_cursor": nxt}


@router.post("/{webhook_id}/messages/{message_id}/resend", response_model=MessageOut)
def resend(webhook_id: Id, message_id: Id, db: DB, who: Admin) -> Any:
    """Send a dead, failed or delivered message again (same webhook-id), from now."""
    m = wh.resend(db, webhook_id, message_id, who.actor)
    db.commit()
    return m
