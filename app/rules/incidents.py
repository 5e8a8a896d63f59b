"""Incidents: alarm episodes grouped into what a supervisor handles once (DESIGN.md §9).

- An episode joins an incident of the same family (near_boundary and cross_border are one
  family, "boundary"; every other kind is its own), the same mine and zone, that is not
  resolved, and is of the same track or was last seen within `gap_s` of the episode (a
  mine-less episode, illegal mining, also needs the same camera). The incident of the same
  track wins, then the one seen last. Otherwise the episode opens a new incident.
- `near_boundary` is a warning level inside an incident; every other kind is a violation.
  An incident alerts (needs a supervisor) when it opens at violation level, and again
  when it escalates: from warning to violation, or when its furthest distance outside
  grows `escalate_m` beyond the distance at its last alert. An escalation puts an
  acknowledged incident back to open. New episodes that do not escalate do not alert.
- An incident is ongoing while any of its episodes lasts, ended when the last one ends.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from datetime import datetime

from app.rules.kinds import AlarmKind, AlarmStatus, Level

BOUNDARY = "boundary"


@dataclass(frozen=True)
class Settings:
    """How episodes group and when an incident alerts again."""

    gap_s: float = 900.0
    escalate_m: float = 50.0


def family(kind: str) -> str:
    """The family of an alarm kind: near and cross border are one."""
    return BOUNDARY if kind in (AlarmKind.NEAR_BOUNDARY, AlarmKind.CROSS_BORDER) else kind


def level_of(kind: str) -> Level:
    """An alarm kind's level inside an incident."""
    return Level.WARNING if kind == AlarmKind.NEAR_BOUNDARY else Level.VIOLATION


@dataclass(frozen=True)
class EpisodeFacts:
    """What the rule reads of an alarm episode."""

    kind: str
    mine_id: int | None
    zone_id: int | None
    camera_id: int
    track_id: int
    at: datetime  # when it was seen (opened, or last seen for an update)
    distance_m: float | None  # furthest outside so far (positive outside), if known


@dataclass(frozen=True)
class IncidentState:
    """What the rule keeps of an incident."""

    id: int
    family: str
    mine_id: int | None
    zone_id: int | None
    status: str
    level: str
    track_ids: tuple[int, ...]
    camera_ids: tuple[int, ...]
    last_seen_at: datetime
    max_distance_outside_m: float | None = None
    alerted_level: str | None = None  # level at the last alert; None: never alerted
    alerted_distance_m: float | None = None


def place(
    incidents: list[IncidentState], ep: EpisodeFacts, settings: Settings
) -> IncidentState | None:
    """The incident the episode joins, or None when it opens a new one."""
    fam = family(ep.kind)

    def fits(inc: IncidentState) -> bool:
        if inc.status == AlarmStatus.RESOLVED or inc.family != fam:
            return False
        if (inc.mine_id, inc.zone_id) != (ep.mine_id, ep.zone_id):
            return False
        if ep.track_id in inc.track_ids:
            return True
        if ep.mine_id is None and ep.zone_id is None and ep.camera_id not in inc.camera_ids:
            return False
        return abs((ep.at - inc.last_seen_at).total_seconds()) <= settings.gap_s

    fitting = [i for i in incidents if fits(i)]
    if not fitting:
        return None
    return max(fitting, key=lambda i: (ep.track_id in i.track_ids, i.last_seen_at, i.id))


@dataclass(frozen=True)
class Outcome:
    """The incident after an episode joined or changed, and whether it alerts."""

    incident: IncidentState
    alert: bool  # raise (new) or escalate (existing): a supervisor is told
    escalated: bool  # an existing incident got worse


def opened(id_: int, ep: EpisodeFacts) -> Outcome:
    """A new incident for the episode: it alerts when it is a violation."""
    lvl = level_of(ep.kind)
    alerting = lvl == Level.VIOLATION
    d = ep.distance_m if ep.distance_m is not None and ep.distance_m > 0 else None
    inc = IncidentState(
        id=id_,
        family=family(ep.kind),
        mine_id=ep.mine_id,
        zone_id=ep.zone_id,
        status=AlarmStatus.OPEN.value,
        level=lvl.value,
        track_ids=(ep.track_id,),
        camera_ids=(ep.camera_id,),
        last_seen_at=ep.at,
        max_distance_outside_m=d,
        alerted_level=lvl.value if alerting else None,
        alerted_distance_m=(d or 0.0) if alerting else None,
    )
    return Outcome(inc, alerting, False)


def seen(inc: IncidentState, ep: EpisodeFacts, settings: Settings) -> Outcome:
    """The incident with an episode of it seen (joined or updated): level, distance,
    members, and whether that escalates it."""
    lvl = Level.VIOLATION if level_of(ep.kind) == Level.VIOLATION else Level(inc.level)
    d = inc.max_distance_outside_m
    if ep.distance_m is not None and ep.distance_m > 0:
        d = max(d or 0.0, ep.distance_m)
    new = replace(
        inc,
        level=lvl.value,
        track_ids=inc.track_ids if ep.track_id in inc.track_ids else (*inc.track_ids, ep.track_id),
        camera_ids=(
            inc.camera_ids if ep.camera_id in inc.camera_ids else (*inc.camera_ids, ep.camera_id)
        ),
        last_seen_at=max(inc.last_seen_at, ep.at),
        max_distance_outside_m=d,
    )
    if lvl != Level.VIOLATION:
        return Outcome(new, False, False)
    if inc.alerted_level != Level.VIOLATION:
        worse = True  # warning → violation (or never alerted)
    else:
        worse = (d or 0.0) >= (inc.alerted_distance_m or 0.0) + settings.escalate_m
    if not worse:
        return Outcome(new, False, False)
    status = AlarmStatus.OPEN.value if inc.status == AlarmStatus.ACKNOWLEDGED else inc.status
    new = replace(new, status=status, alerted_level=lvl.value, alerted_distance_m=d or 0.0)
    return Outcome(new, True, True)


def needs_action(status: str, level: str) -> bool:
    """Whether an incident waits for a supervisor: an open violation."""
    return status == AlarmStatus.OPEN and level == Level.VIOLATION
