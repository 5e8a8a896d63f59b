"""When an alarm opens, lasts and ends (DESIGN.md §6), as a function of plain values.

- A track's streak counts consecutive detections with the same alarming (kind, mine,
  zone). An alarm opens when the streak reaches `inertia` detections held for
  `min_dwell_s` seconds (the mine's own settings win over the global ones); `uncertain`,
  `unlocated` and any other relation break the streak.
- One alarm per (track, kind, mine, zone) episode: while it lasts each new detection
  updates it. It ends when the track shows a certain, different relation (back inside,
  for instance) or has not been seen for `episode_timeout_s`.
- Time is the detections' capture time, never the server clock. A detection older than
  what the track has seen (out of order, or after a skewed clock ran ahead) still counts
  in the streak and the episode, but moves neither the track's nor the alarm's
  `last_seen_at` and position; the dwell is measured from the streak's first detection,
  so a streak whose later detections are older than its first never satisfies a positive
  dwell. Equal timestamps are in order.

`decide` takes the track's state, its open episodes and one new detection, and returns the
new state and the transitions for the caller to carry out (end, update, open); `fold` is
what an update does to an episode.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from datetime import datetime, timedelta
from typing import Any, Protocol

from app.rules.kinds import ALARMING, DetectionStatus, EndReason, Relation


@dataclass(frozen=True)
class Settings:
    """The rule's thresholds (global defaults; `for_mine` applies a mine's own)."""

    inertia: int = 3
    min_dwell_s: float = 10.0
    episode_timeout_s: float = 300.0

    def for_mine(self, inertia: int | None, min_dwell_s: float | None) -> Settings:
        """These settings with a mine's own inertia and dwell where it sets them."""
        return replace(
            self,
            inertia=self.inertia if inertia is None else inertia,
            min_dwell_s=self.min_dwell_s if min_dwell_s is None else min_dwell_s,
        )


class Observed(Protocol):
    """What the rule reads of one detection (a detection row satisfies it)."""

    captured_at: datetime
    status: str
    relation: str
    mine_id: int | None
    zone_id: int | None
    latitude: float | None
    longitude: float | None
    uncertainty: dict[str, Any] | None
    distance_m: float | None  # signed distance to the deciding boundary, positive outside


@dataclass(frozen=True)
class TrackState:
    """What the rule keeps of an equipment track."""

    last_seen_at: datetime
    detection_count: int = 0
    last_latitude: float | None = None
    last_longitude: float | None = None
    streak_key: str | None = None
    streak_count: int = 0
    streak_started_at: datetime | None = None


@dataclass(frozen=True)
class Episode:
    """An open alarm episode of the track, as the rule sees it."""

    id: int
    kind: str
    mine_id: int | None
    zone_id: int | None
    last_seen_at: datetime
    detection_count: int = 0
    latitude: float | None = None
    longitude: float | None = None
    uncertainty: dict[str, Any] | None = None
    max_distance_outside_m: float | None = None

    @property
    def key(self) -> tuple[str, int | None, int | None]:
        """What makes it one episode: (kind, mine, zone)."""
        return self.kind, self.mine_id, self.zone_id


@dataclass(frozen=True)
class End:
    """End the episode at `at` for `reason` (an EndReason or the relation that replaced it)."""

    episode_id: int
    at: datetime
    reason: str


@dataclass(frozen=True)
class Open:
    """Open an alarm for the streak; its earlier detections are those since `streak_started_at`."""

    kind: str
    mine_id: int | None
    zone_id: int | None
    streak_started_at: datetime


@dataclass(frozen=True)
class Decision:
    """The track's new state and the transitions to carry out, in order: ends, then the
    update of the detection's current episode or the opening of a new one (never both)."""

    track: TrackState
    ends: tuple[End, ...] = ()
    update: int | None = None  # id of the episode the detection folds into
    open: Open | None = None


def streak_key(relation: str, mine_id: int | None, zone_id: int | None) -> str:
    """The streak identity of an alarming relation."""
    return f"{relation}:{mine_id or ''}:{zone_id or ''}"


def timed_out(last_seen_at: datetime, now: datetime, timeout_s: float) -> End | None:
    """Whether an episode last seen then has ended by `now`, and when it ended."""
    if (now - last_seen_at).total_seconds() > timeout_s:
        return End(0, last_seen_at + timedelta(seconds=timeout_s), EndReason.UNSEEN.value)
    return None


def seen(track: TrackState, det: Observed) -> TrackState:
    """The track with one more detection: newest time and position, count (no streak)."""
    t = det.captured_at
    newer = t >= track.last_seen_at or track.detection_count == 0
    moved = newer and det.latitude is not None
    return replace(
        track,
        last_seen_at=t if newer else track.last_seen_at,
        last_latitude=det.latitude if moved else track.last_latitude,
        last_longitude=det.longitude if moved else track.last_longitude,
        detection_count=track.detection_count + 1,
    )


def decide(
    track: TrackState, episodes: list[Episode], det: Observed, settings: Settings
) -> Decision:
    """Fold one detection into the track; what ends, what it updates, what opens."""
    t = det.captured_at
    state = seen(track, det)
    ends: list[End] = []
    live: list[Episode] = []
    for ep in episodes:
        gone = timed_out(ep.last_seen_at, t, settings.episode_timeout_s)
        if gone is not None:
            ends.append(replace(gone, episode_id=ep.id))
        else:
            live.append(ep)
    rel = det.relation
    if rel not in ALARMING:
        state = replace(state, streak_key=None, streak_count=0, streak_started_at=None)
        if det.status == DetectionStatus.LOCATED and rel != Relation.UNCERTAIN:
            inside = rel in (Relation.INSIDE, Relation.IGNORED)
            reason = EndReason.BACK_INSIDE.value if inside else rel
            ends.extend(End(ep.id, t, reason) for ep in live)
        return Decision(state, tuple(ends))
    key = streak_key(rel, det.mine_id, det.zone_id)
    if state.streak_key == key:
        state = replace(state, streak_count=state.streak_count + 1)
    else:
        state = replace(state, streak_key=key, streak_count=1, streak_started_at=t)
    mine = (rel, det.mine_id, det.zone_id)
    ends.extend(End(ep.id, t, rel) for ep in live if ep.key != mine)
    current = next((ep for ep in live if ep.key == mine), None)
    if current is not None:
        return Decision(state, tuple(ends), update=current.id)
    started = state.streak_started_at or t
    held = (t - started).total_seconds()
    if state.streak_count < settings.inertia or held < settings.min_dwell_s:
        return Decision(state, tuple(ends))
    return Decision(state, tuple(ends), open=Open(rel, det.mine_id, det.zone_id, started))


def fold(ep: Episode, det: Observed) -> Episode:
    """The episode with one more detection: newest position, count, furthest outside."""
    newer = det.captured_at >= ep.last_seen_at
    d = det.distance_m
    outside = ep.max_distance_outside_m
    if d is not None and d > 0:
        outside = max(outside or 0.0, d)
    return replace(
        ep,
        last_seen_at=det.captured_at if newer else ep.last_seen_at,
        latitude=det.latitude if newer else ep.latitude,
        longitude=det.longitude if newer else ep.longitude,
        uncertainty=det.uncertainty if newer else ep.uncertainty,
        detection_count=ep.detection_count + 1,
        max_distance_outside_m=outside,
    )
