"""Users, API keys and the audit log (admin only)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from fastapi import APIRouter
from pydantic import Field

from app.api.deps import DB, Admin
from app.api.params import Id, Paging
from app.api.schemas import In, ListOf, Out
from app.services import auth as auth_service

router = APIRouter(tags=["administration"])


class UserIn(In):
    """A new user."""

    username: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")
    role: str = Field(pattern="^(viewer|supervisor|admin)$")
    password: str = Field(min_length=8, max_length=1024)


class UserPatch(In):
    """Changes to a user."""

    role: str | None = Field(default=None, pattern="^(viewer|supervisor|admin)$")
    password: str | None = Field(default=None, min_length=8, max_length=1024)
    is_active: bool | None = None


class UserOut(Out):
    """A user (never the password hash)."""

    id: int
    username: str
    role: str
    is_active: bool
    created_at: datetime


class ApiKeyIn(In):
    """A new API key."""

    name: str = Field(min_length=1, max_length=128)
    scopes: list[str] = Field(min_length=1, max_length=4)


class ApiKeyOut(Out):
    """An API key's description (never the key itself)."""

    id: int
    name: str
    prefix: str
    scopes: list[str]
    created_by: str
    created_at: datetime
    last_used_at: datetime | None
    revoked_at: datetime | None


class ApiKeyCreated(ApiKeyOut):
    """The new key: `key` is shown this once and cannot be recovered."""

    key: str


class AuditOut(Out):
    """One audit entry."""

    id: int
    at: datetime
    actor: str
    action: str
    target_type: str
    target_id: str | None
    details: dict[str, Any]


@router.post("/users", response_model=UserOut, status_code=201)
def create_user(body: UserIn, db: DB, who: Admin) -> Any:
    """Create a user."""
    user = auth_service.create_user(db, body.username, body.role, body.password, who.actor)
    db.commit()
    return user


@router.get("/users", response_model=ListOf[UserOut])
def list_users(db: DB, _: Admin, page: Paging) -> dict[str, Any]:
    """All users."""
    items, nxt = auth_service.list_users(db, page.cursor, page.limit)
    return {"items": items, "next_cursor": nxt}


@router.put("/users/{user_id}", response_model=UserOut)
def update_user(user_id: Id, body: UserPatch, db: DB, who: Admin) -> Any:
    """Change a user's role, password or active flag (their sessions end)."""
    user = auth_service.update_user(db, user_id, who.actor, **body.model_dump(exclude_unset=True))
    db.commit()
    return user


@router.post("/api-keys", response_model=ApiKeyCreated, status_code=201)
def create_api_key(body: ApiKeyIn, db: DB, who: Admin) -> dict[str, Any]:
    """Create a key; the response holds the key itself, once."""
    row, secret = auth_service.create_api_key(db, body.name, body.scopes, who.actor)
    db.commit()
    return {**ApiKeyOut.model_validate(row).model_dump(), "key": secret}


@router.get("/api-keys", response_model=ListOf[ApiKeyOut])
def list_api_keys(db: DB, _: Admin, page: Paging) -> dict[str, Any]:
    """All keys, revoked ones included."""
    items, nxt = auth_service.list_api_keys(db, page.cursor, page.limit)
    return {"items": items, "next_cursor": nxt}


@router.delete("/api-keys/{key_id}", response_model=ApiKeyOut)
def revoke_api_key(key_id: Id, db: DB, who: Admin) -> Any:
    """Revoke a key."""
    row = auth_service.revoke_api_key(db, key_id, who.actor)
    db.commit()
    return row


@router.get("/audit", response_model=ListOf[AuditOut])
def audit_log(db: DB, _: Admin, page: Paging) -> dict[str, Any]:
    """The audit log, newest first."""
    items, nxt = auth_service.list_audit(db, page.cursor, page.limit)
    return {"items": items, "next_cursor": nxt}
