"""The Atom feed (RFC 4287) of CAP 1.2 alerts for the unresolved incidents (and the Cancel
of those resolved in the last 24 h), and one incident's alert: the incidents, their mines,
zones and episodes loaded in a few queries."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from datetime import UTC, datetime, timedelta
from zoneinfo import ZoneInfo

from sqlalchemy import and_, or_, select
from sqlalchemy.orm import Session

from app import __version__
from app.db.alarm_models import Alarm, Incident
from app.db.models import Mine, RestrictedZone
from app.rules.kinds import AlarmStatus
from app.services import cap, cap_area
from app.services.incident_workflow import get_incident
from app.services.xml_chars import xml_safe

ATOM_NS = "http://www.w3.org/2005/Atom"
ATOM_TYPE = "application/atom+xml"
FEED_MAX = 500  # incidents in the feed at most, the newest
CANCEL_KEPT = timedelta(hours=24)  # a resolved incident stays in the feed as a Cancel


def origin(base_url: str, key: str | None, time_zone: str | None) -> cap.Origin:
    """Where the messages come from: the public URL, the caller's query key, the site zone."""
    return cap.Origin(base_url.rstrip("/"), key or None, ZoneInfo(time_zone) if time_zone else UTC)


def _facts(session: Session, incidents: list[Incident]) -> list[cap_area.Facts]:
    """The incidents with their mines, zones and alarm episodes (three queries)."""
    ids = [i.id for i in incidents]
    alarms: dict[int, list[Alarm]] = {i: [] for i in ids}
    if ids:
        for a in session.scalars(select(Alarm).where(Alarm.incident_id.in_(ids))):
            alarms[a.incident_id or 0].append(a)
    mine_ids = {i.mine_id for i in incidents if i.mine_id is not None}
    zone_ids = {i.zone_id for i in incidents if i.zone_id is not None}
    mines = {m.id: m for m in session.scalars(select(Mine).where(Mine.id.in_(mine_ids)))}
    zones = {
        z.id: z
        for z in session.scalars(select(RestrictedZone).where(RestrictedZone.id.in_(zone_ids)))
    }
    return [
        cap_area.Facts(
            i,
            mines.get(i.mine_id) if i.mine_id else None,
            zones.get(i.zone_id) if i.zone_id else None,
            alarms[i.id],
        )
        for i in incidents
    ]


def in_feed(session: Session, now: datetime | None = None) -> list[Incident]:
    """The incidents not resolved (open or acknowledged) and those resolved within
    CANCEL_KEPT (their Cancel, the all-clear for feed-only clients), newest first."""
    since = (now or datetime.now(UTC)) - CANCEL_KEPT
    resolved = Incident.status == AlarmStatus.RESOLVED.value
    stmt = select(Incident).where(
        or_(
            ~resolved,
            and_(resolved, Incident.resolved_at.is_not(None), Incident.resolved_at >= since),
        )
    )
    return list(session.scalars(stmt.order_by(Incident.id.desc()).limit(FEED_MAX)))


def alert(session: Session, incident_id: int, o: cap.Origin) -> bytes:
    """One incident's CAP message as it stands now (a Cancel once resolved); 404 if none."""
    (f,) = _facts(session, [get_incident(session, incident_id)])
    return cap.document(f, o)


def _atom_time(t: datetime) -> str:
    """An RFC 3339 time in UTC."""
    return t.astimezone(UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _el(parent: ET.Element | None, tag: str, text: str | None = None, **attrs: str) -> ET.Element:
    attrs = {k: xml_safe(v) for k, v in attrs.items()}  # what XML 1.0 cannot hold, left out
    e = ET.Element(tag, attrs) if parent is None else ET.SubElement(parent, tag, attrs)
    if text is not None:
        e.text = xml_safe(text)
    return e


def _entry(feed: ET.Element, f: cap_area.Facts, o: cap.Origin) -> datetime:
    """One incident's entry; its updated time."""
    inc = f.inc
    updated = max(inc.updated_at, inc.opened_at)  # the content changes with every sighting
    msg = cap.alert(f, o)
    en = msg.findall("info")[-1]
    entry = _el(feed, "entry")
    _el(entry, "id", f"{o.base_url}/api/v1/alerts/{inc.id}.cap")
    _el(entry, "title", en.findtext("headline"))
    _el(entry, "updated", _atom_time(updated))
    _el(entry, "published", _atom_time(inc.opened_at))
    _el(entry, "link", rel="alternate", type=cap.CAP_TYPE, href=o.link(f"/alerts/{inc.id}.cap"))
    _el(entry, "link", rel="related", type="text/html", href=o.dashboard(inc.id))
    _el(entry, "category", term=inc.kind, label=en.findtext("event") or "")
    _el(entry, "summary", en.findtext("description"))
    _el(entry, "content", type=cap.CAP_TYPE).append(msg)
    return updated


def feed(session: Session, o: cap.Origin) -> bytes:
    """The Atom feed of the unresolved and lately resolved incidents' CAP messages, newest
    incident first."""
    root = _el(None, "feed", xmlns=ATOM_NS)  # the default namespace, declared as is
    _el(root, "id", f"{o.base_url}/api/v1/alerts.cap")
    _el(root, "title", f"PitWatch incidents ({o.host}): CAP 1.2 alerts")
    _el(
        root,
        "subtitle",
        "Open and acknowledged incidents of illegal and cross-border mining, and the "
        "Cancel of those resolved in the last 24 hours",
    )
    updated = _el(root, "updated")
    author = _el(root, "author")
    _el(author, "name", f"PitWatch ({o.host})")
    _el(author, "uri", o.base_url)
    _el(root, "link", rel="self", type=ATOM_TYPE, href=o.link("/alerts.cap"))
    _el(root, "generator", "PitWatch", version=__version__)
    times = [_entry(root, f, o) for f in _facts(session, in_feed(session))]
    updated.text = _atom_time(max(times, default=datetime.now(UTC)))
    return cap.xml_bytes(root)
