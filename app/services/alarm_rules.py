"""Equipment tracks and alarm episodes (DESIGN.md §6).

- A detection with a client `track_id` joins that (camera, track_id) track. Without one, a
  located detection joins the nearest server track of the same camera and class seen
  within `track_gate_s` and `track_gate_m`; otherwise it starts a new track.
- A track's streak counts consecutive detections with the same alarming (kind, mine,
  zone). An alarm opens when the streak reaches `inertia` detections held for
  `min_dwell_s` seconds (the mine's own settings win over the global ones); `uncertain`,
  `unlocated` and any other relation break the streak.
- One alarm per (track, kind, mine, zone) episode: while it lasts each new detection
  updates it. It ends when the track shows a certain, different relation (back inside,
  for instance) or has not been seen for `episode_timeout_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db import audit
from app.db.ingest_models import Alarm, Detection, Frame, Track
from app.db.models import Mine
from app.geo.relations import ALARMING
from app.geo.spatial import Site
from app.services import events
from app.services.frames import nearest_frame

SYSTEM = "system"


@dataclass(frozen=True)
class Rules:
    """Global rule settings."""

    inertia: int = 3
    min_dwell_s: float = 10.0
    episode_timeout_s: float = 300.0
    gate_m: float = 30.0
    gate_s: float = 60.0
    evidence_window_s: float = 30.0


def find_track(
    session: Session,
    site: Site | None,
    camera_id: int,
    cls: str,
    client_id: str | None,
    t: datetime,
    lonlat: tuple[float, float] | None,
    rules: Rules,
    taken: set[int],
) -> Track | None:
    """The track a detection belongs to (created when new); None for an unlocated
    detection without a client track id."""
    if client_id is not None:
        tr = session.scalar(
            select(Track)
            .where(Track.camera_id == camera_id, Track.client_track_id == client_id)
            .with_for_update()
        )
        return tr or _new_track(session, camera_id, cls, client_id, t)
    if lonlat is None or site is None:
        return None
    since = t - timedelta(seconds=rules.gate_s)
    cands = [
        c
        for c in session.scalars(
            select(Track).where(
                Track.camera_id == camera_id,
                Track.cls == cls,
                Track.client_track_id.is_(None),
                Track.last_seen_at >= since,
                Track.last_latitude.is_not(None),
            )
        )
        if c.id not in taken
    ]
    best, best_d = None, rules.gate_m
    if cands:
        e0, n0 = site.frame.lonlat_to_enu([lonlat[0]], [lonlat[1]])
        e, n = site.frame.lonlat_to_enu(
            [c.last_longitude for c in cands], [c.last_latitude for c in cands]
        )
        for c, ce, cn in zip(cands, e, n, strict=True):
            d = math.hypot(ce - e0[0], cn - n0[0])
            if d <= best_d:
                best, best_d = c, d
    return best or _new_track(session, camera_id, cls, None, t)


def _new_track(
    session: Session, camera_id: int, cls: str, client_id: str | None, t: datetime
) -> Track:
    """A fresh track."""
    tr = Track(
        camera_id=camera_id, client_track_id=client_id, cls=cls, first_seen_at=t, last_seen_at=t
    )
    session.add(tr)
    session.flush()
    return tr


def _open_episodes(session: Session, track: Track) -> list[Alarm]:
    """The track's alarms whose episode has not ended."""
    return list(
        session.scalars(select(Alarm).where(Alarm.track_id == track.id, Alarm.ended_at.is_(None)))
    )


def _end(session: Session, alarm: Alarm, at: datetime, reason: str) -> None:
    """End an episode and announce it."""
    alarm.ended_at = at
    alarm.end_reason = reason
    audit.record(session, SYSTEM, "alarm.episode_end", "alarm", alarm.id, {"reason": reason})
    events.publish(session, "alarm.updated", alarm_event(alarm))


def end_stale(session: Session, now: datetime, timeout_s: float) -> int:
    """End every episode unseen for the timeout (run with each batch)."""
    cutoff = now - timedelta(seconds=timeout_s)
    stale = list(
        session.scalars(select(Alarm).where(Alarm.ended_at.is_(None), Alarm.last_seen_at < cutoff))
    )
    for a in stale:
        _end(session, a, a.last_seen_at + timedelta(seconds=timeout_s), "unseen")
    return len(stale)


def alarm_event(a: Alarm) -> dict[str, Any]:
    """The compact form of an alarm sent with live events."""
    return {
        "id": a.id,
        "kind": a.kind,
        "status": a.status,
        "mine_id": a.mine_id,
        "zone_id": a.zone_id,
        "camera_id": a.camera_id,
        "track_id": a.track_id,
        "latitude": a.latitude,
        "longitude": a.longitude,
        "detection_count": a.detection_count,
        "max_distance_outside_m": a.max_distance_outside_m,
        "opened_at": a.opened_at.isoformat(),
        "last_seen_at": a.last_seen_at.isoformat(),
        "ended_at": a.ended_at.isoformat() if a.ended_at else None,
    }


