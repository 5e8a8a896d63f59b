"""Request dependencies: database unit of work, the caller, scope checks."""

from __future__ import annotations

import hmac
from collections.abc import Callable, Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from app.config import Settings
from app.errors import AuthError, ForbiddenError
from app.services.auth import Principal, principal_from_key, principal_from_session

SESSION_COOKIE = "pitwatch_session"
CSRF_COOKIE = "pitwatch_csrf"
CSRF_HEADER = "x-csrf-token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def get_settings(request: Request) -> Settings:
    """The settings the app was built with."""
    return request.app.state.settings  # type: ignore[no-any-return]


def get_db(request: Request) -> Iterator[Session]:
    """One session per request: the unit of work commits once when the handler succeeds.

    Write handlers commit explicitly before answering so that a failed commit is an error
    response; this final commit keeps bookkeeping such as an API key's last_used_at.
    """
    session: Session = request.app.state.session_factory()
    try:
        yield session
        session.commit()
    except Exception:
        session.rollback()
        raise
    finally:
        session.close()


DB = Annotated[Session, Depends(get_db)]


def client_ip(request: Request) -> str:
    """The peer address (X-Forwarded-For counts only from PITWATCH_TRUSTED_PROXIES)."""
    return request.client.host if request.client else "unknown"


def get_principal(request: Request, db: DB) -> Principal:
    """Authenticate by bearer key or session cookie; cookie writes need the CSRF header."""
    return authenticate(request, db)


def principal_now(request: Request, scope: str) -> Principal:
    """Authenticate in a unit of work of its own, closed before returning.

    For long-lived responses (event streams): the request-scoped session of `get_principal`
    would hold a pooled connection for the life of the response.
    """
    db: Session = request.app.state.session_factory()
    try:
        principal = check_scope(authenticate(request, db), scope)
        db.commit()
        return principal
    finally:
        db.close()


def check_scope(principal: Principal, scope: str) -> Principal:
    """The principal, if it holds `scope`; else a 403 that says what it has."""
    if not principal.has(scope):
        raise ForbiddenError(f"this needs the '{scope}' scope; you have {sorted(principal.scopes)}")
    return principal


def authenticate(request: Request, db: Session) -> Principal:
    """The caller of a request, looked up in `db`."""
    settings = get_settings(request)
    auth = request.headers.get("authorization")
    if auth:
        scheme, _, key = auth.partition(" ")
        if scheme.lower() != "bearer" or not key.strip():
            raise AuthError("Authorization must be 'Bearer <api key>'")
        return principal_from_key(db, key.strip(), settings.bootstrap_admin_key)
    token = request.cookies.get(SESSION_COOKIE)
    if not token:
        raise AuthError("not signed in: send a session cookie or 'Authorization: Bearer <key>'")
    principal = principal_from_session(db, token)
    if principal is None:
        raise AuthError("session expired or signed out")
    if request.method not in SAFE_METHODS:
        sent = request.headers.get(CSRF_HEADER, "")
        if not sent or not hmac.compare_digest(sent, principal.csrf_token or ""):
            raise ForbiddenError("missing or wrong X-CSRF-Token header for a cookie-signed write")
    return principal


def require(scope: str) -> Callable[..., Principal]:
    """A dependency that authenticates and demands one scope."""

    def check(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
        return check_scope(principal, scope)

    check.__name__ = f"require_{scope}"
    return check


def feed_reader(request: Request, db: DB) -> Principal:
    """A reader by header or cookie, or by a read-only key in `?key=` when
    PITWATCH_QUERY_KEYS is on (for GIS and feed clients that cannot send headers)."""
    key = request.query_params.get("key")
    if key is None or request.headers.get("authorization") or request.cookies.get(SESSION_COOKIE):
        return check_scope(authenticate(request, db), "read")
    if not get_settings(request).query_keys:
        raise AuthError("API keys in the query are off (PITWATCH_QUERY_KEYS); send a header")
    principal = principal_from_key(db, key.strip(), None)
    if principal.scopes != frozenset({"read"}):
        raise ForbiddenError("only a key whose sole scope is 'read' may be sent in the query")
    return principal


Reader = Annotated[Principal, Depends(require("read"))]
FeedReader = Annotated[Principal, Depends(feed_reader)]
Admin = Annotated[Principal, Depends(require("admin"))]
Operator = Annotated[Principal, Depends(require("operate"))]
Ingestor = Annotated[Principal, Depends(require("ingest"))]
