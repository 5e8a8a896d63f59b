"""Live events (alarm.raised, alarm.updated, detection.located, camera.frame) for SSE.

A service calls `publish(session, type, data)` inside its unit of work. When that
transaction commits, its events are written to the `live_events` log in the same
transaction, as one row (event k of row r has the SSE id r * 1000 + k), and leave only
after the commit:

- PostgreSQL: one statement takes a transaction-level advisory lock (so rows are committed
  in id order, which makes `Last-Event-ID` resumption exact), inserts the row and NOTIFYs
  it (the events themselves when they fit in a notification, else the row id); every API
  process LISTENs on the channel and hands what it hears to its own SSE subscribers.
- SQLite (one process): the row is inserted and the events go to this process's
  subscribers after the commit.

The log keeps `window_s` seconds of events so that a stream that reconnects, or a slow
stream that fell behind its loop's feed, catches up from the database. Streams hold no
database connection while they wait.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

import psycopg
from sqlalchemy import delete, event, func, select, text
from sqlalchemy.orm import Session

from app.db.base import utcnow
from app.db.event_models import LiveEvent

CHANNEL = "pitwatch_events"
_KEY = "pitwatch_events"
_SENT = "pitwatch_events_sent"
_LOCK = 7_301_114  # advisory lock that orders event commits on PostgreSQL
NOTIFY_MAX = 7900  # pg_notify payloads must stay under 8000 bytes; bigger ones go by id
QUEUE_MAX = 2000
log = logging.getLogger("pitwatch.events")


@dataclass
class Config:
    """How long the log keeps events and how often it is pruned."""

    window_s: float = 900.0
    prune_every_s: float = 30.0
    last_prune: float = 0.0


config = Config()


def configure(window_s: float) -> None:
    """Set the replay window (seconds of events kept in the database)."""
    config.window_s = window_s


@dataclass(frozen=True)
class Event:
    """A committed event, encoded once for every stream."""

    id: int
    type: str
    frame: bytes


def encode(id_: int, type_: str, data: Any) -> Event:
    """The SSE frame of one event."""
    return Event(id_, type_, _frame(id_, type_, json.dumps(data, separators=(",", ":"))))


def _frame(id_: int, type_: str, body: str) -> bytes:
    """The SSE bytes of an event whose data is already JSON."""
    return f"id: {id_}\nevent: {type_}\ndata: {body}\n\n".encode()


class Feed:
    """The recent events of one event loop, shared by all its streams (each reads from its
    own cursor), so handing out an event costs the same for 1 stream or 500."""

    def __init__(self, size: int = QUEUE_MAX) -> None:
        self.items: list[Event] = []
        self.start = 0  # the absolute index of items[0]
        self.size = size

    @property
    def end(self) -> int:
        """The absolute index after the newest event."""
        return self.start + len(self.items)

    def append(self, evs: list[Event]) -> None:
        """Add events, forgetting the oldest beyond twice the size."""
        self.items.extend(evs)
        if len(self.items) > 2 * self.size:
            drop = len(self.items) - self.size
            del self.items[:drop]
            self.start += drop


@dataclass(eq=False)
class Subscription:
    """One open stream: its owner, its place in the loop's feed, its wake-up."""

    loop: asyncio.AbstractEventLoop
    owner: str
    feed: Feed
    cursor: int = 0
    overflowed: bool = False
    wake: asyncio.Event = field(default_factory=asyncio.Event)

    def take(self) -> list[Event]:
        """The events since the last take (marks `overflowed` when some were forgotten)."""
        if self.cursor < self.feed.start:
            self.overflowed = True
            self.cursor = self.feed.start
        out = self.feed.items[self.cursor - self.feed.start :]
        self.cursor = self.feed.end
        return out


class StreamLimitError(Exception):
    """Too many streams open (per process or per principal)."""

    def __init__(self, detail: str, status: int) -> None:
        super().__init__(detail)
        self.detail, self.status = detail, status


