"""Incidents in the alarm flow: an opened episode joins or opens one, an updated episode
may escalate it, the last ended episode ends it (app/rules/incidents.py decides)."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm, Incident
from app.rules import incidents as rule
from app.rules.kinds import AlarmStatus, Level
from app.services.announce import IncidentChange, incident_changed, incident_event

STATE_FIELDS = tuple(
    f for f in rule.IncidentState.__dataclass_fields__ if f not in ("id", "track_ids", "camera_ids")
)


@dataclass
class Pending:
    """Incident announcements kept until the batch's alarms are announced."""

    items: list[tuple[Incident, IncidentChange, dict[str, Any], dict[str, Any]]] = field(
        default_factory=list
    )

    def keep(self, inc: Incident, change: IncidentChange, details: dict[str, Any]) -> None:
        """Keep an announcement of the incident as it stands now."""
        self.items.append((inc, change, incident_event(inc), details))

    def announce(self, session: Session) -> None:
        """Make the kept announcements, in order."""
        for inc, change, taken, details in self.items:
            incident_changed(session, inc, change, details=details, taken=taken)
        self.items.clear()


def facts(a: Alarm, at: datetime | None = None) -> rule.EpisodeFacts:
    """The rule's view of an alarm episode."""
    return rule.EpisodeFacts(
        a.kind,
        a.mine_id,
        a.zone_id,
        a.camera_id,
        a.track_id,
        at or a.last_seen_at,
        a.max_distance_outside_m,
    )


def state_of(inc: Incident) -> rule.IncidentState:
    """The rule's view of an incident row."""
    return rule.IncidentState(
        id=inc.id,
        track_ids=tuple(inc.track_ids or ()),
        camera_ids=tuple(inc.camera_ids or ()),
        **{f: getattr(inc, f) for f in STATE_FIELDS},
    )


def _store(inc: Incident, s: rule.IncidentState) -> None:
    """Copy the rule's incident onto the row."""
    for f in STATE_FIELDS:
        setattr(inc, f, getattr(s, f))
    inc.track_ids, inc.camera_ids = list(s.track_ids), list(s.camera_ids)


def _candidates(session: Session, ep: rule.EpisodeFacts, gap_s: float) -> list[Incident]:
    """Unresolved incidents of the episode's family, mine and zone, ongoing or recent."""
    q = select(Incident).where(
        Incident.status != AlarmStatus.RESOLVED.value,
        Incident.family == rule.family(ep.kind),
        Incident.mine_id.is_(None) if ep.mine_id is None else Incident.mine_id == ep.mine_id,
        Incident.zone_id.is_(None) if ep.zone_id is None else Incident.zone_id == ep.zone_id,
        or_(
            Incident.ended_at.is_(None),
            Incident.last_seen_at >= ep.at - timedelta(seconds=gap_s),
        ),
    )
    return list(session.scalars(q))


def _violating(kind: str) -> bool:
    return rule.level_of(kind) == Level.VIOLATION


def _new(session: Session, a: Alarm, since: datetime, pending: Pending) -> Incident:
    """A new incident for the alarm (it alerts when it is a violation)."""
    inc = Incident(
        kind=a.kind,
        kinds=[a.kind],
        opened_at=a.opened_at,
        episode_count=0,
        detection_count=0,
        time_outside_s=0.0,
        note="",
        latitude=a.latitude,
        longitude=a.longitude,
    )
    out = rule.opened(0, facts(a))
    _store(inc, out.incident)
    session.add(inc)
    session.flush()
    _add(inc, a, since)
    change = IncidentChange.RAISED if out.alert else IncidentChange.UPDATED
    pending.keep(inc, change, {"alarm_id": a.id, "kind": a.kind})
    return inc


