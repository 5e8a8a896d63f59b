"""Keyset pagination with opaque cursors."""

from __future__ import annotations

import base64
from typing import Any, TypeVar

from sqlalchemy import Select
from sqlalchemy.orm import InstrumentedAttribute, Session

from app.errors import InvalidError

T = TypeVar("T")


def encode_cursor(last_id: int) -> str:
    """An opaque cursor pointing after `last_id`."""
    return base64.urlsafe_b64encode(f"id:{last_id}".encode()).decode().rstrip("=")


def decode_cursor(cursor: str) -> int:
    """The id a cursor points after; InvalidError for a malformed one."""
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode()
        kind, value = raw.split(":", 1)
        if kind != "id":
            raise ValueError(kind)
        return int(value)
    except (ValueError, UnicodeDecodeError) as exc:
        raise InvalidError("malformed cursor", ["query", "cursor"]) from exc


def paginate(
    session: Session,
    stmt: Select[Any],
    id_col: InstrumentedAttribute[int],
    cursor: str | None,
    limit: int,
    descending: bool = False,
) -> tuple[list[Any], str | None]:
    """Run `stmt` one page at a time ordered by id; returns (items, next_cursor)."""
    if cursor:
        after = decode_cursor(cursor)
        stmt = stmt.where(id_col < after if descending else id_col > after)
    stmt = stmt.order_by(id_col.desc() if descending else id_col).limit(limit + 1)
    rows = list(session.scalars(stmt).unique())
    more = len(rows) > limit
    rows = rows[:limit]
    return rows, encode_cursor(rows[-1].id) if more and rows else None
