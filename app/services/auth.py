"""Users, password sign-in (limits in login_limits), sessions and scoped API keys."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass, field
from datetime import timedelta

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.base import utcnow
from app.db.lookup import get_or_404
from app.db.models import ApiKey, AuditEntry, LoginAttempt, User, UserSession
from app.db.pagination import paginate
from app.errors import AuthError, ConflictError, InvalidError

SCOPES = ("ingest", "read", "operate", "admin")
ROLE_SCOPES: dict[str, frozenset[str]] = {
    "viewer": frozenset({"read"}),
    "supervisor": frozenset({"read", "operate"}),
    "admin": frozenset({"read", "operate", "admin"}),
}
_HASHER = PasswordHasher()
_DUMMY_HASH = _HASHER.hash("pitwatch-timing-equaliser")
KEY_PREFIX = "pwk_"


@dataclass(frozen=True)
class Principal:
    """Who is calling and what they may do."""

    name: str
    kind: str  # "user", "key" or "bootstrap"
    scopes: frozenset[str]
    user_id: int | None = None
    key_id: int | None = None
    role: str | None = None
    csrf_token: str | None = field(default=None, repr=False)

    def has(self, scope: str) -> bool:
        """True when the principal holds `scope` (admin holds every scope)."""
        return scope in self.scopes or "admin" in self.scopes

    @property
    def actor(self) -> str:
        """The name written to the audit log."""
        return f"{self.kind}:{self.name}"

    @property
    def identity(self) -> str:
        """A unique id of the caller (names need not be unique): key:7, user:3, bootstrap."""
        if self.key_id is not None:
            return f"key:{self.key_id}"
        if self.user_id is not None:
            return f"user:{self.user_id}"
        return self.kind


def sha256_hex(text: str) -> str:
    """Hex SHA-256 of a high-entropy token (keys, session tokens)."""
    return hashlib.sha256(text.encode()).hexdigest()


def validate_password(password: str) -> None:
    """Refuse passwords too short to be worth having."""
    if len(password) < 8:
        raise InvalidError("password must have at least 8 characters", ["body", "password"])
    if len(password) > 1024:
        raise InvalidError("password is too long", ["body", "password"])


def create_user(session: Session, username: str, role: str, password: str, actor: str) -> User:
    """A new user with an argon2id password hash."""
    if role not in ROLE_SCOPES:
        raise InvalidError(f"role must be one of {sorted(ROLE_SCOPES)}", ["body", "role"])
    validate_password(password)
    if session.scalar(select(User.id).where(User.username == username)) is not None:
        raise ConflictError(f"user {username!r} exists")
    user = User(username=username, role=role, password_hash=_HASHER.hash(password))
    session.add(user)
    session.flush()
    audit.record(
        session, actor, "user.create", "user", user.id, {"username": username, "role": role}
    )
    return user


def update_user(
    session: Session,
    user_id: int,
    actor: str,
    role: str | None = None,
    password: str | None = None,
    is_active: bool | None = None,
) -> User:
    """Change a user's role, password or active flag; sessions end when access shrinks."""
    user = get_or_404(session, User, user_id, "user")
    changes: dict[str, object] = {}
    if role is not None:
        if role not in ROLE_SCOPES:
            raise InvalidError(f"role must be one of {sorted(ROLE_SCOPES)}", ["body", "role"])
        user.role = changes["role"] = role
    if password is not None:
        validate_password(password)
        user.password_hash = _HASHER.hash(password)
        changes["password_changed"] = True
    if is_active is not None:
        user.is_active = changes["is_active"] = is_active
    if changes:
        session.execute(delete(UserSession).where(UserSession.user_id == user.id))
    audit.record(session, actor, "user.update", "user", user.id, changes)
    return user


def authenticate(session: Session, username: str, password: str, ip: str) -> User | None:
    """The active user whose password matches, recording the attempt either way."""
    user = session.scalar(select(User).where(User.username == username))
    ok = False
    try:
        ok = _HASHER.verify(user.password_hash if user else _DUMMY_HASH, password)
    except (VerificationError, InvalidHashError):
        ok = False
    ok = ok and user is not None and user.is_active
    session.add(LoginAttempt(username=username[:64], client_ip=ip[:64], success=ok))
    if ok and user is not None and _HASHER.check_needs_rehash(user.password_hash):
        user.password_hash = _HASHER.hash(password)
    return user if ok else None


