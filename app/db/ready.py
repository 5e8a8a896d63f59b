"""Is the database there? A short readiness probe, and waiting for it when a process starts."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from sqlalchemy import create_engine, make_url, text
from sqlalchemy.exc import DBAPIError, DisconnectionError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from sqlalchemy.pool import NullPool

RETRY_AFTER_S = 5  # what a client is told to wait during an outage
# what an unreachable, restarting or overloaded database raises: answered 503, not 500
OUTAGE_ERRORS: tuple[type[Exception], ...] = (
    OperationalError,
    InterfaceError,
    DisconnectionError,
    PoolTimeoutError,
)


class DatabaseUnreachableError(Exception):
    """The database did not answer within the wait."""


def describe(url: str) -> str:
    """HOST:PORT of a server database, or the file of a SQLite one (no credentials)."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        return u.database or ":memory:"
    return f"{u.host or 'localhost'}:{u.port or 5432}"


def first_line(exc: BaseException) -> str:
    """The first line of an error's own message (without SQLAlchemy's background link)."""
    inner = getattr(exc, "orig", None) or exc
    lines = str(inner).strip().splitlines()
    return lines[0][:300] if lines else type(inner).__name__


class DatabaseProbe:
    """SELECT 1 on its own short-lived connection, with a short connect and query timeout."""

    def __init__(self, url: str, timeout_s: float = 3.0) -> None:
        args: dict[str, Any] = {"timeout": timeout_s}  # SQLite: how long a lock may block
        if make_url(url).get_backend_name() == "postgresql":
            args = {
                "connect_timeout": max(2, round(timeout_s)),
                "options": f"-c statement_timeout={int(timeout_s * 1000)}",
            }
        self.where = describe(url)
        self._engine = create_engine(url, poolclass=NullPool, connect_args=args)

    def problem(self) -> str | None:
        """None when the database answers, else why it does not."""
        try:
            with self._engine.connect() as conn:
                conn.execute(text("SELECT 1"))
        except (DBAPIError, DisconnectionError) as exc:
            return first_line(exc)
        return None

    def dispose(self) -> None:
        """Release the engine."""
        self._engine.dispose()


def wait_for_database(url: str, timeout_s: float, say: Callable[[str], None]) -> None:
    """Return once the database answers; retry with a log line; DatabaseUnreachableError past it."""
    probe = DatabaseProbe(url)
    end, delay = time.monotonic() + timeout_s, 1.0
    try:
        while (why := probe.problem()) is not None:
            left = end - time.monotonic()
            if left <= 0:
                raise DatabaseUnreachableError(
                    f"database at {probe.where} not reachable after {timeout_s:.0f} s: {why}"
                )
            pause = min(delay, left)
            say(
                f"database at {probe.where} not reachable, retrying in {math.ceil(pause)}s "
                f"({left:.0f} s left): {why}"
            )
            time.sleep(pause)
            delay = min(delay * 2, 5.0)
    finally:
        probe.dispose()
