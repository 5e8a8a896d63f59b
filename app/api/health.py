"""Liveness and readiness."""

from __future__ import annotations

import logging
from typing import Literal

from fastapi import APIRouter, Request

from app import __version__
from app.api.schemas import Out
from app.db.ready import RETRY_AFTER_S, DatabaseProbe
from app.errors import UnavailableError

log = logging.getLogger("pitwatch")
router = APIRouter(tags=["health"])


class Health(Out):
    """The process answers."""

    status: Literal["ok"]
    version: str


class Ready(Out):
    """The process and its database answer."""

    status: Literal["ok"]
    database: Literal["ok"]
    version: str


@router.get("/health", response_model=Health)
def health() -> Health:
    """Liveness: the process answers (whatever the database does)."""
    return Health(status="ok", version=__version__)


@router.get("/health/ready", response_model=Ready, responses={503: {"description": "not ready"}})
def ready(request: Request) -> Ready:
    """Readiness: the database answers SELECT 1 within 3 s; 503 with Retry-After if not."""
    probe: DatabaseProbe = request.app.state.db_probe
    problem = probe.problem()
    if problem is not None:
        log.warning("not ready: database at %s: %s", probe.where, problem)
        raise UnavailableError("the database is not reachable", RETRY_AFTER_S)
    return Ready(status="ok", database="ok", version=__version__)
