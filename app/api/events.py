"""Server-sent events: alarm.raised, alarm.updated, detection.located, camera.frame."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse

from app.api.deps import Reader
from app.services.events import broker

router = APIRouter(tags=["events"])
TYPES = ("alarm.raised", "alarm.updated", "detection.located", "camera.frame")
KEEPALIVE_S = 15.0
POLL_S = 1.0


@router.get("/events", response_class=StreamingResponse)
async def stream(
    request: Request,
    _: Reader,
    types: Annotated[str | None, Query(max_length=200, description="comma-separated")] = None,
) -> StreamingResponse:
    """A text/event-stream of live events (every API process's, on PostgreSQL)."""
    wanted = set(TYPES) if not types else {t.strip() for t in types.split(",")} & set(TYPES)
    queue = broker.subscribe()

    async def gen() -> AsyncIterator[bytes]:
        try:
            yield b": connected\n\nretry: 2000\n\n"
            idle = 0.0
            while True:
                try:
                    ev = await asyncio.wait_for(queue.get(), POLL_S)
                except TimeoutError:
                    if await request.is_disconnected():
                        return
                    idle += POLL_S
                    if idle >= KEEPALIVE_S:
                        idle = 0.0
                        yield b": keepalive\n\n"
                    continue
                idle = 0.0
                if ev["type"] in wanted:
                    data = json.dumps(ev["data"], separators=(",", ":"))
                    yield f"id: {ev['seq']}\nevent: {ev['type']}\ndata: {data}\n\n".encode()
        finally:
            broker.unsubscribe(queue)

    return StreamingResponse(
        gen(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