def start_session(session: Session, user: User, ttl_s: int) -> tuple[str, str]:
    """A new browser session: returns (session token, CSRF token); only hashes are kept."""
    token, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(24)
    session.execute(delete(UserSession).where(UserSession.expires_at < utcnow()))
    session.add(
        UserSession(
            token_hash=sha256_hex(token),
            csrf_token=csrf,
            user_id=user.id,
            expires_at=utcnow() + timedelta(seconds=ttl_s),
        )
    )
    return token, csrf


def end_session(session: Session, token: str) -> None:
    """Sign out: forget the session."""
    session.execute(delete(UserSession).where(UserSession.token_hash == sha256_hex(token)))


def principal_from_session(session: Session, token: str) -> Principal | None:
    """The principal of a live session cookie, or None."""
    row = session.scalar(select(UserSession).where(UserSession.token_hash == sha256_hex(token)))
    if row is None or row.expires_at < utcnow() or not row.user.is_active:
        return None
    u = row.user
    return Principal(
        u.username,
        "user",
        ROLE_SCOPES[u.role],
        user_id=u.id,
        role=u.role,
        csrf_token=row.csrf_token,
    )


def parse_scopes(text: str | list[str]) -> list[str]:
    """Scopes from 'a,b' or a list, checked against the known set."""
    items = [s.strip() for s in (text.split(",") if isinstance(text, str) else text) if s.strip()]
    bad = [s for s in items if s not in SCOPES]
    if bad or not items:
        raise InvalidError(
            f"scopes must be a non-empty subset of {list(SCOPES)}; bad: {bad}", ["body", "scopes"]
        )
    return sorted(set(items), key=SCOPES.index)


def create_api_key(
    session: Session, name: str, scopes: list[str], actor: str
) -> tuple[ApiKey, str]:
    """A new API key: returns the row and the key itself (shown once, stored hashed)."""
    secret = KEY_PREFIX + secrets.token_urlsafe(32)
    row = ApiKey(
        name=name,
        prefix=secret[:12],
        key_hash=sha256_hex(secret),
        scopes=parse_scopes(scopes),
        created_by=actor,
    )
    session.add(row)
    session.flush()
    audit.record(
        session, actor, "api_key.create", "api_key", row.id, {"name": name, "scopes": row.scopes}
    )
    return row, secret


def revoke_api_key(session: Session, key_id: int, actor: str) -> ApiKey:
    """Revoke a key; it stops working at once."""
    row = get_or_404(session, ApiKey, key_id, "API key")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        audit.record(session, actor, "api_key.revoke", "api_key", row.id, {"name": row.name})
    return row


def principal_from_key(session: Session, key: str, bootstrap_key: str | None) -> Principal:
    """The principal of a bearer key; AuthError when it is unknown or revoked."""
    if bootstrap_key and hmac.compare_digest(key.encode(), bootstrap_key.encode()):
        return Principal("bootstrap", "bootstrap", frozenset({"admin"}))
    row = session.scalar(select(ApiKey).where(ApiKey.key_hash == sha256_hex(key)))
    if row is None or row.revoked_at is not None:
        raise AuthError("invalid or revoked API key")
    now = utcnow()
    if row.last_used_at is None or now - row.last_used_at > timedelta(minutes=1):
        row.last_used_at = now
    return Principal(row.name, "key", frozenset(row.scopes), key_id=row.id)


def list_users(session: Session, cursor: str | None, limit: int) -> tuple[list[User], str | None]:
    """One page of users."""
    return paginate(session, select(User), User.id, cursor, limit)


def list_api_keys(
    session: Session, cursor: str | None, limit: int
) -> tuple[list[ApiKey], str | None]:
    """One page of API keys, revoked ones included."""
    return paginate(session, select(ApiKey), ApiKey.id, cursor, limit)


def list_audit(
    session: Session, cursor: str | None, limit: int
) -> tuple[list[AuditEntry], str | None]:
    """One page of the audit log, newest first."""
    return paginate(session, select(AuditEntry), AuditEntry.id, cursor, limit, descending=True)
