"""The command queue of a camera's head: "look there" moves and patrol changes, queued by
the server (scope operate, audited, rate-limited per camera and kind) and carried out by
the detector side that can reach the camera, which long-polls for them (scope ingest) and
reports each result. A newer command of a kind supersedes a queued one; a move not taken
within `command_ttl_s` expires (a patrol change waits: the detector must get it); a command
taken but not reported within `command_lease_s` is `lost` (the detector may have carried it
out or not). Commands older than RETAIN_DAYS are deleted."""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from app.config import Settings
from app.db import audit
from app.db.command_models import CameraCommand
from app.errors import ConflictError, NotFoundError, RateLimitedError
from app.services.cameras import get_camera, lock_camera

OPEN = ("queued", "sent")
RETAIN_DAYS = 7
_gen_lock = threading.Lock()
_generation: dict[int, int] = {}  # camera id -> commands queued by this process (wake-ups)


def generation(camera_id: int) -> int:
    """How many commands this process queued for the camera (a poller here wakes on it)."""
    return _generation.get(camera_id, 0)


def wake(camera_id: int) -> None:
    """Wake this process's pollers of the camera (call after the command is committed)."""
    with _gen_lock:
        _generation[camera_id] = _generation.get(camera_id, 0) + 1


def queue(
    session: Session,
    settings: Settings,
    camera_id: int,
    kind: str,
    ptz: dict[str, float] | None,
    raw: dict[str, float] | None,
    target: dict[str, Any],
    resume_after_s: float | None,
    actor: str,
) -> CameraCommand:
    """Queue a command (429 when the camera had one of this kind under
    `command_min_interval_s` ago);
    the camera's row is locked (PostgreSQL) so two processes cannot both pass the limit."""
    if lock_camera(session, camera_id) is None:
        get_camera(session, camera_id)  # 404
    now = datetime.now(UTC)
    # the write first: on SQLite it takes the database's write lock, so a second request
    # waits here and then sees this one's command
    session.execute(
        update(CameraCommand)
        .where(
            CameraCommand.camera_id == camera_id,
            CameraCommand.kind == kind,
            CameraCommand.status == "queued",
        )
        .values(status="superseded", done_at=now)
    )
    now = datetime.now(UTC)  # after any wait for the lock
    # one move, and one patrol change, per interval
    last = session.scalar(
        select(CameraCommand.created_at)
        .where(CameraCommand.camera_id == camera_id, CameraCommand.kind == kind)
        .order_by(CameraCommand.created_at.desc())
        .limit(1)
    )
    gap = settings.command_min_interval_s
    # a row from a process whose clock runs ahead holds it back at most one interval
    wait = min(gap, gap - (now - last).total_seconds()) if last else 0.0
    if wait > 0:
        raise RateLimitedError(
            f"camera {camera_id} had a {kind} command under "
            f"{settings.command_min_interval_s:g} s ago",
            max(1, int(wait + 0.999)),
        )
    cmd = CameraCommand(
        camera_id=camera_id,
        kind=kind,
        pan=ptz["pan"] if ptz else None,
        tilt=ptz["tilt"] if ptz else None,
        zoom=ptz["zoom"] if ptz else None,
        raw=raw,
        target=target,
        resume_after_s=resume_after_s,
        status="queued",
        created_by=actor,
        created_at=now,
        expires_at=now + timedelta(seconds=settings.command_ttl_s),
    )
    session.add(cmd)
    session.execute(
        delete(CameraCommand).where(
            CameraCommand.camera_id == camera_id,
            CameraCommand.created_at < now - timedelta(days=RETAIN_DAYS),
        )
    )
    session.flush()
    audit.record(
        session,
        actor,
        f"camera.{kind}",
        "camera",
        camera_id,
        {"command_id": cmd.id, "ptz": ptz, "raw": raw, "target": target},
    )
    return cmd


