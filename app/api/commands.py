""" "Look there" and the camera heads' command channel: where each camera would point to
centre a ground point and whether it can see it; a move queued for a camera (or the best
one); the detector side's long-poll for commands and its results; patrols."""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Iterator
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response
from pydantic import Field

from app.api.deps import DB, Ingestor, Operator, Reader, get_settings, principal_now
from app.api.params import DbId, Id
from app.api.schemas import In, Out
from app.errors import RateLimitedError, UnavailableError
from app.services import commands, look, patrols
from app.services.cameras import get_camera

router = APIRouter(prefix="/cameras", tags=["control"])

Lon = Annotated[float, Field(ge=-180, le=180)]
Lat = Annotated[float, Field(ge=-90, le=90)]
Width = Annotated[float, Field(ge=1, le=20000, description="field width at the point, metres")]
Resume = Annotated[float, Field(ge=0, le=86400)]


class PtzValues(Out):
    """Pan, tilt, zoom."""

    pan: float
    tilt: float
    zoom: float


class LookOption(Out):
    """What one camera needs to centre the point and whether it can see it."""

    camera_id: int
    name: str
    can_see: bool
    reason: str | None = Field(description="why it cannot, in words")
    code: str | None = Field(
        description="no_calibration | outside_dem | out_of_range | out_of_reach | hidden | behind"
    )
    range_m: float | None = Field(description="slant range to the point")
    depression_deg: float | None = Field(description="how steeply it looks down at the point")
    ptz: PtzValues | None = Field(description="native reading that centres the point")
    raw: PtzValues | None = Field(description="the same in the head's ONVIF values")
    field_width_m: float | None
    zoom_clamped: bool = Field(description="the lens cannot give the asked field width")


class LookOptions(Out):
    """Every camera's answer, those that can see first (least oblique first)."""

    best_camera_id: int | None
    options: list[LookOption]


class LookIn(In):
    """Centre a ground point on a camera (or, without camera_id, on the best camera)."""

    camera_id: DbId | None = None
    longitude: Lon
    latitude: Lat
    height_m: float | None = Field(default=None, ge=-500, le=9000, description="else the DEM's")
    field_width_m: Width = 100.0
    target_kind: Literal["map", "alarm", "incident", "licence_corner", "detection"] = "map"
    target_id: DbId | None = None
    resume_after_s: Resume | None = Field(
        default=None, description="back to the patrol after (else the patrol's own setting)"
    )


class CommandOut(Out):
    """A command queued for a camera's head."""

    id: int
    camera_id: int
    kind: str
    ptz: PtzValues | None
    raw: PtzValues | None
    target: dict[str, Any]
    resume_after_s: float | None
    status: str = Field(description="queued | sent | done | failed | superseded | expired | lost")
    result: dict[str, Any] | None
    error: str | None
    created_by: str
    created_at: datetime
    expires_at: datetime
    sent_at: datetime | None
    done_at: datetime | None


class LookOut(Out):
    """The move queued and the chosen camera's answer."""

    command: CommandOut
    option: LookOption


class CommandList(Out):
    """A camera's newest commands."""

    items: list[CommandOut]


class ResultIn(In):
    """What the detector side did with a command."""

    ok: bool
    error: str | None = Field(default=None, max_length=2000)
    ptz: dict[str, float | str | bool] | None = Field(
        default=None, description="the head's reading after the move"
    )


class PresetIn(In):
    """One stop of a patrol (native PTZ)."""

    name: str = Field(min_length=1, max_length=80)
    pan: float = Field(ge=-3600, le=3600)
    tilt: float = Field(ge=-90, le=90)
    zoom: float = Field(gt=0, le=1000)
    dwell_s: float = Field(ge=5, le=86400)


class PatrolIn(In):
    """A camera's patrol."""

    presets: list[PresetIn] = Field(max_length=64)
    enabled: bool = True
    resume_after_s: Resume = 300.0


class PresetOut(Out):
    """A patrol stop with the head's own values."""

    name: str
    pan: float
    tilt: float
    zoom: float
    dwell_s: float
    raw: PtzValues | None


class PatrolOut(Out):
    """A camera's patrol."""

    presets: list[PresetOut]
    enabled: bool
    resume_after_s: float


def _option(o: look.Option) -> dict[str, Any]:
    """An option as answered."""
    return o.__dict__.copy()


@router.get("/look", response_model=LookOptions)
def look_options(
    db: DB,
    _: Reader,
    longitude: Annotated[float, Query(ge=-180, le=180)],
    latitude: Annotated[float, Query(ge=-90, le=90)],
    field_width_m: Annotated[float, Query(ge=1, le=20000)] = 100.0,
    height_m: Annotated[float | None, Query(ge=-500, le=9000)] = None,
) -> dict[str, Any]:
    """Each camera's pan/tilt/zoom to centre the point and whether it can see it."""
    opts = look.options(db, longitude, latitude, height_m, field_width_m)
    best = look.best(opts)
    return {
        "best_camera_id": best.camera_id if best else None,
        "options": [_option(o) for o in opts],
    }


