"""Webhook endpoints: create, change, rotate secrets, refuse URLs that reach inside."""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets
from datetime import UTC, datetime, timedelta
from typing import Any
from urllib.parse import urlsplit

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.lookup import delete_audited, get_or_404
from app.db.pagination import paginate
from app.db.webhook_models import DeliveryAttempt, OutboxMessage, WebhookEndpoint
from app.errors import ConflictError, InvalidError, NotFoundError
from app.services import netguard, outbox


def new_secret() -> str:
    """A Standard Webhooks secret: whsec_ + base64 of 24 random bytes."""
    return "whsec_" + base64.b64encode(secrets.token_bytes(24)).decode()


def blocked_address(host: str) -> str | None:
    """Why a host may not be called (an address it resolves to is not globally reachable,
    by the IANA special-purpose registries), else None."""
    try:
        addresses = netguard.resolve(host)
    except (OSError, UnicodeError):
        return f"{host} does not resolve"
    return netguard.why_refused(host, addresses)


def check_url(url: str, allow_private: bool, loc: list[str | int]) -> None:
    """http(s) with a host; not loopback, link-local or private unless allowed."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise InvalidError("url must be an http:// or https:// URL with a host", loc)
    if parts.username or parts.password:
        raise InvalidError("url must not carry credentials", loc)
    if not allow_private:
        why = blocked_address(parts.hostname)
        if why:
            raise InvalidError(f"{why}; set PITWATCH_WEBHOOK_ALLOW_PRIVATE=true to allow it", loc)


def create(
    session: Session, data: dict[str, Any], actor: str, allow_private: bool
) -> tuple[WebhookEndpoint, str]:
    """A new endpoint and its secret (returned this once)."""
    check_url(data["url"], allow_private, ["body", "url"])
    secret = new_secret()
    ep = WebhookEndpoint(
        url=data["url"],
        description=data.get("description") or "",
        event_types=sorted(set(data["event_types"])),
        mine_ids=sorted(set(data["mine_ids"])) if data.get("mine_ids") else None,
        enabled=data.get("enabled", True),
        secret=secret,
        created_by=actor,
    )
    session.add(ep)
    session.flush()
    audit.record(session, actor, "webhook.create", "webhook", ep.id, {"url": ep.url})
    return ep, secret


def get(session: Session, webhook_id: int) -> WebhookEndpoint:
    """One endpoint or 404."""
    return get_or_404(session, WebhookEndpoint, webhook_id, "webhook")


def list_all(session: Session) -> list[WebhookEndpoint]:
    """Every endpoint."""
    return list(session.scalars(select(WebhookEndpoint).order_by(WebhookEndpoint.id)))


def update(
    session: Session, webhook_id: int, data: dict[str, Any], actor: str, allow_private: bool
) -> WebhookEndpoint:
    """Change the fields sent; enabling again clears the reason it was disabled."""
    ep = get(session, webhook_id)
    if "url" in data:
        check_url(data["url"], allow_private, ["body", "url"])
        ep.url = data["url"]
    if "event_types" in data:
        ep.event_types = sorted(set(data["event_types"]))
    if "mine_ids" in data:
        ep.mine_ids = sorted(set(data["mine_ids"])) if data["mine_ids"] else None
    if "description" in data:
        ep.description = data["description"] or ""
    if "enabled" in data:
        ep.enabled = data["enabled"]
        if ep.enabled:
            ep.disabled_reason = None
    audit.record(session, actor, "webhook.update", "webhook", ep.id, {"fields": sorted(data)})
    return ep


def delete(session: Session, webhook_id: int, actor: str) -> None:
    """Remove an endpoint with its outbox and log."""
    ep = get(session, webhook_id)
    delete_audited(session, ep, actor, "webhook.delete", "webhook", {"url": ep.url})


def rotate(
    session: Session, webhook_id: int, grace_s: float, actor: str
) -> tuple[WebhookEndpoint, str]:
    """A new secret; the old one keeps signing beside it for `grace_s` seconds."""
    ep = get(session, webhook_id)
    secret = new_secret()
    ep.previous_secret, ep.secret = ep.secret, secret
    ep.previous_secret_until = datetime.now(UTC) + timedelta(seconds=grace_s)
    audit.record(session, actor, "webhook.rotate_secret", "webhook", ep.id, {"grace_s": grace_s})
    return ep, secret


def signing_secrets(ep: WebhookEndpoint, now: datetime) -> list[str]:
    """The secrets that sign a message now: the current one, and the previous one while
    its grace period lasts."""
    out = [ep.secret]
    if ep.previous_secret and ep.previous_secret_until and now < ep.previous_secret_until:
        out.append(ep.previous_secret)
    return out


def _newest_first(
    session: Session,
    model: type[DeliveryAttempt] | type[OutboxMessage],
    webhook_id: int,
    cursor: str | None,
    limit: int,
) -> tuple[list[Any], str | None]:
    """One page of an endpoint's rows of `model` (404 without the endpoint), newest first."""
    get(session, webhook_id)
    stmt = select(model).where(model.endpoint_id == webhook_id)
    return paginate(session, stmt, model.id, cursor, limit, descending=True)


def attempts(
    session: Session, webhook_id: int, cursor: str | None, limit: int
) -> tuple[list[DeliveryAttempt], str | None]:
    """Every delivery attempt of an endpoint, newest first."""
    return _newest_first(session, DeliveryAttempt, webhook_id, cursor, limit)


def messages(
    session: Session, webhook_id: int, cursor: str | None, limit: int
) -> tuple[list[OutboxMessage], str | None]:
    """The outbox of an endpoint, newest first."""
    return _newest_first(session, OutboxMessage, webhook_id, cursor, limit)


def resend(session: Session, webhook_id: int, message_id: int, actor: str) -> OutboxMessage:
    """Queue a dead, failed or delivered message again, from now, with its webhook-id."""
    m = session.get(OutboxMessage, message_id)
    if m is None or m.endpoint_id != webhook_id:
        raise NotFoundError(f"webhook {webhook_id} has no message {message_id}")
    if m.status == "pending":
        raise ConflictError("the message is still pending")
    m.status, m.attempts, m.next_attempt_at = "pending", 0, datetime.now(UTC)
    audit.record(session, actor, "webhook.resend", "webhook", webhook_id, {"message": m.msg_id})
    outbox.wake_after_commit(session)
    return m


def sign(secrets_: list[str], msg_id: str, ts: int, body: str) -> str:
    """The webhook-signature header: `v1,<base64 HMAC-SHA256>` per secret, space-separated."""
    out = []
    for s in secrets_:
        key = base64.b64decode(s.removeprefix("whsec_"))
        mac = hmac.new(key, f"{msg_id}.{ts}.{body}".encode(), hashlib.sha256).digest()
        out.append("v1," + base64.b64encode(mac).decode())
    return " ".join(out)
