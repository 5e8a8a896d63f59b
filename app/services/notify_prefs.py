"""Users' e-mail notification settings: address, mode (off, immediate, digest), digest period,
and the unsubscribe token that is the capability in each mail's unsubscribe link."""

from __future__ import annotations

import hmac
import re
import secrets
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.lookup import get_or_404
from app.db.models import User
from app.errors import InvalidError

MODES = ("off", "immediate", "digest")
DIGEST_MIN, DIGEST_MAX = 5, 1440
# one address with no room for header injection, control characters or a display name
_EMAIL = re.compile(
    r"^[^\s\x00-\x1f\x7f@<>()\[\]\\,;:\"]{1,64}@[^\s\x00-\x1f\x7f@<>()\[\]\\,;:\"]{1,252}$"
)
_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")


def valid_email(addr: str) -> str:
    """The address, checked (an ASCII local part, an '@', a domain of dotted labels), an
    international domain stored in punycode (xn--...) so that any server takes it."""
    addr = addr.strip()
    if not _EMAIL.match(addr):
        raise InvalidError("not an e-mail address (name@example.org)", ["body", "email"])
    local, domain = addr.rsplit("@", 1)
    if not local.isascii():  # needs SMTPUTF8, which most relays do not offer
        raise InvalidError(
            "the part before '@' must be ASCII (letters a-z, digits, . _ + -)", ["body", "email"]
        )
    try:
        ascii_domain = domain.encode("idna").decode("ascii")
    except UnicodeError as exc:
        raise InvalidError("the address's domain is not valid", ["body", "email"]) from exc
    labels = ascii_domain.split(".")
    if len(labels) < 2 or not all(_LABEL.match(x) for x in labels):
        raise InvalidError("the address's domain is not valid", ["body", "email"])
    return f"{local}@{ascii_domain}"


def prefs_of(user: User) -> dict[str, Any]:
    """A user's notification settings as the API shows them (never the token)."""
    return {
        "user_id": user.id,
        "username": user.username,
        "email": user.email,
        "notify_mode": user.notify_mode,
        "digest_minutes": user.digest_minutes,
        "digest_sent_at": user.digest_sent_at,
    }


def get_prefs(session: Session, user_id: int) -> dict[str, Any]:
    """The settings of one user (404 if none)."""
    return prefs_of(get_or_404(session, User, user_id, "user"))


def update_prefs(
    session: Session, user_id: int, actor: str, changes: dict[str, Any]
) -> dict[str, Any]:
    """Change a user's settings (only the keys given; `email` None clears the address, and
    mail with it); a new address gets a new unsubscribe token; the caller commits."""
    user = get_or_404(session, User, user_id, "user")
    now = datetime.now(UTC)
    if "email" in changes:
        addr = valid_email(changes["email"]) if changes["email"] else None
        if addr != user.email:
            user.email = addr
            user.unsubscribe_token = secrets.token_urlsafe(32) if addr else None
    mode = changes.get("notify_mode")
    if mode is not None:
        if mode not in MODES:
            raise InvalidError(f"notify_mode must be one of {list(MODES)}", ["body", "notify_mode"])
        if mode == "digest" and user.notify_mode != "digest":
            user.digest_sent_at = now  # the first digest covers what happens from now on
        if mode != "off" and user.notify_mode == "off" and user.email:
            user.unsubscribe_token = secrets.token_urlsafe(32)  # old links stop working
        user.notify_mode = mode
    minutes = changes.get("digest_minutes")
    if minutes is not None:
        if not DIGEST_MIN <= int(minutes) <= DIGEST_MAX:
            raise InvalidError(
                f"digest_minutes must be {DIGEST_MIN}..{DIGEST_MAX}", ["body", "digest_minutes"]
            )
        user.digest_minutes = int(minutes)
    if user.email is None:
        if user.notify_mode != "off" and mode is not None:
            raise InvalidError("mail needs an address: set email", ["body", "email"])
        user.notify_mode = "off"
    if user.email and not user.unsubscribe_token:
        user.unsubscribe_token = secrets.token_urlsafe(32)
    audit.record(
        session,
        actor,
        "user.notifications",
        "user",
        user.id,
        {k: v for k, v in changes.items() if k != "email"} | {"email_set": bool(user.email)},
    )
    return prefs_of(user)


def user_of_token(session: Session, token: str) -> User | None:
    """The user whose unsubscribe token this is (None: no such token); looked up by the
    unique column, confirmed with a constant-time comparison."""
    if not token or len(token) > 64:
        return None
    user = session.scalar(select(User).where(User.unsubscribe_token == token))
    if user is None or not hmac.compare_digest(user.unsubscribe_token or "", token):
        return None
    return user


def unsubscribe(session: Session, token: str) -> User | None:
    """Turn off the mail of the user whose unsubscribe token this is (None: no such token)."""
    user = user_of_token(session, token)
    if user is not None and user.notify_mode != "off":
        user.notify_mode = "off"
        audit.record(session, "unsubscribe", "user.unsubscribe", "user", user.id, {})
    return user