@router.post("/look", response_model=LookOut, status_code=202)
def look_there(body: LookIn, request: Request, db: DB, who: Operator) -> dict[str, Any]:
    """Queue the move that centres the point (409 naming who can see it when this camera
    cannot; 429 when the camera was moved a moment ago)."""
    settings = get_settings(request)
    target = {"kind": body.target_kind, "id": body.target_id}
    cmd, chosen, _ = look.look(
        db,
        settings,
        body.camera_id,
        body.longitude,
        body.latitude,
        body.height_m,
        body.field_width_m,
        target,
        body.resume_after_s,
        who.actor,
    )
    db.commit()
    commands.wake(cmd.camera_id)
    return {"command": commands.answer(cmd), "option": _option(chosen)}


@router.get("/{camera_id}/commands", response_model=CommandList)
def list_commands(
    camera_id: Id,
    request: Request,
    db: DB,
    _: Reader,
    limit: Annotated[int, Query(ge=1, le=200)] = 20,
) -> dict[str, Any]:
    """The camera's newest commands and their outcome."""
    items = commands.recent(db, camera_id, limit, get_settings(request))
    return {"items": [commands.answer(c) for c in items]}


def _take(request: Request, camera_id: int) -> dict[str, Any] | None:
    """One attempt to take the next command, in a unit of work of its own."""
    db = request.app.state.session_factory()
    try:
        get_camera(db, camera_id)
        cmd = commands.take_next(db, camera_id, get_settings(request))
        out = commands.answer(cmd) if cmd is not None else None
        db.commit()
        return out
    finally:
        db.close()


_polls_lock = threading.Lock()
_polls: dict[str, int] = {}  # principal -> open long-polls in this process
DB_EVERY_S = 2.0  # a long-poll asks the database this often (at once when woken here)


@contextlib.contextmanager
def _poll_slot(who: str, settings: Any) -> Iterator[None]:
    """A long-poll slot (429 / 503 past the per-key / per-process caps)."""
    with _polls_lock:
        if sum(_polls.values()) >= settings.max_command_polls:
            raise UnavailableError("too many command long-polls on this server", 5)
        if _polls.get(who, 0) >= settings.max_command_polls_per_principal:
            raise RateLimitedError("too many command long-polls for this key", 5)
        _polls[who] = _polls.get(who, 0) + 1
    try:
        yield
    finally:
        with _polls_lock:
            _polls[who] -= 1
            if not _polls[who]:
                del _polls[who]


@router.get(
    "/{camera_id}/commands/next",
    response_model=CommandOut,
    responses={204: {"description": "nothing to do within wait_s"}},
)
async def next_command(
    camera_id: Id,
    request: Request,
    wait_s: Annotated[float, Query(ge=0, le=30, description="long-poll this long")] = 0.0,
) -> Response:
    """The detector side's long-poll: the next command for the camera's head (marked sent),
    or 204 after `wait_s` with none. The database is asked every 2 s, and at once when this
    process queues a command for the camera; a poller that went away takes nothing."""
    who = await run_in_threadpool(principal_now, request, "ingest")
    end = time.monotonic() + wait_s
    with _poll_slot(who.identity, get_settings(request)):
        while True:
            if await request.is_disconnected():
                return Response(status_code=204)
            seen = commands.generation(camera_id)
            got = await run_in_threadpool(_take, request, camera_id)
            if got is not None:
                return JSONResponse(CommandOut(**got).model_dump(mode="json"))
            ask_at = min(end, time.monotonic() + DB_EVERY_S)
            while time.monotonic() < ask_at and commands.generation(camera_id) == seen:
                await asyncio.sleep(0.1)
            if time.monotonic() >= end:
                return Response(status_code=204)


@router.post("/{camera_id}/commands/{command_id}/result", response_model=CommandOut)
def command_result(
    camera_id: Id, command_id: Id, body: ResultIn, db: DB, who: Ingestor
) -> dict[str, Any]:
    """Record what the detector side did with a command it took."""
    cmd = commands.finish(db, camera_id, command_id, body.ok, body.error, body.ptz, who.actor)
    db.commit()
    return commands.answer(cmd)


@router.get("/{camera_id}/patrol", response_model=PatrolOut)
def get_patrol(camera_id: Id, request: Request, db: DB, _: Reader) -> dict[str, Any]:
    """The camera's patrol, each preset with the head's own values."""
    return patrols.get_patrol(db, camera_id, get_settings(request))


@router.get("/{camera_id}/commands/patrol", response_model=PatrolOut)
def detector_patrol(camera_id: Id, request: Request, db: DB, _: Ingestor) -> dict[str, Any]:
    """The patrol, for the detector side (scope ingest) when it starts."""
    return patrols.get_patrol(db, camera_id, get_settings(request))


@router.put("/{camera_id}/patrol", response_model=PatrolOut)
def put_patrol(
    camera_id: Id, body: PatrolIn, request: Request, db: DB, who: Operator
) -> dict[str, Any]:
    """Replace the camera's patrol; the detector side takes it with its next poll."""
    out = patrols.set_patrol(db, get_settings(request), camera_id, body.model_dump(), who.actor)
    db.commit()
    commands.wake(camera_id)
    return out
