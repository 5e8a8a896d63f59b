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
import time
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import and_, select, update
from sqlalchemy.orm import Session

from app.db import audit
from app.db.alarm_models import Alarm
from app.db.detection_models import Detection, Track
from app.db.frame_models import Frame
from app.db.models import Mine
from app.geo.georef import Site
from app.rules.relations import ALARMING
from app.services import events, outbox
from app.services.det_rows import DetRow, insert_rows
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


@dataclass(frozen=True)
class Want:
    """What a detection needs of a track."""

    cls: str
    client_id: str | None
    lonlat: tuple[float, float] | None


def resolve_tracks(
    session: Session,
    site: Site | None,
    camera_id: int,
    wants: list[Want],
    t: datetime,
    rules: Rules,
    episodes: dict[int, list[Alarm]] | None = None,
) -> list[Track | None]:
    """The track of each detection of a batch (two queries; new tracks flushed at once).

    A client id names its (camera, id) track. Otherwise a located detection joins the
    nearest server track of its class seen within the gates and not already taken by
    another detection of the batch; an unlocated one without an id gets no track.
    `episodes`, when given, receives the open alarms of the named and new tracks (read
    with the named tracks in the same query), for `RuleState`."""
    ids = sorted({w.client_id for w in wants if w.client_id is not None})
    named: dict[str | None, Track] = {}
    if ids:
        rows = session.execute(
            select(Track, Alarm)
            .outerjoin(Alarm, and_(Alarm.track_id == Track.id, Alarm.ended_at.is_(None)))
            .where(Track.camera_id == camera_id, Track.client_track_id.in_(ids))
            .order_by(Track.id, Alarm.id)  # one lock order for every process
            .with_for_update(of=Track)
        )
        for tr, alarm in rows:
            named[tr.client_track_id] = tr
            found = episodes.setdefault(tr.id, []) if episodes is not None else []
            if alarm is not None:
                found.append(alarm)
    pool: list[Track] = []
    if site is not None and any(w.client_id is None and w.lonlat for w in wants):
        pool = list(
            session.scalars(
                select(Track).where(
                    Track.camera_id == camera_id,
                    Track.client_track_id.is_(None),
                    Track.last_seen_at >= t - timedelta(seconds=rules.gate_s),
                    Track.last_latitude.is_not(None),
                )
            )
        )
    out: list[Track | None] = []
    taken: set[int] = set()
    for w in wants:
        if w.client_id is not None:
            if w.client_id not in named:
                named[w.client_id] = _new_track(session, camera_id, w.cls, w.client_id, t)
            out.append(named[w.client_id])
            continue
        if w.lonlat is None or site is None:
            out.append(None)
            continue
        best = _nearest(
            site, [c for c in pool if c.cls == w.cls and id(c) not in taken], w.lonlat, rules.gate_m
        )
        if best is None:
            best = _new_track(session, camera_id, w.cls, None, t)
        taken.add(id(best))
        out.append(best)
    fresh = [tr for tr in out if tr is not None and tr.id is None]
    session.flush()
    if episodes is not None:
        for tr in fresh:
            episodes[tr.id] = []  # a new track has no alarm yet
    return out


def _nearest(
    site: Site, cands: list[Track], lonlat: tuple[float, float], gate_m: float
) -> Track | None:
    """The candidate nearest the point within the gate."""
    if not cands:
        return None
    e0, n0 = site.frame.lonlat_to_enu([lonlat[0]], [lonlat[1]])
    e, n = site.frame.lonlat_to_enu(
        [c.last_longitude for c in cands], [c.last_latitude for c in cands]
    )
    d = [math.hypot(ce - e0[0], cn - n0[0]) for ce, cn in zip(e, n, strict=True)]
    k = min(range(len(cands)), key=d.__getitem__)
    return cands[k] if d[k] <= gate_m else None


def _new_track(
    session: Session, camera_id: int, cls: str, client_id: str | None, t: datetime
) -> Track:
    """A fresh track (flushed with the batch)."""
    tr = Track(
        camera_id=camera_id,
        client_track_id=client_id,
        cls=cls,
        first_seen_at=t,
        last_seen_at=t,
        detection_count=0,
        streak_count=0,
        last_latitude=None,
        last_longitude=None,
        streak_key=None,
        streak_started_at=None,
    )
    session.add(tr)
    return tr


