"""The unit-of-work retry of app/services/retry.py: which database errors it retries."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from sqlalchemy.exc import IntegrityError, OperationalError

from app.services.retry import retryable, with_retries


class FakeSession:
    """Counts commits and rollbacks; a commit may fail with a queued error."""

    def __init__(self, commit_errors: list[Exception] | None = None) -> None:
        self.commits = 0
        self.rollbacks = 0
        self.commit_errors = list(commit_errors or [])

    def commit(self) -> None:
        """Fail with the next queued error, else count a commit."""
        if self.commit_errors:
            raise self.commit_errors.pop(0)
        self.commits += 1

    def rollback(self) -> None:
        """Count a rollback."""
        self.rollbacks += 1


class PgError(Exception):
    """A driver error with a PostgreSQL SQLSTATE."""

    def __init__(self, sqlstate: str) -> None:
        super().__init__(f"sqlstate {sqlstate}")
        self.sqlstate = sqlstate


def _op(orig: Exception) -> OperationalError:
    """An OperationalError wrapping a driver error."""
    return OperationalError("INSERT ...", {}, orig)


def _failing(errors: list[Exception], result: Any = "done") -> tuple[Callable[[], Any], list[int]]:
    """Work that raises the queued errors first, then returns `result`; and its call count."""
    calls = [0]

    def work() -> Any:
        calls[0] += 1
        if errors:
            raise errors.pop(0)
        return result

    return work, calls


@pytest.mark.parametrize(
    "exc",
    [
        IntegrityError("INSERT ...", {}, Exception("duplicate key")),
        _op(PgError("40P01")),  # deadlock
        _op(PgError("40001")),  # serialization failure
        _op(Exception("database is locked")),  # SQLite
    ],
)
def test_clashes_and_lock_cycles_are_retried(exc: Exception) -> None:
    """The work runs again after a rollback and its result is committed once."""
    assert retryable(exc)
    session = FakeSession()
    work, calls = _failing([exc, exc])
    assert with_retries(session, work) == "done"  # type: ignore[arg-type]
    assert calls[0] == 3 and session.rollbacks == 2 and session.commits == 1


def test_a_failed_commit_is_retried_too() -> None:
    """A unique clash found at commit time starts the unit of work again."""
    session = FakeSession([IntegrityError("COMMIT", {}, Exception("duplicate key"))])
    work, calls = _failing([])
    assert with_retries(session, work) == "done"  # type: ignore[arg-type]
    assert calls[0] == 2 and session.rollbacks == 1 and session.commits == 1


def test_other_database_errors_are_raised_at_once() -> None:
    """A lost connection is not retried here (it is a 503 for the client)."""
    gone = _op(PgError("08006"))
    assert not retryable(gone)
    session = FakeSession()
    work, calls = _failing([gone])
    with pytest.raises(OperationalError):
        with_retries(session, work)  # type: ignore[arg-type]
    assert calls[0] == 1 and session.rollbacks == 1 and session.commits == 0


def test_the_last_attempt_raises() -> None:
    """After `attempts` tries the clash reaches the caller."""
    clash = IntegrityError("INSERT ...", {}, Exception("duplicate key"))
    session = FakeSession()
    work, calls = _failing([clash] * 5)
    with pytest.raises(IntegrityError):
        with_retries(session, work, attempts=3)  # type: ignore[arg-type]
    assert calls[0] == 3 and session.rollbacks == 3 and session.commits == 0
    with pytest.raises(ValueError, match="at least 1"):
        with_retries(session, work, attempts=0)  # type: ignore[arg-type]
