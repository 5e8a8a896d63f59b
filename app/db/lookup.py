"""Row helpers shared by the services: one row or 404, one page of a table, an audited
delete."""

from __future__ import annotations

from typing import Any, TypeVar

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.pagination import paginate
from app.errors import NotFoundError

T = TypeVar("T")


def get_or_404(session: Session, model: type[T], id_: int | str, what: str) -> T:
    """The row of `model` with this primary key; NotFoundError 'no {what} {id_}' when none."""
    row = session.get(model, id_)
    if row is None:
        raise NotFoundError(f"no {what} {id_}")
    return row


def page_of(
    session: Session, model: type[T], cursor: str | None, limit: int
) -> tuple[list[T], str | None]:
    """One page of every row of `model`, in id order."""
    id_col: Any = model.id  # type: ignore[attr-defined]
    return paginate(session, select(model), id_col, cursor, limit)


def delete_audited(
    session: Session, row: Any, actor: str, action: str, target_type: str, details: dict[str, Any]
) -> None:
    """Delete a row and note it in the audit trail, in the caller's unit of work."""
    target_id = row.id
    session.delete(row)
    audit.record(session, actor, action, target_type, target_id, details)
