"""Idempotency-Key records: a retried request gets the first answer, never a second effect."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.detection_models import IdempotencyRecord
from app.errors import ConflictError
from app.services.auth import Principal


def body_hash(body: dict[str, Any]) -> str:
    """SHA-256 of a request body in canonical JSON."""
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()


def idempotency_scope(who: Principal) -> str:
    """Whose Idempotency-Keys these are: a key's or user's id (names repeat), or bootstrap."""
    if who.kind == "key" and who.key_id is not None:
        return f"key#{who.key_id}"
    if who.kind == "user" and who.user_id is not None:
        return f"user#{who.user_id}"
    return f"{who.kind}#"


def replay(session: Session, actor: str, key: str, sha: str) -> dict[str, Any] | None:
    """The stored response of an earlier request with this key; 409 if its body differed."""
    rec = session.scalar(
        select(IdempotencyRecord).where(
            IdempotencyRecord.actor == actor, IdempotencyRecord.key == key
        )
    )
    if rec is None:
        return None
    if rec.body_sha256 != sha:
        raise ConflictError("this Idempotency-Key was used with a different request body")
    return _current(rec.response)


def _current(response: dict[str, Any]) -> dict[str, Any]:
    """A stored answer in today's names (answers stored before `boundary_distance_m` carry
    only `distance_to_boundary_m`)."""
    for d in response.get("detections", []):
        if isinstance(d, dict) and "boundary_distance_m" not in d:
            d["boundary_distance_m"] = d.get("distance_to_boundary_m")
    return response


def remember(
    session: Session, actor: str, key: str, body: dict[str, Any], response: dict[str, Any]
) -> None:
    """Keep the answer to a request made with this key (in the request's transaction)."""
    session.add(
        IdempotencyRecord(
            actor=actor,
            key=key,
            body_sha256=body_hash(body),
            status_code=201,
            response=response,
        )
    )
