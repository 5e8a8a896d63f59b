"""Apply the alarm rule to a batch: load the tracks' episodes, ask `app.rules.episodes`,
persist what it decided and announce it (DESIGN.md §1, §6).

The decision itself (streak, inertia, dwell, episode end) lives in app/rules/episodes.py;
this module only moves state between the database rows and the rule's plain values.
Announcements are kept until the batch's detection rows are stored (an opened alarm names
its opening detection) and then made in the order the rule decided them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import Track
from app.db.frame_models import Frame
from app.db.models import Mine
from app.rules import incidents as incident_rule
from app.rules.episodes import (
    Decision,
    Episode,
    Settings,
    TrackState,
    decide,
    fold,
    seen,
    timed_out,
)
from app.rules.kinds import AlarmKind, AlarmStatus
from app.services import incidents
from app.services.announce import Change, Snapshot, alarm_changed, snapshot
from app.services.detections import DetRow, link_streak
from app.services.frames import nearest_frame


@dataclass(frozen=True)
class Rules:
    """Global rule settings: the episode rule's, how far back evidence frames are sought, and
    how episodes group into incidents."""

    episode: Settings = field(default_factory=Settings)
    evidence_window_s: float = 30.0
    incident: incident_rule.Settings = field(default_factory=incident_rule.Settings)


@dataclass
class _Pending:
    """An announcement kept until the batch's rows are stored."""

    alarm: Alarm
    change: Change
    taken: Snapshot
    details: dict[str, Any] = field(default_factory=dict)
    opening: DetRow | None = None


class RuleState:
    """What the rule needs across one batch: open episodes of its tracks, mine settings,
    and the announcements to make once the batch is stored."""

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
        self._mines: dict[int, Settings] = {}
        self.pending: list[_Pending] = []
        self.incidents = incidents.Pending()

    def settings(self, mine_id: int | None) -> Settings:
        """The rule's settings for a detection of this mine (the mine's own win)."""
        base = self.rules.episode
        if mine_id is None:
            return base
        if mine_id not in self._mines:
            if self.mine_rules is not None and mine_id in self.mine_rules:
                own = self.mine_rules[mine_id]
            else:
                m = self.session.get(Mine, mine_id)
                own = (m.alarm_inertia, m.alarm_min_dwell_s) if m else (None, None)
            self._mines[mine_id] = base.for_mine(*own)
        return self._mines[mine_id]

    def keep(
        self,
        alarm: Alarm,
        change: Change,
        details: dict[str, Any] | None = None,
        opening: DetRow | None = None,
    ) -> None:
        """Keep an announcement of the alarm as it stands now, to make after the batch."""
        taken = snapshot(self.session, alarm)
        self.pending.append(_Pending(alarm, change, taken, details or {}, opening))

    def announce(self) -> None:
        """Make the kept announcements (after the batch's detection rows are stored)."""
        for p in self.pending:
            if p.opening is not None:
                p.alarm.opening_detection_id = p.opening.id
                p.details["detection_id"] = p.opening.id
            alarm_changed(self.session, p.alarm, p.change, details=p.details, taken=p.taken)
        self.pending.clear()
        self.incidents.announce(self.session)


TRACK_FIELDS = tuple(TrackState.__dataclass_fields__)
EPISODE_FIELDS = tuple(
    f for f in Episode.__dataclass_fields__ if f not in ("id", "kind", "mine_id", "zone_id")
)


def _state(tr: Track) -> TrackState:
    """The rule's view of a track row."""
    return TrackState(**{f: getattr(tr, f) for f in TRACK_FIELDS})


def _episode(a: Alarm) -> Episode:
    """The rule's view of an alarm row."""
    return Episode(**{f: getattr(a, f) for f in Episode.__dataclass_fields__})


def _store(row: Any, values: Any, names: tuple[str, ...]) -> None:
    """Copy the named fields of the rule's value onto the row."""
    for n in names:
        setattr(row, n, getattr(values, n))


def end(session: Session, alarm: Alarm, at: datetime, reason: str) -> None:
    """End an episode and announce it (and its incident's end, if it was the last) at once."""
    alarm.ended_at, alarm.end_reason = at, reason
    alarm_changed(session, alarm, Change.ENDED, details={"reason": reason})
    incidents.ended(session, alarm)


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
        session.scalars(
            select(Alarm).where(
                Alarm.ended_at.is_(None),
                Alarm.last_seen_at < cutoff,
                # a camera_fault lasts until the camera checks say it is over
                Alarm.kind != AlarmKind.CAMERA_FAULT.value,
            )
        )
    )
    for a in stale:
        gone = timed_out(a.last_seen_at, now, timeout_s)
        if gone is not None:
            end(session, a, gone.at, gone.reason)
    return len(stale)


def seen_by(track: Track, det: DetRow) -> None:
    """Note a detection on a track whose alarm rule runs on another (its site track's lead)."""
    _store(track, seen(_state(track), det), TRACK_FIELDS)


def apply(st: RuleState, track: Track, det: DetRow) -> Alarm | None:
    """Run the rule on one detection of the track and carry out its decision. Returns the
    alarm the detection belongs to, if any."""
    episodes = st.episodes.setdefault(track.id, [])
    d: Decision = decide(
        _state(track), [_episode(a) for a in episodes], det, st.settings(det.mine_id)
    )
    _store(track, d.track, TRACK_FIELDS)
    by_id = {a.id: a for a in episodes}
    for e in d.ends:
        a = by_id[e.episode_id]
        a.ended_at, a.end_reason = e.at, e.reason
        st.keep(a, Change.ENDED, {"reason": e.reason})
    episodes[:] = [a for a in episodes if a.ended_at is None]
    current: Alarm | None = None
    if d.update is not None:
        current = by_id[d.update]
        before = current.last_seen_at
        _store(current, fold(_episode(current), det), EPISODE_FIELDS)
        st.keep(current, Change.UPDATED)
        incidents.seen(st.session, current, before, st.rules.incident, st.incidents)
    elif d.open is not None:
        current = _open(st, track, det, d.open.streak_started_at)
        episodes.append(current)
    # after the opening: an episode replaced by the next of its incident does not end it
    for e in d.ends:
        incidents.ended(st.session, by_id[e.episode_id], st.incidents)
    return current


def _open(st: RuleState, track: Track, det: DetRow, since: datetime) -> Alarm:
    """Open an alarm for the streak, link its stored detections, keep evidence."""
    session = st.session
    frame = session.get(Frame, det.frame_id) if det.frame_id else None
    frame = frame or nearest_frame(
        session, det.camera_id, det.captured_at, st.rules.evidence_window_s
    )
    if frame is not None:
        frame.is_evidence = True
    a = Alarm(
        kind=det.relation,
        status=AlarmStatus.OPEN.value,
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
    linked = link_streak(session, track.id, a.id, det.relation, det.mine_id, det.zone_id, since)
    a.detection_count = linked
    _store(a, fold(_episode(a), det), EPISODE_FIELDS)
    details = {"kind": a.kind, "mine_id": a.mine_id, "zone_id": a.zone_id}
    incidents.join(session, a, st.rules.incident, st.incidents, since)  # announced after it
    st.keep(a, Change.RAISED, details, opening=det)  # which names its incident
    return a
