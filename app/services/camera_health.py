"""What the camera checks mean: drift (the pose error above the threshold for K checks),
obscured or tampered pictures, offline; the camera_fault alarm, the camera.* events and
webhooks on each change, the measured error that widens position sigmas, and the health
and pose-health summaries the API answers."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import audit
from app.db.alarm_models import Alarm
from app.db.frame_models import Frame
from app.db.models import Camera
from app.db.pose_models import CameraCheck, ReferenceView
from app.rules.kinds import AlarmKind, AlarmStatus, EndReason, EventType
from app.services import events, outbox
from app.services.announce import Change, alarm_changed
from app.services.calibrations import active_calibration
from app.services.camera_checks import frame_rate, magnitude, recent
from app.services.cameras import get_camera
from app.services.views import camera_position

OBSCURED_CHECKS = 2  # consecutive obscured checks before camera.obscured
CLEAR = 0.8  # a drift ends after K checks at most this share of the threshold


@dataclass(frozen=True)
class Policy:
    """When checks become faults."""

    threshold_deg: float = 0.1
    checks: int = 3
    every_s: float = 300.0
    offline_s: float = 600.0

    @staticmethod
    def from_settings(s: Any) -> Policy:
        """The policy of the app's settings."""
        return Policy(s.drift_threshold_deg, s.drift_checks, s.check_every_s, s.camera_offline_s)


def distinct(checks: list[CameraCheck]) -> list[CameraCheck]:
    """The newest check of each frame, newest first (a frame checked twice counts once)."""
    seen: set[str] = set()
    out = []
    for c in checks:
        if c.frame_id not in seen:
            seen.add(c.frame_id)
            out.append(c)
    return out


def drift_of(
    checks: list[CameraCheck], p: Policy, version: int | None = None
) -> tuple[bool | None, float | None]:
    """(drifted?, the newest error) from the measured checks of distinct frames of one
    calibration version (the newest check's when not given): True when the last K all exceed
    the threshold, False when the last K are all at most CLEAR × the threshold (hysteresis:
    an error hovering at the threshold does not flap), None when it cannot be said."""
    if not checks:
        return None, None
    if version is None:
        version = checks[0].calibration_version
    measured = [
        m
        for c in distinct(checks)
        if c.calibration_version == version and (m := magnitude(c)) is not None
    ]
    if not measured:
        return None, None
    last = measured[: p.checks]
    if len(last) == p.checks and all(m > p.threshold_deg for m in last):
        return True, measured[0]
    if len(last) == p.checks and all(m <= CLEAR * p.threshold_deg for m in last):
        return False, measured[0]
    return None, measured[0]


def obscured_of(checks: list[CameraCheck]) -> str | None:
    """The fault verdict when the last checks of distinct frames all saw an obscured or
    changed picture."""
    last = distinct(checks)[:OBSCURED_CHECKS]
    if len(last) == OBSCURED_CHECKS and all(c.verdict != "ok" for c in last):
        return last[0].verdict
    return None


def open_fault(session: Session, camera_id: int) -> Alarm | None:
    """The camera's ongoing camera_fault alarm."""
    return session.scalar(
        select(Alarm).where(
            Alarm.camera_id == camera_id,
            Alarm.kind == AlarmKind.CAMERA_FAULT.value,
            Alarm.ended_at.is_(None),
        )
    )


def camera_body(cam: Camera, check: CameraCheck | None, **extra: Any) -> dict[str, Any]:
    """The camera part of a camera.* event and webhook."""
    out: dict[str, Any] = {"camera": {"id": cam.id, "name": cam.name}, **extra}
    if check is not None:
        out["check"] = check_out(check, iso=True)
    return out


def announce_camera(session: Session, cam: Camera, etype: EventType, body: dict[str, Any]) -> None:
    """A camera change as a live event and a webhook."""
    events.publish(session, etype.value, {"camera_id": cam.id, **body})
    outbox.enqueue(session, etype.value, body)