def expire(session: Session, camera_id: int, now: datetime, settings: Settings) -> None:
    """Moves queued past their time: expired; commands taken and not reported within the
    lease: lost (a SELECT first, so a poll that finds nothing writes nothing)."""
    stale_move = (
        (CameraCommand.status == "queued")
        & (CameraCommand.kind == "goto")
        & (CameraCommand.expires_at < now)
    )
    lease = now - timedelta(seconds=settings.command_lease_s)
    unreported = (CameraCommand.status == "sent") & (CameraCommand.sent_at < lease)
    for cond, status in ((stale_move, "expired"), (unreported, "lost")):
        mine = (CameraCommand.camera_id == camera_id) & cond
        if session.scalar(select(CameraCommand.id).where(mine).limit(1)) is not None:
            session.execute(update(CameraCommand).where(mine).values(status=status, done_at=now))


def take_next(session: Session, camera_id: int, settings: Settings) -> CameraCommand | None:
    """The oldest queued command of the camera, marked sent (compare-and-set: two detector
    processes polling at once never both take it)."""
    now = datetime.now(UTC)
    expire(session, camera_id, now, settings)
    for cmd in session.scalars(
        select(CameraCommand)
        .where(CameraCommand.camera_id == camera_id, CameraCommand.status == "queued")
        .order_by(CameraCommand.id)
    ):
        got = session.execute(
            update(CameraCommand)
            .where(CameraCommand.id == cmd.id, CameraCommand.status == "queued")
            .values(status="sent", sent_at=now)
        )
        if got.rowcount == 1:  # type: ignore[attr-defined]
            session.refresh(cmd)
            return cmd
    return None


def get_command(session: Session, camera_id: int, command_id: int) -> CameraCommand:
    """One command of the camera, or 404."""
    cmd = session.get(CameraCommand, command_id)
    if cmd is None or cmd.camera_id != camera_id:
        raise NotFoundError(f"camera {camera_id} has no command {command_id}")
    return cmd


def finish(
    session: Session,
    camera_id: int,
    command_id: int,
    ok: bool,
    error: str | None,
    result: dict[str, Any] | None,
    actor: str,
) -> CameraCommand:
    """Record a detector's result of a sent command (409 unless it was sent; the same result
    twice is answered as it was)."""
    cmd = get_command(session, camera_id, command_id)
    status = "done" if ok else "failed"
    if cmd.status == status and cmd.result == result:
        return cmd  # a retried report
    now = datetime.now(UTC)
    got = session.execute(  # compare-and-set: of two different reports at once, one wins
        update(CameraCommand)
        .where(CameraCommand.id == command_id, CameraCommand.status.in_(("sent", "lost")))
        .values(status=status, error=error, result=result, done_at=now)
    )
    if got.rowcount != 1:  # type: ignore[attr-defined]
        session.refresh(cmd)
        raise ConflictError(f"command {command_id} is {cmd.status}, not sent")
    session.refresh(cmd)
    audit.record(
        session, actor, f"camera.command_{status}", "camera", camera_id, {"command_id": cmd.id}
    )
    return cmd


def recent(session: Session, camera_id: int, limit: int, settings: Settings) -> list[CameraCommand]:
    """The camera's newest commands, newest first (expired and lost ones said so)."""
    get_camera(session, camera_id)
    expire(session, camera_id, datetime.now(UTC), settings)
    return list(
        session.scalars(
            select(CameraCommand)
            .where(CameraCommand.camera_id == camera_id)
            .order_by(CameraCommand.id.desc())
            .limit(limit)
        )
    )


def answer(cmd: CameraCommand) -> dict[str, Any]:
    """A command as the API answers it."""
    ptz = None if cmd.pan is None else {"pan": cmd.pan, "tilt": cmd.tilt, "zoom": cmd.zoom}
    return {
        "id": cmd.id,
        "camera_id": cmd.camera_id,
        "kind": cmd.kind,
        "ptz": ptz,
        "raw": cmd.raw,
        "target": cmd.target,
        "resume_after_s": cmd.resume_after_s,
        "status": cmd.status,
        "result": cmd.result,
        "error": cmd.error,
        "created_by": cmd.created_by,
        "created_at": cmd.created_at,
        "expires_at": cmd.expires_at,
        "sent_at": cmd.sent_at,
        "done_at": cmd.done_at,
    }
