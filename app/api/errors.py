"""Map domain and validation errors to JSON `{"detail": …}` responses."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from app.db.ready import OUTAGE_ERRORS, RETRY_AFTER_S, first_line
from app.errors import (
    AuthError,
    ConflictError,
    ForbiddenError,
    InvalidError,
    NotFoundError,
    RateLimitedError,
    ServiceError,
    UnavailableError,
)

log = logging.getLogger("pitwatch")
DB_DOWN = "the database is not reachable; try again shortly"
_STATUS: list[tuple[type[ServiceError], int]] = [
    (NotFoundError, 404),
    (ConflictError, 409),
    (InvalidError, 422),
    (AuthError, 401),
    (ForbiddenError, 403),
    (RateLimitedError, 429),
    (UnavailableError, 503),
]


def _clean(errors: list[Any]) -> list[dict[str, Any]]:
    """Validation errors without their raw input (which may not be JSON-safe)."""
    out = []
    for e in errors:
        out.append(
            {
                "loc": [str(x) if not isinstance(x, int) else x for x in e.get("loc", ())],
                "msg": str(e.get("msg", "")),
                "type": str(e.get("type", "")),
            }
        )
    return out


def _invalid_status(request: Request, detail: list[dict[str, Any]]) -> int:
    """422, but under /ogc what OGC API - Features asks: 404 for an unreadable path part (a
    feature id that is no integer), else 400 (/req/core/query-param-invalid)."""
    path = request.url.path
    if path != "/ogc" and not path.startswith("/ogc/"):
        return 422
    return 404 if any(d["loc"][:1] == ["path"] for d in detail) else 400


def install(app: FastAPI) -> None:
    """Register the exception handlers on `app`."""

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        detail = _clean(list(exc.errors()))
        return JSONResponse({"detail": detail}, status_code=_invalid_status(request, detail))

    @app.exception_handler(ServiceError)
    async def _service(_: Request, exc: ServiceError) -> JSONResponse:
        status = next((s for t, s in _STATUS if isinstance(exc, t)), 400)
        headers: dict[str, str] = {}
        if isinstance(exc, InvalidError):
            body: Any = [{"loc": exc.loc, "msg": exc.message, "type": "value_error"}]
        else:
            body = exc.message
        if isinstance(exc, AuthError):
            headers["WWW-Authenticate"] = "Bearer"
        if isinstance(exc, RateLimitedError | UnavailableError):
            headers["Retry-After"] = str(exc.retry_after_s)
        return JSONResponse({"detail": body}, status_code=status, headers=headers)

    async def _outage(request: Request, exc: Exception) -> JSONResponse:
        where = f"{request.method} {request.url.path}"
        log.warning("database unavailable on %s: %s", where, first_line(exc))
        return await _service(request, UnavailableError(DB_DOWN, RETRY_AFTER_S))

    for outage in OUTAGE_ERRORS:  # unreachable, restarting or overloaded database: 503
        app.add_exception_handler(outage, _outage)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"detail": "internal error"}, status_code=500)