def _fault(session: Session, cam: Camera, now: datetime, why: str) -> None:
    """Open (or keep) the camera's camera_fault alarm."""
    a = open_fault(session, cam.id)
    if a is not None:
        a.last_seen_at = now
        return
    lat, lon, _ = camera_position(cam, active_calibration(session, cam.id))
    a = Alarm(
        kind=AlarmKind.CAMERA_FAULT.value,
        status=AlarmStatus.OPEN.value,
        camera_id=cam.id,
        track_id=None,
        opened_at=now,
        last_seen_at=now,
        detection_count=0,
        latitude=lat,
        longitude=lon,
        note="",
    )
    session.add(a)
    session.flush()
    alarm_changed(session, a, Change.RAISED, details={"reason": why})


def recover(session: Session, cam: Camera, now: datetime) -> bool:
    """End the camera_fault alarm (its workflow state is kept); whether there was one."""
    a = open_fault(session, cam.id)
    if a is None:
        return False
    a.ended_at = now
    a.last_seen_at = now
    a.end_reason = EndReason.RECOVERED.value
    alarm_changed(session, a, Change.ENDED, details={"reason": EndReason.RECOVERED.value})
    return True


def evaluate(session: Session, cam: Camera, p: Policy, now: datetime | None = None) -> list[str]:
    """Apply the newest checks to the camera's fault state; the camera.* events sent."""
    now = now or datetime.now(UTC)
    checks = recent(session, cam.id, max(p.checks, OBSCURED_CHECKS) * 4)
    sent: list[str] = []
    if not checks:
        return sent
    events.publish(
        session,
        EventType.CAMERA_CHECKED.value,
        {"camera_id": cam.id, **check_out(checks[0], iso=True)},
    )
    if any(c.frame_id == checks[0].frame_id for c in checks[1:]):
        return sent  # the same frame again: nothing new to decide
    cal = active_calibration(session, cam.id)
    drifted, err = drift_of(checks, p, cal.version if cal else None)
    was_drifted = cam.pose_error_deg is not None
    if drifted and not was_drifted:
        cam.pose_error_deg = err
        announce_camera(
            session,
            cam,
            EventType.CAMERA_DRIFTED,
            camera_body(cam, checks[0], error_deg=err, threshold_deg=p.threshold_deg),
        )
        audit.record(session, "system", "camera.drifted", "camera", cam.id, {"error_deg": err})
        sent.append(EventType.CAMERA_DRIFTED.value)
    elif drifted and err is not None:
        cam.pose_error_deg = err
    elif drifted is False and was_drifted:
        cam.pose_error_deg = None
    bad = obscured_of(checks)
    if bad and obscured_of(checks[1:]) is None:  # it became obscured with this check
        announce_camera(
            session, cam, EventType.CAMERA_OBSCURED, camera_body(cam, checks[0], verdict=bad)
        )
        sent.append(EventType.CAMERA_OBSCURED.value)
    faulty = cam.pose_error_deg is not None or bad is not None
    if faulty:
        _fault(session, cam, now, "drifted" if cam.pose_error_deg is not None else bad or "")
    elif checks[0].verdict == "ok" and recover(session, cam, now):
        announce_camera(session, cam, EventType.CAMERA_RECOVERED, camera_body(cam, checks[0]))
        sent.append(EventType.CAMERA_RECOVERED.value)
    return sent


def check_out(c: CameraCheck, iso: bool = False) -> dict[str, Any]:
    """A check as answered (`iso`: times as ISO strings, for events and webhooks)."""

    def t(x: datetime) -> Any:
        return x.isoformat() if iso else x

    return {
        "id": c.id,
        "checked_at": t(c.checked_at),
        "frame_id": c.frame_id,
        "captured_at": t(c.captured_at),
        "calibration_version": c.calibration_version,
        "verdict": c.verdict,
        "sharpness": c.sharpness,
        "brightness": c.brightness,
        "contrast": c.contrast,
        "scene_change": c.scene_change,
        "pose_method": c.pose_method,
        "pose_ok": c.pose_ok,
        "pose_reason": c.pose_reason,
        "pan_error_deg": c.pan_error_deg,
        "tilt_error_deg": c.tilt_error_deg,
        "roll_error_deg": c.roll_error_deg,
        "error_deg": magnitude(c),
        "sigma_deg": c.sigma_deg,
        "inliers": c.inliers,
        "error_m": c.error_m,
        "reference_view_id": c.reference_view_id,
        "reasons": list((c.details or {}).get("health_reasons", [])),
    }