class RuleState:
    """What the rules need across one batch: open episodes of its tracks, mine settings."""

    def __init__(
        self,
        session: Session,
        tracks: list[Track | None],
        rules: Rules,
        mine_rules: dict[int, tuple[int | None, float | None]] | None = None,
        known: dict[int, list[Alarm]] | None = None,
    ) -> None:
        self.session = session
        self.rules = rules
        self.mine_rules = mine_rules  # each mine's own (inertia, dwell), when known
        ids = sorted({tr.id for tr in tracks if tr is not None})
        known = known or {}
        self.episodes: dict[int, list[Alarm]] = {i: list(known.get(i, [])) for i in ids}
        rest = [i for i in ids if i not in known]  # tracks whose open alarms are not read
        if rest:
            for a in session.scalars(
                select(Alarm).where(Alarm.track_id.in_(rest), Alarm.ended_at.is_(None))
            ):
                self.episodes[a.track_id].append(a)
        self._mines: dict[int, tuple[int, float]] = {}

    def thresholds(self, mine_id: int | None) -> tuple[int, float]:
        """(inertia, min_dwell_s): the mine's own when set."""
        if mine_id is None:
            return self.rules.inertia, self.rules.min_dwell_s
        if mine_id not in self._mines:
            if self.mine_rules is not None and mine_id in self.mine_rules:
                own_inertia, own_dwell = self.mine_rules[mine_id]
            else:
                m = self.session.get(Mine, mine_id)
                own_inertia = m.alarm_inertia if m else None
                own_dwell = m.alarm_min_dwell_s if m else None
            inertia = own_inertia if own_inertia is not None else self.rules.inertia
            dwell = own_dwell if own_dwell is not None else self.rules.min_dwell_s
            self._mines[mine_id] = (inertia, dwell)
        return self._mines[mine_id]


def _end(session: Session, alarm: Alarm, at: datetime, reason: str) -> None:
    """End an episode and announce it."""
    alarm.ended_at = at
    alarm.end_reason = reason
    audit.record(session, SYSTEM, "alarm.episode_end", "alarm", alarm.id, {"reason": reason})
    events.publish(session, "alarm.updated", alarm_event(alarm))
    outbox.alarm_event(session, "alarm.updated", alarm)


_SWEPT = {"at": -1e9}
SWEEP_EVERY_S = 5.0


def end_stale(session: Session, now: datetime, timeout_s: float) -> int:
    """End every episode unseen for the timeout. Run with batches, at most every 5 s per
    process (a track's own stale episode is also ended when it is seen again)."""
    if time.monotonic() - _SWEPT["at"] < SWEEP_EVERY_S:
        return 0
    _SWEPT["at"] = time.monotonic()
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


def apply(st: RuleState, track: Track, det: DetRow) -> Alarm | None:
    """Update the track with a detection; open or update an alarm. Returns the alarm the
    detection belongs to, if any."""
    session, rules = st.session, st.rules
    t = det.captured_at
    if t >= track.last_seen_at or track.detection_count == 0:
        track.last_seen_at = t
        if det.latitude is not None:
            track.last_latitude, track.last_longitude = det.latitude, det.longitude
    track.detection_count += 1
    episodes = st.episodes.setdefault(track.id, [])
    for a in episodes:
        if (t - a.last_seen_at).total_seconds() > rules.episode_timeout_s:
            _end(session, a, a.last_seen_at + timedelta(seconds=rules.episode_timeout_s), "unseen")
    episodes[:] = [a for a in episodes if a.ended_at is None]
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
        outbox.alarm_event(session, "alarm.updated", current, force=False)
        return current
    inertia, dwell = st.thresholds(det.mine_id)
    held = (t - (track.streak_started_at or t)).total_seconds()
    if track.streak_count < inertia or held < dwell:
        return None
    alarm = _open(session, track, det, rules)
    episodes.append(alarm)
    return alarm


def _update(a: Alarm, det: DetRow) -> None:
    """Fold a detection into its alarm."""
    if det.captured_at >= a.last_seen_at:
        a.last_seen_at = det.captured_at
        a.latitude, a.longitude = det.latitude, det.longitude  # type: ignore[assignment]
        a.uncertainty = det.uncertainty
    a.detection_count += 1
    if det.distance_m is not None and det.distance_m > 0:
        a.max_distance_outside_m = max(a.max_distance_outside_m or 0.0, det.distance_m)


def _open(session: Session, track: Track, det: DetRow, rules: Rules) -> Alarm:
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
        )
        .values(alarm_id=a.id)
    )
    det.alarm_id = a.id
    insert_rows(session, [det])  # the opening detection, now, to name it
    a.opening_detection_id = det.id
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
    outbox.alarm_event(session, "alarm.raised", a)
    return a
