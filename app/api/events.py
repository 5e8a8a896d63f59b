"""Server-sent events: alarm.raised, alarm.updated, detection.located, camera.frame.

A stream authenticates in a unit of work of its own and then holds no database connection
while it waits. Each event carries its log id; a client that reconnects with
`Last-Event-ID` gets what it missed from the log (within the replay window), and a stream
too slow for its buffer catches up from the log instead of losing events.
"""

from __future__ import annotations

import asyncio
import json
import re
import time
from collections import deque
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from app.api.deps import get_settings, principal_now
from app.errors import AuthError, ForbiddenError, InvalidError
from app.rules.kinds import LIVE_EVENTS
from app.services import events
from app.services.events import Event, StreamLimitError, broker

router = APIRouter(tags=["events"])
# the live events a stream carries (the others go to webhooks only)
TYPES: tuple[str, ...] = LIVE_EVENTS
KEEPALIVE_S = 15.0
RETRY_AFTER_S = 30
COALESCE_S = 0.5  # a busy stream writes at most twice a second
CATCH_UPS = 4  # log reads at once per event loop (reconnect storms)
_slots: dict[asyncio.AbstractEventLoop, asyncio.Semaphore] = {}


def _catch_up_slots() -> asyncio.Semaphore:
    """The running loop's catch-up semaphore."""
    loop = asyncio.get_running_loop()
    if loop not in _slots:
        _slots.clear()  # a loop that is gone (tests start one per client) is forgotten
        _slots[loop] = asyncio.Semaphore(CATCH_UPS)
    return _slots[loop]


def _control(type_: str, **data: object) -> bytes:
    """A stream-control frame (no id: it does not move the client's Last-Event-ID)."""
    return f"event: {type_}\ndata: {json.dumps(data)}\n\n".encode()


def _catch_up(
    factory: sessionmaker[Session], after: int, limit: int
) -> tuple[list[Event], bool, bool]:
    """Logged events after `after`, read in a short unit of work."""
    with factory() as db:
        return events.since(db, after, limit)


def _last_id(value: str | None) -> int | None:
    """The Last-Event-ID header as an event id."""
    if value is None or value == "":
        return None
    if not re.fullmatch(r"[0-9]{1,18}", value):
        raise InvalidError(
            "Last-Event-ID must be an event id sent by this stream", ["header", "Last-Event-ID"]
        )
    return int(value)


@router.get(
    "/events",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "live events"},
        429: {"description": "too many streams for this caller"},
        503: {"description": "too many streams"},
    },
)
async def stream(
    request: Request,
    types: Annotated[str | None, Query(max_length=200, description="comma-separated")] = None,
    last_event_id: Annotated[
        str | None,
        Header(alias="Last-Event-ID", max_length=40, description="resume after this event id"),
    ] = None,
) -> Response:
    """A text/event-stream of live events (every API process's, on PostgreSQL)."""
    settings = get_settings(request)
    who = await run_in_threadpool(principal_now, request, "read")
    after = _last_id(last_event_id)
    wanted = set(TYPES) if not types else {t.strip() for t in types.split(",")} & set(TYPES)
    try:
        sub = broker.subscribe(
            who.identity, settings.max_event_streams, settings.max_event_streams_per_principal
        )
    except StreamLimitError as exc:
        return JSONResponse(
            {"detail": exc.detail},
            status_code=exc.status,
            headers={"Retry-After": str(RETRY_AFTER_S)},
        )
    factory = request.app.state.session_factory
    limit = settings.event_replay_max

    def still_allowed() -> str | None:
        try:
            principal_now(request, "read")
        except (AuthError, ForbiddenError) as exc:
            return str(exc)
        return None

    async def gen() -> AsyncIterator[bytes]:
        sent = Sent(2 * limit)
        sent.newest = after
        pending = after is not None  # catch up from the log before going live
        checked = wrote = time.monotonic()
        stash: list[Event] = []
        try:
            yield b": connected\n\nretry: 2000\n\n"
            while True:
                if pending or sub.overflowed:
                    queued, stash = [*stash, *sub.take()], []
                    first = min((e.id for e in queued), default=None)
                    base = sent.newest if sent.newest is not None else first and first - 1
                    sub.overflowed = pending = False
                    if base is not None:
                        async with _catch_up_slots():
                            logged, gap, more = await run_in_threadpool(
                                _catch_up, factory, base, limit
                            )
                        if gap:
                            yield _control("stream.resync", reason="some events are no longer kept")
                        # live events only once the log is read up to them
                        out = sent.frames(logged if more else [*logged, *queued], wanted)
                        if more:
                            stash = queued
                        if out:
                            yield out
                        pending = more
                    continue
                if time.monotonic() - checked >= settings.event_recheck_s:
                    checked = time.monotonic()
                    why = await run_in_threadpool(still_allowed)
                    if why:
                        yield _control("stream.closed", reason=why)
                        return
                try:
                    async with asyncio.timeout(KEEPALIVE_S):
                        await sub.wake.wait()
                except TimeoutError:
                    yield b": keepalive\n\n"
                    continue
                # a busy stream writes what arrived meanwhile at most every COALESCE_S
                pause = wrote + COALESCE_S - time.monotonic()
                if pause > 0:
                    await asyncio.sleep(pause)
                wrote = time.monotonic()
                sub.wake.clear()
                fresh = sub.take()
                if sub.overflowed:  # some were forgotten: catch up from the log first
                    stash = fresh
                    continue
                out = sent.live(fresh, wanted)
                if out:
                    yield out
        finally:
            broker.unsubscribe(sub)

    return StreamingResponse(
        gen(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


class Sent:
    """What a stream has sent lately. Events can arrive twice only around a catch-up (read
    from the log while the feed holds them too), so only the ids of a catch-up are kept,
    for the events that follow it; live events pass with no per-event bookkeeping."""

    def __init__(self, size: int) -> None:
        self._order: deque[int] = deque()
        self._ids: set[int] = set()
        self.size = size
        self.newest: int | None = None

    def frames(self, evs: list[Event], wanted: set[str]) -> bytes:
        """Catch-up: the frames of the wanted events not sent before (their ids kept)."""
        chunk: list[bytes] = []
        for ev in evs:
            if ev.id in self._ids:
                continue
            self._ids.add(ev.id)
            self._order.append(ev.id)
            if len(self._order) > self.size:
                self._ids.discard(self._order.popleft())
            self.newest = ev.id if self.newest is None else max(self.newest, ev.id)
            if ev.type in wanted:
                chunk.append(ev.frame)
        return b"".join(chunk)

    def live(self, evs: list[Event], wanted: set[str]) -> bytes:
        """Live: the frames of the wanted events (a repeat of a recent catch-up dropped)."""
        if not evs:
            return b""
        if self._ids:
            if evs[0].id > max(self._ids) and evs[-1].id > max(self._ids):
                self._ids.clear()  # past the catch-up: nothing can repeat any more
                self._order.clear()
            else:
                return self.frames(evs, wanted)
        top = max(evs[0].id, evs[-1].id)
        self.newest = top if self.newest is None else max(self.newest, top)
        return b"".join([ev.frame for ev in evs if ev.type in wanted])
