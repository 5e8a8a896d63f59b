"""Run a unit of work again when the database refused it for a reason that may not recur."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

T = TypeVar("T")

DEADLOCK = "40P01"  # PostgreSQL deadlock_detected
SERIALIZATION = "40001"  # PostgreSQL serialization_failure


def retryable(exc: Exception) -> bool:
    """Unique clashes, deadlocks, serialization failures and a locked SQLite file are
    worth another try (a concurrent unit of work got there first)."""
    if isinstance(exc, IntegrityError):
        return True
    code = getattr(getattr(exc, "orig", None), "sqlstate", None)
    return code in (DEADLOCK, SERIALIZATION) or "database is locked" in str(exc)


def with_retries(session: Session, work: Callable[[], T], attempts: int = 4) -> T:
    """`work()` then commit; when either fails retryably, roll back and start again (the
    new try sees nothing of the failed one), at most `attempts` times in all."""
    if attempts < 1:
        raise ValueError("attempts must be at least 1")
    for attempt in range(attempts):
        try:
            out = work()
            session.commit()
            return out
        except (IntegrityError, OperationalError) as exc:
            session.rollback()
            if attempt == attempts - 1 or not retryable(exc):
                raise
    raise AssertionError("unreachable")