def pose_health(session: Session, camera_id: int, p: Policy, limit: int = 200) -> dict[str, Any]:
    """The latest pose error (degrees and metres at the median detection range) and history."""
    cam = get_camera(session, camera_id)
    checks = recent(session, camera_id, limit)
    cal = active_calibration(session, camera_id)
    version = cal.version if cal else None
    measured = [c for c in checks if magnitude(c) is not None]
    _, err = drift_of(checks, p, version)
    return {
        "camera_id": camera_id,
        "threshold_deg": p.threshold_deg,
        "checks_to_drift": p.checks,
        "drifted": cam.pose_error_deg is not None,
        "error_deg": cam.pose_error_deg,
        "latest": check_out(measured[0]) if measured else None,
        "history": [check_out(c) for c in checks],
        "reference_views": len(_refs(session, camera_id)),
        "state": _pose_state(cam, err, p),
        "latest_error_deg": err,
    }


def _refs(session: Session, camera_id: int) -> list[int]:
    """Ids of the reference views of the camera's active calibration."""
    cal = active_calibration(session, camera_id)
    if cal is None:
        return []
    return list(
        session.scalars(select(ReferenceView.id).where(ReferenceView.calibration_id == cal.id))
    )


def health(session: Session, cam: Camera, p: Policy, now: datetime | None = None) -> dict[str, Any]:
    """Online, picture, pose, last frame and frame rate, and a colour with its reasons."""
    now = now or datetime.now(UTC)
    last = cam.last_activity_at
    online = last is not None and now - last <= timedelta(seconds=p.offline_s)
    newest = session.scalar(
        select(Frame.captured_at)
        .where(Frame.camera_id == cam.id)
        .order_by(Frame.captured_at.desc())
        .limit(1)
    )
    checks = recent(session, cam.id, 8)
    latest = checks[0] if checks else None
    cal = active_calibration(session, cam.id)
    red: list[str] = []
    amber: list[str] = []
    if last is not None and not online:
        red.append("offline")
    if cam.pose_error_deg is not None:
        red.append("drifted")
    if latest is not None and latest.verdict != "ok":
        (red if obscured_of(checks) else amber).append(latest.verdict)
    if cal is None:
        amber.append("no_calibration")
    elif latest is not None and magnitude(latest) is None and not red:
        amber.append("pose_not_measured")
    if last is None:
        amber.append("never_seen")
    elif latest is not None and now - latest.checked_at > timedelta(seconds=3 * p.every_s):
        amber.append("check_overdue")
    fault = open_fault(session, cam.id)
    return {
        "camera_id": cam.id,
        "state": "red" if red else ("amber" if amber else "green"),
        "reasons": red + amber,
        "online": online,
        "last_activity_at": last,
        "last_frame_at": newest,
        "frames_per_minute": round(frame_rate(session, cam.id, now), 2),
        "picture": latest.verdict if latest else None,
        "pose_error_deg": cam.pose_error_deg,
        "latest_check": check_out(latest) if latest else None,
        "fault_alarm_id": fault.id if fault else None,
    }


def every_health(session: Session, p: Policy) -> list[dict[str, Any]]:
    """The health of every camera, by id."""
    return [health(session, c, p) for c in session.scalars(select(Camera).order_by(Camera.id))]


def _pose_state(cam: Camera, err: float | None, p: Policy) -> str:
    """drifted (announced), ok (the newest measurement under the threshold), or unknown."""
    if cam.pose_error_deg is not None:
        return "drifted"
    if err is not None and err <= p.threshold_deg:
        return "ok"
    return "unknown" if err is None else "above_threshold"