def _thresholds(session: Session, mine_id: int | None, rules: Rules) -> tuple[int, float]:
    """(inertia, min_dwell_s): the mine's own when set."""
    mine = session.get(Mine, mine_id) if mine_id else None
    inertia = mine.alarm_inertia if mine and mine.alarm_inertia is not None else rules.inertia
    dwell = (
        mine.alarm_min_dwell_s if mine and mine.alarm_min_dwell_s is not None else rules.min_dwell_s
    )
    return inertia, dwell


def apply(session: Session, track: Track, det: Detection, rules: Rules) -> Alarm | None:
    """Update the track with a stored detection; open or update an alarm. Returns the
    alarm the detection belongs to, if any."""
    t = det.captured_at
    if t >= track.last_seen_at or track.detection_count == 0:
        track.last_seen_at = t
        if det.latitude is not None:
            track.last_latitude, track.last_longitude = det.latitude, det.longitude
    track.detection_count += 1
    episodes = _open_episodes(session, track)
    for a in episodes:
        if (t - a.last_seen_at).total_seconds() > rules.episode_timeout_s:
            _end(session, a, a.last_seen_at + timedelta(seconds=rules.episode_timeout_s), "unseen")
    episodes = [a for a in episodes if a.ended_at is None]
    rel = det.relation
    if rel not in ALARMING:
        track.streak_key, track.streak_count, track.streak_started_at = None, 0, None
        if det.status == "located" and rel != "uncertain":
            for a in episodes:
                _end(session, a, t, "back_inside" if rel in ("inside", "ignored") else rel)
        return None
    key = f"{rel}:{det.mine_id or ''}:{det.zone_id or ''}"
    if track.streak_key == key:
        track.streak_count += 1
    else:
        track.streak_key, track.streak_count, track.streak_started_at = key, 1, t
    for a in episodes:
        if (a.kind, a.mine_id, a.zone_id) != (rel, det.mine_id, det.zone_id):
            _end(session, a, t, rel)
    current = next(
        (a for a in episodes if (a.kind, a.mine_id, a.zone_id) == (rel, det.mine_id, det.zone_id)),
        None,
    )
    if current is not None:
        _update(current, det)
        events.publish(session, "alarm.updated", alarm_event(current))
        return current
    inertia, dwell = _thresholds(session, det.mine_id, rules)
    held = (t - (track.streak_started_at or t)).total_seconds()
    if track.streak_count < inertia or held < dwell:
        return None
    return _open(session, track, det, rules)


def _update(a: Alarm, det: Detection) -> None:
    """Fold a detection into its alarm."""
    if det.captured_at >= a.last_seen_at:
        a.last_seen_at = det.captured_at
        a.latitude, a.longitude = det.latitude, det.longitude  # type: ignore[assignment]
        a.uncertainty = det.uncertainty
    a.detection_count += 1
    if det.distance_m is not None and det.distance_m > 0:
        a.max_distance_outside_m = max(a.max_distance_outside_m or 0.0, det.distance_m)


def _open(session: Session, track: Track, det: Detection, rules: Rules) -> Alarm:
    """Open an alarm for the streak, link its earlier detections, keep evidence."""
    frame = session.get(Frame, det.frame_id) if det.frame_id else None
    frame = frame or nearest_frame(session, det.camera_id, det.captured_at, rules.evidence_window_s)
    if frame is not None:
        frame.is_evidence = True
    a = Alarm(
        kind=det.relation,
        status="open",
        mine_id=det.mine_id,
        zone_id=det.zone_id,
        camera_id=det.camera_id,
        track_id=track.id,
        opened_at=det.captured_at,
        last_seen_at=det.captured_at,
        detection_count=0,
        latitude=det.latitude,
        longitude=det.longitude,
        uncertainty=det.uncertainty,
        opening_detection_id=det.id,
        evidence_frame_id=frame.id if frame else None,
    )
    session.add(a)
    session.flush()
    earlier = session.execute(
        update(Detection)
        .where(
            Detection.track_id == track.id,
            Detection.alarm_id.is_(None),
            Detection.relation == det.relation,
            Detection.mine_id == det.mine_id,
            Detection.zone_id == det.zone_id,
            Detection.captured_at >= track.streak_started_at,
            Detection.id != det.id,
        )
        .values(alarm_id=a.id)
    )
    a.detection_count = int(earlier.rowcount or 0)
    _update(a, det)
    audit.record(
        session,
        SYSTEM,
        "alarm.raise",
        "alarm",
        a.id,
        {"kind": a.kind, "mine_id": a.mine_id, "zone_id": a.zone_id, "detection_id": det.id},
    )
    events.publish(session, "alarm.raised", alarm_event(a))
    return a