def _add(inc: Incident, a: Alarm, since: datetime) -> None:
    """Count the alarm in the incident (its time outside from the streak's start)."""
    inc.ended_at = None
    inc.episode_count += 1
    inc.detection_count += a.detection_count
    if _violating(a.kind):
        inc.time_outside_s += max(0.0, (a.last_seen_at - since).total_seconds())
    inc.latitude, inc.longitude = a.latitude, a.longitude
    a.incident_id = inc.id


def join(
    session: Session,
    a: Alarm,
    settings: rule.Settings,
    pending: Pending,
    since: datetime | None = None,
) -> Incident:
    """Put a just-opened alarm (its streak held since `since`) into its incident, a new one
    if none fits."""
    since = since or a.opened_at
    ep = facts(a, a.opened_at)
    rows = {i.id: i for i in _candidates(session, ep, settings.gap_s)}
    target = rule.place([state_of(i) for i in rows.values()], ep, settings)
    if target is None:
        return _new(session, a, since, pending)
    inc = rows[target.id]
    out = rule.seen(target, facts(a), settings)
    if out.escalated and inc.status == AlarmStatus.ACKNOWLEDGED:
        inc.acknowledged_by = inc.acknowledged_at = None
    _store(inc, out.incident)
    change = IncidentChange.ESCALATED if out.alert else IncidentChange.UPDATED
    if _violating(a.kind) or inc.kind == a.kind:
        inc.kind = a.kind
    if a.kind not in inc.kinds:
        inc.kinds = [*inc.kinds, a.kind]
    _add(inc, a, since)
    pending.keep(inc, change, {"alarm_id": a.id, "kind": a.kind})
    return inc


def seen(
    session: Session,
    a: Alarm,
    before: datetime,
    settings: rule.Settings,
    pending: Pending,
) -> None:
    """An alarm of an incident took one more detection (it was last seen at `before`)."""
    inc = session.get(Incident, a.incident_id) if a.incident_id else None
    if inc is None:
        return
    out = rule.seen(state_of(inc), facts(a), settings)
    if out.escalated and inc.status == AlarmStatus.RESOLVED:
        # decided already, and now worse: the episode goes on in a new incident, which alerts
        _new(session, a, a.opened_at, pending)
        return
    if out.escalated and inc.status == AlarmStatus.ACKNOWLEDGED:
        # back to open: what was acknowledged is not what is happening now (audited before)
        inc.acknowledged_by = inc.acknowledged_at = None
    _store(inc, out.incident)
    inc.detection_count += 1
    if a.last_seen_at > before and _violating(a.kind):
        inc.time_outside_s += (a.last_seen_at - before).total_seconds()
    if a.last_seen_at >= inc.last_seen_at:
        inc.latitude, inc.longitude = a.latitude, a.longitude
    if out.escalated:
        pending.keep(inc, IncidentChange.ESCALATED, {"alarm_id": a.id, "kind": a.kind})


def ended(session: Session, a: Alarm, pending: Pending | None = None) -> None:
    """An alarm episode ended: its incident ends when no other episode of it lasts."""
    inc = session.get(Incident, a.incident_id) if a.incident_id else None
    if inc is None or inc.ended_at is not None:
        return
    stored = session.scalars(
        select(Alarm).where(Alarm.incident_id == inc.id, Alarm.ended_at.is_(None))
    )
    # and the alarms of this unit of work not flushed yet (one opened in this batch)
    held = (o for o in session.identity_map.values() if isinstance(o, Alarm))
    others = [o for o in (*stored, *held) if o.incident_id == inc.id and o is not a]
    if any(o.ended_at is None for o in others):
        return
    # the latest end of its episodes (the stale sweep ends them in no particular order)
    ends = [o.ended_at for o in (*others, a) if o.ended_at is not None]
    inc.ended_at = max(ends) if ends else a.ended_at
    details = {"alarm_id": a.id, "reason": a.end_reason}
    if pending is None:
        incident_changed(session, inc, IncidentChange.ENDED, details=details)
    else:
        pending.keep(inc, IncidentChange.ENDED, details)
