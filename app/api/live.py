"""Live video of a camera: its live source relayed as MJPEG while someone watches, and the
relay's state (app/services/live.py).

The stream is `multipart/x-mixed-replace; boundary=pitwatch-live`. A picture's part carries
Content-Type image/jpeg, Content-Length, X-Frame-Seq, X-Captured-At (ISO 8601, the source's
own time when it sends one, else the server's receive time) and X-PTZ (JSON native pan, tilt,
zoom; absent while unknown). When the source fails the response stays open: a part with
Content-Type application/json and an `X-Live-Error` header (the reason, also its body's
"error") is sent once per failure, the relay reopens the source with a backoff, and pictures
follow again when it is back. The error is a fixed category (refused, timeout, protocol
error, HTTP <status>, not an MJPEG stream, part too large, encoding refused, ...), never the
source's own text. When the camera is deleted or loses its live URL, an error part "no live
source" is sent and the response ends. A stream re-checks its credentials like the event
stream (a database error during the check keeps it open and retries soon). A viewer that
takes no part for `live_write_timeout_s` is dropped, as is one that disconnects (noticed at
once, by the response's own listener).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
import weakref
from collections.abc import AsyncIterator
from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import Field
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool
from starlette.types import Receive, Scope, Send

from app.api.deps import DB, Reader, get_settings, principal_now
from app.api.params import Id
from app.api.schemas import Out
from app.config import Settings
from app.errors import AuthError, ForbiddenError
from app.services import live
from app.services.auth import Principal
from app.services.live import LiveFrame, LiveLimitError, hub_of
from app.services.live_caps import LiveConfig
from app.services.live_ptz import PtzLookup

router = APIRouter(prefix="/cameras", tags=["live"])
BOUNDARY = "pitwatch-live"
WAIT_S = 5.0  # a stream looks at its relay at least this often
RETRY_AFTER_S = 30
RECHECK_RETRY_S = 5.0  # a credential re-check that met a database error is retried this soon
log = logging.getLogger("pitwatch.live")


class LiveStatus(Out):
    """A camera's live source and its relay in the process that answers."""

    configured: bool = Field(description="the camera has a live source")
    source: str | None = Field(
        description="the live source without its credentials (shown to admins only)"
    )
    viewers: int = Field(description="live viewers of this camera in this process")
    running: bool = Field(description="the relay is open (a viewer, or its grace period)")
    connected: bool = Field(description="the source is being read")
    fps: float = Field(description="pictures sent per second lately")
    kbps: float = Field(description="kilobits sent per second lately (per viewer)")
    width: int | None = Field(description="width of the pictures sent")
    height: int | None
    quality: int | None = Field(description="JPEG quality of pictures encoded again")
    last_frame_at: datetime | None = Field(description="capture time of the latest picture")
    error: str | None = Field(description="why the source cannot be read, while it cannot")


@router.get("/{camera_id}/live", response_model=LiveStatus)
def live_status(camera_id: Id, request: Request, db: DB, who: Reader) -> dict[str, Any]:
    """The camera's live source and its relay (in the process that answers)."""
    source = live.camera_source(db, camera_id)
    status = hub_of(request.app.state).status(camera_id)
    shown = source if _is_admin(who) else None
    return {"configured": source is not None, "source": shown, **status}


def _is_admin(who: Principal) -> bool:
    """Whether the principal holds the admin scope."""
    return "admin" in who.scopes


