"""The camera checker: a background loop of `pitwatch serve` and `pitwatch worker` that
checks each camera with a new still frame at most once per `check_every_s` (claimed by a
compare-and-set on cameras.checked_at, so several processes never check one camera twice),
never inside an ingest request."""

from __future__ import annotations

import logging
import threading
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session, sessionmaker

from app.db.frame_models import Frame
from app.db.models import Camera
from app.db.pose_models import CameraCheck
from app.services.camera_checks import run_check
from app.services.camera_health import Policy, evaluate
from app.services.cameras import lock_camera
from app.services.pose_correction import accept, confident

log = logging.getLogger(__name__)


def claim(session: Session, now: datetime, every_s: float) -> list[int]:
    """Cameras due for a check (a still frame since their last one), claimed for this run."""
    due = session.execute(
        select(Camera.id, Camera.checked_at)
        .where(
            or_(Camera.checked_at.is_(None), Camera.checked_at < now - timedelta(seconds=every_s))
        )
        .order_by(Camera.id)
    ).all()
    out = []
    for cid, prev in due:
        newer = select(Frame.id).where(Frame.camera_id == cid, Frame.moving.is_(False))
        if prev is not None:
            newer = newer.where(Frame.created_at > prev)
        if session.scalar(newer.limit(1)) is None:
            continue
        same = Camera.checked_at.is_(None) if prev is None else Camera.checked_at == prev
        res = session.execute(update(Camera).where(Camera.id == cid, same).values(checked_at=now))
        session.commit()  # one row at a time: two claimers never wait on each other's rows
        if res.rowcount == 1:  # type: ignore[attr-defined]
            out.append(cid)
    session.commit()
    return out


def check_camera(
    session: Session, camera_id: int, policy: Policy, auto_correct: bool = False
) -> tuple[CameraCheck | None, list[str]]:
    """Check one camera now and apply the result (the caller commits)."""
    check = run_check(session, camera_id)  # the slow part, before any lock
    if check is None:
        return check, []
    # one evaluation at a time per camera (a check on demand beside the background one, or
    # two processes): the second sees the first's state, so nothing is announced twice
    cam = lock_camera(session, camera_id)
    if cam is None:
        return check, []
    sent = evaluate(session, cam, policy)
    if auto_correct and cam.pose_error_deg is not None and confident(check, policy.threshold_deg):
        accept(session, camera_id, "system (auto-correct)", check.id)
    return check, sent


def run_once(factory: sessionmaker[Session], settings: Any) -> int:
    """Check every camera that is due; how many were checked."""
    policy = Policy.from_settings(settings)
    with factory() as s:
        due = claim(s, datetime.now(UTC), settings.check_every_s)
    for cid in due:
        try:
            with factory() as s:
                check_camera(s, cid, policy, settings.auto_correct_pose)
                s.commit()
        except Exception:  # one camera's bad frame must not stop the others
            log.exception("checking camera %s failed", cid)
    return len(due)


def start_checker(
    factory: sessionmaker[Session], settings: Any
) -> tuple[threading.Thread, threading.Event]:
    """The checker loop in a daemon thread: (thread, stop event)."""
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            try:
                run_once(factory, settings)
            except Exception:  # the database may be away for a moment
                log.exception("camera checker error")
            stop.wait(min(10.0, settings.check_every_s / 2))

    t = threading.Thread(target=loop, name="pitwatch-checker", daemon=True)
    t.start()
    return t, stop
