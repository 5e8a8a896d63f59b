"""ASGI middleware that bounds request bodies: size (413), who may send one, how many at once.

Only the routes that take file uploads accept a large body; every other body, whatever its
Content-Type, gets the JSON limit. An upload is authenticated (and its scope checked)
before a byte of its body is read, and each process takes only a few uploads at a time.
Starlette spools multipart files to temporary files past 1 MiB.
"""

from __future__ import annotations

import asyncio
import json
import re
from dataclasses import dataclass
from typing import Any

from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.db.ready import OUTAGE_ERRORS
from app.errors import AuthError, ForbiddenError


class _TooLarge(HTTPException):
    """Raised from receive() when the body passes its limit (an HTTP 413 to any handler)."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body over the {limit}-byte limit")


@dataclass(frozen=True)
class Upload:
    """An upload route: which limit applies and the scope it needs."""

    method: str
    path: re.Pattern[str]
    limit: str  # the Settings field
    scope: str


_ID = r"[0-9]+"
UPLOADS = (
    Upload("POST", re.compile(r"/api/v1/dems"), "max_dem_upload_bytes", "admin"),
    Upload("POST", re.compile(rf"/api/v1/dems/{_ID}/surveys"), "max_dem_upload_bytes", "admin"),
    Upload("POST", re.compile(r"/api/v1/mines/import"), "max_upload_bytes", "admin"),
    Upload(
        "POST",
        re.compile(rf"/api/v1/cameras/{_ID}/calibrations/intrinsics"),
        "max_upload_bytes",
        "admin",
    ),
    Upload("POST", re.compile(rf"/api/v1/cameras/{_ID}/frames"), "max_frame_bytes", "ingest"),
)


def upload_for(method: str, path: str) -> Upload | None:
    """The upload route a request is for, if any."""
    for up in UPLOADS:
        if method == up.method and up.path.fullmatch(path.rstrip("/") or "/"):
            return up
    return None


class BodyLimitMiddleware:
    """Uploads up to their route's limit after authentication; any other body `json_limit`."""

    def __init__(self, app: ASGIApp, settings: Any) -> None:
        self.app, self.settings = app, settings
        self.json_limit = settings.max_json_bytes
        self._slots = asyncio.Semaphore(settings.max_concurrent_uploads)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Check Content-Length up front and count streamed bytes as they arrive."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        declared = headers.get("content-length")
        if declared is not None and not declared.isdigit():
            await _reply(send, 400, "Content-Length is not a number")
            return
        path = scope["path"].removeprefix(scope.get("root_path", "") or "\0")
        upload = upload_for(scope["method"], path)
        limit = getattr(self.settings, upload.limit) if upload else self.json_limit
        if declared is not None and int(declared) > limit:
            await _reply(send, 413, f"request body over the {limit}-byte limit")
            return
        if upload is None:
            await self._pass(scope, receive, send, limit)
            return
        refused = await run_in_threadpool(_refusal, scope, upload.scope)
        if refused:
            status, detail = refused
            await _reply(send, status, detail, retry_after=5 if status == 503 else None)
            return
        if self._slots.locked():
            await _reply(send, 503, "too many uploads at once; try again shortly", retry_after=5)
            return
        async with self._slots:
            await self._pass(scope, receive, send, limit)

    async def _pass(self, scope: Scope, receive: Receive, send: Send, limit: int) -> None:
        """Run the app, refusing the body once it passes `limit` bytes."""
        seen = 0
        started = False

        async def counting_receive() -> Message:
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    raise _TooLarge(limit)
            return msg

        async def tracking_send(msg: Message) -> None:
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, counting_receive, tracking_send)
        except _TooLarge:
            if not started:
                await _reply(send, 413, f"request body over the {limit}-byte limit")


def _refusal(scope: Scope, needs: str) -> tuple[int, str] | None:
    """(status, detail) when the caller of an upload may not send it, else None."""
    from app.api.deps import authenticate, check_scope  # deps imports the app's services

    request = Request(scope)
    db = scope["app"].state.session_factory()
    try:
        check_scope(authenticate(request, db), needs)
        db.commit()
    except (AuthError, ForbiddenError) as exc:
        return (401 if isinstance(exc, AuthError) else 403), exc.message
    except OUTAGE_ERRORS:
        return 503, "the database is not reachable; try again shortly"
    finally:
        db.close()
    return None


async def _reply(send: Send, status: int, detail: Any, retry_after: int | None = None) -> None:
    """Send a small JSON error response."""
    body = json.dumps({"detail": detail}).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
    ]
    if retry_after is not None:
        headers.append((b"retry-after", str(retry_after).encode()))
    if status == 401:
        headers.append((b"www-authenticate", b"Bearer"))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