class Broker:
    """This process's SSE subscribers; thread-safe fan-out onto their event loops."""

    def __init__(self) -> None:
        self._subs: set[Subscription] = set()
        self._feeds: dict[asyncio.AbstractEventLoop, Feed] = {}
        self._lock = threading.Lock()

    def subscribe(self, owner: str, max_total: int, max_per_owner: int) -> Subscription:
        """A subscription for the calling event loop, within the stream caps."""
        loop = asyncio.get_running_loop()
        with self._lock:
            if len(self._subs) >= max_total:
                raise StreamLimitError(f"this server has {max_total} event streams open", 503)
            mine = sum(1 for s in self._subs if s.owner == owner)
            if mine >= max_per_owner:
                raise StreamLimitError(
                    f"you have {mine} event streams open, the most allowed per user or key;"
                    " close a tab or another client",
                    429,
                )
            feed = self._feeds.setdefault(loop, Feed())
            sub = Subscription(loop, owner, feed, feed.end)
            self._subs.add(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        """Stop delivering to a subscription."""
        with self._lock:
            self._subs.discard(sub)
            if not any(s.loop is sub.loop for s in self._subs):
                self._feeds.pop(sub.loop, None)

    def deliver(self, evs: list[Event]) -> None:
        """Hand committed events to every subscriber."""
        if not evs:
            return
        with self._lock:
            feeds = list(self._feeds.items())
        for loop, feed in feeds:  # one wake-up per event loop
            with contextlib.suppress(RuntimeError):  # loop closed
                loop.call_soon_threadsafe(_fan_out, feed, evs)

    def readers(self, feed: Feed) -> list[Subscription]:
        """The subscriptions that read a feed."""
        with self._lock:
            return [s for s in self._subs if s.feed is feed]

    def all_lost(self) -> None:
        """Every stream may have missed events (the listener reconnected): catch up."""
        by_loop: dict[asyncio.AbstractEventLoop, list[Subscription]] = {}
        with self._lock:
            for sub in self._subs:
                by_loop.setdefault(sub.loop, []).append(sub)
        for loop, subs in by_loop.items():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(_lost, subs)

    @property
    def subscribers(self) -> int:
        """How many streams are open."""
        return len(self._subs)


def _fan_out(feed: Feed, evs: list[Event]) -> None:
    """On the streams' loop: add to the feed once, wake every stream that reads it (also
    those that subscribed since `deliver` ran)."""
    feed.append(evs)
    for sub in broker.readers(feed):
        sub.wake.set()


def _lost(subs: list[Subscription]) -> None:
    """On the streams' loop: these streams may have missed events; catch up from the log."""
    for sub in subs:
        sub.overflowed = True
        sub.wake.set()


broker = Broker()


def publish(session: Session, type_: str, data: dict[str, Any]) -> None:
    """Queue an event on the unit of work; it is logged and sent when it commits."""
    session.info.setdefault(_KEY, []).append({"type": type_, "data": data})


PER_ROW = 1000  # an event's id is row id * PER_ROW + its place in the transaction

_PG_LOG = text(
    """
    WITH l AS (SELECT pg_advisory_xact_lock(:lock)),
    ins AS (
        INSERT INTO live_events (events, created_at)
        SELECT CAST(:evs AS json), :now FROM l
        RETURNING id
    )
    SELECT pg_notify(:c, CASE WHEN :small
                              THEN '{"id":' || id || ',"events":' || CAST(:evs AS text) || '}'
                              ELSE '{"id":' || id || '}' END)
    FROM ins
    """
)


@event.listens_for(Session, "before_commit")
def _log(session: Session) -> None:
    """Write the unit of work's events to the log as one row (and NOTIFY it on PostgreSQL)."""
    evs = session.info.pop(_KEY, None)
    if not evs:
        return
    session.flush()  # the unit of work's own writes first: the lock below is held to commit
    now = utcnow()
    pg = session.get_bind().dialect.name == "postgresql"
    for k in range(0, len(evs), PER_ROW - 1):
        chunk = json.dumps(evs[k : k + PER_ROW - 1], separators=(",", ":"))
        if pg:
            session.execute(
                _PG_LOG,
                {
                    "lock": _LOCK,
                    "now": now,
                    "evs": chunk,
                    "c": CHANNEL,
                    "small": len(chunk.encode()) < NOTIFY_MAX - 40,
                },
            )
        else:
            row = _sqlite_log(session, chunk, now)
            session.info.setdefault(_SENT, []).extend(expand(row, json.loads(chunk)))
    _prune(session, now)


def _sqlite_log(session: Session, chunk: str, now: datetime) -> int:
    """Insert one row of events; its id."""
    conn = session.connection()
    col = LiveEvent.__table__.c.created_at
    at = col.type.dialect_impl(conn.dialect).bind_processor(conn.dialect)
    stamp = at(now) if at else now  # the column type's own conversion
    cur = conn.exec_driver_sql(
        "INSERT INTO live_events (events, created_at) VALUES (?, ?)", (chunk, stamp)
    )
    return int(cur.lastrowid)


def expand(row: int, evs: list[dict[str, Any]]) -> list[Event]:
    """The events of one log row, numbered."""
    return [encode(row * PER_ROW + k, e["type"], e["data"]) for k, e in enumerate(evs)]


def _prune(session: Session, now: datetime) -> None:
    """Now and then, drop events older than the window."""
    mono = time.monotonic()
    if mono - config.last_prune < config.prune_every_s:
        return
    config.last_prune = mono
    cutoff = now - timedelta(seconds=config.window_s)
    session.execute(delete(LiveEvent).where(LiveEvent.created_at < cutoff))


@event.listens_for(Session, "after_commit")
def _local(session: Session) -> None:
    """SQLite: deliver to this process after the commit."""
    broker.deliver(session.info.pop(_SENT, None) or [])


@event.listens_for(Session, "after_rollback")
def _drop(session: Session) -> None:
    """A rolled-back unit of work sends nothing."""
    session.info.pop(_KEY, None)
    session.info.pop(_SENT, None)


def since(session: Session, last_id: int, limit: int) -> tuple[list[Event], bool, bool]:
    """Logged events after `last_id` within the window: about `limit` events (whole
    rows), whether some were pruned, and whether more remain."""
    cutoff = utcnow() - timedelta(seconds=config.window_s)
    row = last_id // PER_ROW
    rows = session.execute(
        select(LiveEvent.id, LiveEvent.events)
        .where(LiveEvent.id >= row, LiveEvent.created_at >= cutoff)
        .order_by(LiveEvent.id)
        .limit(limit + 1)
        .execution_options(yield_per=100)
    )
    out: list[Event] = []
    more = False
    for r in rows:
        if len(out) >= limit:  # bounded in events, whatever the rows hold
            more = True
            break
        out += [e for e in expand(r.id, r.events) if e.id > last_id]
    rows.close()
    oldest = session.scalar(select(func.min(LiveEvent.id)).where(LiveEvent.created_at >= cutoff))
    newest = session.scalar(select(func.max(LiveEvent.id))) or 0
    gap = oldest is not None and oldest > row + 1 and row < newest
    return out, gap, more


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
                    if self.ready.is_set():  # a reconnect: what was sent meanwhile is lost
                        broker.all_lost()
                    self.ready.set()
                    while not self._stop.is_set():
                        # wait for one, then take what else has arrived (a transaction's)
                        got = list(conn.notifies(timeout=0.5, stop_after=1))
                        if got:
                            got += conn.notifies(timeout=0.002, stop_after=QUEUE_MAX)
                        msgs = [json.loads(n.payload) for n in got]
                        broker.deliver([e for m in msgs for e in self._events(conn, m)])
            except Exception:  # keep listening through outages
                log.exception("event listener lost its connection; reconnecting")
                self._stop.wait(1.0)

    @staticmethod
    def _events(conn: psycopg.Connection[Any], m: dict[str, Any]) -> list[Event]:
        """The events of a notification (read from the log when it came by id only)."""
        if "events" not in m:
            row = conn.execute("SELECT events FROM live_events WHERE id = %s", (m["id"],))
            got = row.fetchone()
            m["events"] = [] if got is None else got[0]
        return expand(m["id"], m["events"])


def pg_dsn(sqlalchemy_url: str) -> str:
    """A libpq DSN from a SQLAlchemy PostgreSQL URL."""
    return sqlalchemy_url.replace("postgresql+psycopg://", "postgresql://", 1)