class LiveResponse(StreamingResponse):
    """A streaming response that notices a disconnect at once (its own listener, whatever
    the server's ASGI version) and ends when one part takes longer than `write_timeout_s`
    to be taken by the client."""

    def __init__(
        self,
        content: AsyncIterator[bytes],
        write_timeout_s: float = 15.0,
        status_code: int = 200,
        **kw: Any,
    ) -> None:
        super().__init__(content, status_code=status_code, **kw)
        self.write_timeout_s = write_timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Send the parts until the body ends, the client leaves or stops reading."""
        body = self.body_iterator
        assert isinstance(body, AsyncIterator)

        async def listen() -> None:
            while (await receive())["type"] != "http.disconnect":
                pass

        async def pump() -> None:
            await send(
                {
                    "type": "http.response.start",
                    "status": self.status_code,
                    "headers": self.raw_headers,
                }
            )
            async for chunk in body:
                data = chunk if isinstance(chunk, bytes) else chunk.encode(self.charset)
                msg = {"type": "http.response.body", "body": data, "more_body": True}
                await asyncio.wait_for(send(msg), self.write_timeout_s)
            await send({"type": "http.response.body", "body": b"", "more_body": False})

        tasks = [asyncio.create_task(pump()), asyncio.create_task(listen())]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                if not t.cancelled() and isinstance(t.exception(), TimeoutError):
                    log.info("live: a viewer took no part for %s s: dropped", self.write_timeout_s)
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(BaseException):
                    await t
            with contextlib.suppress(Exception):
                await body.aclose()  # type: ignore[attr-defined]


def part_of(f: LiveFrame) -> bytes:
    """The multipart bytes of one picture."""
    head = [
        f"--{BOUNDARY}",
        "Content-Type: image/jpeg",
        f"Content-Length: {len(f.jpeg)}",
        f"X-Frame-Seq: {f.seq}",
        f"X-Captured-At: {f.captured_at.isoformat()}",
    ]
    if f.ptz is not None:
        head.append(f"X-PTZ: {json.dumps(f.ptz, separators=(',', ':'))}")
    return ("\r\n".join(head) + "\r\n\r\n").encode() + f.jpeg + b"\r\n"


def error_part(message: str) -> bytes:
    """The multipart bytes of an error notice."""
    body = json.dumps({"error": message}).encode()
    header = " ".join(message.encode("ascii", "replace").decode().split())[:300]
    head = (
        f"--{BOUNDARY}\r\nContent-Type: application/json\r\nContent-Length: {len(body)}\r\n"
        f"X-Live-Error: {header}\r\n\r\n"
    )
    return head.encode() + body + b"\r\n"


def _config(factory: sessionmaker[Session], camera_id: int, settings: Settings) -> LiveConfig:
    """The camera's live source, read in a short unit of work."""
    with factory() as db:
        return live.camera_config(
            db, camera_id, settings.max_frame_bytes, settings.max_image_pixels
        )


@router.get(
    "/{camera_id}/live.mjpeg",
    response_class=LiveResponse,
    responses={
        200: {
            "content": {f"multipart/x-mixed-replace; boundary={BOUNDARY}": {}},
            "description": "the live pictures (and X-Live-Error parts while the source fails)",
        },
        404: {"description": "no such camera"},
        409: {"description": "the camera has no live source"},
        429: {"description": "too many live videos open for this caller"},
        503: {"description": "too many live videos open on this server"},
    },
)
async def live_mjpeg(
    camera_id: Id, request: Request, settings: Annotated[Settings, Depends(get_settings)]
) -> Response:
    """The camera's live video as MJPEG, relayed from its live source while watched."""
    who = await run_in_threadpool(principal_now, request, "read")
    factory = request.app.state.session_factory
    config = await run_in_threadpool(_config, factory, camera_id, settings)
    hub = hub_of(request.app.state)
    try:
        viewer = hub.subscribe(
            camera_id,
            config,
            who.identity,
            PtzLookup(factory, camera_id, settings.max_future_s),
            (settings.max_live_viewers, settings.max_live_viewers_per_principal),
            settings.live_grace_s,
        )
    except LiveLimitError as exc:
        return JSONResponse(
            {"detail": exc.detail},
            status_code=exc.status,
            headers={"Retry-After": str(RETRY_AFTER_S)},
        )

    def still_allowed() -> str | bool:
        """The reason to end the stream; True: allowed; False: not known (database error)."""
        try:
            principal_now(request, "read")
        except (AuthError, ForbiddenError) as exc:
            return str(exc)
        except Exception:
            log.warning("live: credentials of a viewer not re-checked", exc_info=True)
            return False
        return True

    async def gen() -> AsyncIterator[bytes]:
        seq, error_seq = 0, 0
        checked = time.monotonic()
        try:
            while True:
                await viewer.wait(WAIT_S)
                f, error, n, ended = viewer.state()
                if error and n != error_seq:
                    error_seq = n
                    yield error_part(error)
                if ended:
                    return
                if f is not None and f.seq > seq:
                    seq = f.seq
                    yield part_of(f)
                if time.monotonic() - checked >= settings.event_recheck_s:
                    checked = time.monotonic()
                    why = await run_in_threadpool(still_allowed)
                    if isinstance(why, str):
                        yield error_part(why)
                        return
                    if why is False:  # retried soon, not in a whole interval
                        checked -= max(0.0, settings.event_recheck_s - RECHECK_RETRY_S)
        finally:
            hub.unsubscribe(viewer)

    stream = gen()
    # a response cancelled before its first write never runs gen's `finally`
    weakref.finalize(stream, hub.unsubscribe, viewer)
    return LiveResponse(
        stream,
        settings.live_write_timeout_s,
        media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}",
        headers={"Cache-Control": "no-cache, no-store", "X-Accel-Buffering": "no"},
    )
