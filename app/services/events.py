"""Live events (alarm.raised, alarm.updated, detection.located, camera.frame) for SSE.

A service calls `publish(session, type, data)` inside its unit of work. Events leave only
when that transaction commits:

- PostgreSQL: `pg_notify` runs inside the transaction (NOTIFY is delivered on commit, and
  never for a rolled-back one); every API process LISTENs on the channel and hands what it
  hears to its own SSE subscribers, so an event raised in one process reaches the clients
  of all of them.
- SQLite (one process): the events go to this process's subscribers after the commit.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import threading
from typing import Any

import psycopg
from sqlalchemy import event, text
from sqlalchemy.orm import Session

CHANNEL = "pitwatch_events"
_KEY = "pitwatch_events"
log = logging.getLogger("pitwatch.events")


class Broker:
    """This process's SSE subscribers; thread-safe fan-out onto their event loops."""

    def __init__(self) -> None:
        self._subs: set[tuple[asyncio.AbstractEventLoop, asyncio.Queue[dict[str, Any]]]] = set()
        self._lock = threading.Lock()
        self._ids = itertools.count(1)

    def subscribe(self) -> asyncio.Queue[dict[str, Any]]:
        """A queue of this process's events for the calling event loop."""
        q: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=1000)
        with self._lock:
            self._subs.add((asyncio.get_running_loop(), q))
        return q

    def unsubscribe(self, q: asyncio.Queue[dict[str, Any]]) -> None:
        """Stop delivering to a queue."""
        with self._lock:
            self._subs = {s for s in self._subs if s[1] is not q}

    def deliver(self, ev: dict[str, Any]) -> None:
        """Hand an event to every subscriber (a full queue loses its oldest event)."""
        ev = {**ev, "seq": next(self._ids)}
        with self._lock:
            subs = list(self._subs)
        for loop, q in subs:
            with contextlib.suppress(RuntimeError):  # loop closed
                loop.call_soon_threadsafe(_put, q, ev)

    @property
    def subscribers(self) -> int:
        """How many streams are open."""
        return len(self._subs)


def _put(q: asyncio.Queue[dict[str, Any]], ev: dict[str, Any]) -> None:
    """Enqueue, dropping the oldest event when the client is too slow."""
    if q.full():
        q.get_nowait()
    q.put_nowait(ev)


broker = Broker()


def publish(session: Session, type_: str, data: dict[str, Any]) -> None:
    """Queue an event on the unit of work; it is sent when the transaction commits."""
    session.info.setdefault(_KEY, []).append({"type": type_, "data": data})


@event.listens_for(Session, "before_commit")
def _notify(session: Session) -> None:
    """PostgreSQL: NOTIFY inside the transaction."""
    evs = session.info.get(_KEY)
    if not evs or session.get_bind().dialect.name != "postgresql":
        return
    session.execute(
        text("SELECT pg_notify(:c, p) FROM unnest(CAST(:ps AS text[])) AS p"),
        {"c": CHANNEL, "ps": [json.dumps(ev) for ev in evs]},
    )
    session.info[_KEY] = []


@event.listens_for(Session, "after_commit")
def _local(session: Session) -> None:
    """SQLite: deliver to this process after the commit."""
    evs = session.info.pop(_KEY, None)
    for ev in evs or []:
        broker.deliver(ev)


@event.listens_for(Session, "after_rollback")
def _drop(session: Session) -> None:
    """A rolled-back unit of work sends nothing."""
    session.info.pop(_KEY, None)


class PgListener:
    """A thread that LISTENs on PostgreSQL and feeds the broker (reconnects on error)."""

    def __init__(self, dsn: str) -> None:
        self.dsn = dsn
        self._stop = threading.Event()
        self.ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pitwatch-listen", daemon=True)

    def start(self) -> None:
        """Begin listening."""
        self._thread.start()

    def stop(self) -> None:
        """Stop and wait for the thread."""
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                with psycopg.connect(self.dsn, autocommit=True) as conn:
                    conn.execute(f"LISTEN {CHANNEL}")
                    self.ready.set()
                    while not self._stop.is_set():
                        for n in conn.notifies(timeout=0.5, stop_after=100):
                            broker.deliver(json.loads(n.payload))
            except Exception:  # keep listening through outages
                log.exception("event listener lost its connection; reconnecting")
                self._stop.wait(1.0)


def pg_dsn(sqlalchemy_url: str) -> str:
    """A libpq DSN from a SQLAlchemy PostgreSQL URL."""
    return sqlalchemy_url.replace("postgresql+psycopg://", "postgresql://", 1)
