"""CAP 1.2 alerts (OASIS Common Alerting Protocol) of incidents, and their Atom feed.

Every text is set through `xml.etree.ElementTree`, which escapes it; nothing is concatenated
into markup. The mapping of an incident onto a CAP message:

| CAP                      | from the incident                                                 |
|--------------------------|-------------------------------------------------------------------|
| identifier               | `pitwatch-<host>-incident-<id>-<epoch>`: opened_at for the Alert, |
|                          | updated_at for an Update or Cancel (a new one per version)        |
| sender                   | `pitwatch@<host of PITWATCH_PUBLIC_URL>` (else of the request)    |
| sent                     | opened_at (Alert), updated_at (Update, Cancel); site time zone    |
| status / scope           | Actual / Restricted (supervisors and authorised agencies)         |
| msgType                  | Alert; Update once it has changed since it opened (more episodes  |
|                          | or kinds, further out, acknowledged, ended); Cancel when resolved |
| references               | the Alert's `sender,identifier,sent` (Update, Cancel)             |
| incidents                | `pitwatch-<host>-incident-<id>`                                   |
| info (zh-CN and en-US)   | event, headline, description from the dashboard's catalogues      |
| category                 | Env (Infra for camera_fault)                                      |
| urgency/severity         | violation: Immediate/Severe; warning: Expected/Moderate;          |
|                          | camera_fault: Expected/Minor; Cancel: Past, responseType AllClear |
| certainty                | Observed when more than one camera saw it (fused), else Likely    |
| effective / expires      | opened_at / max(last_seen_at, updated_at) + 1 h                   |
| area                     | areaDesc mine (or zone) name; polygon per licence part (outer     |
|                          | ring, at most 500 points); circle = position, 2.45 sigma in km    |
|                          | (at least 1 m; none when the uncertainty is unknown)              |
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta, tzinfo
from typing import Any, TypeVar
from urllib.parse import urlencode, urlsplit

from app.db.alarm_models import Incident
from app.db.models import Mine, RestrictedZone
from app.rules.kinds import AlarmKind, AlarmStatus, Level
from app.services.alarm_sheet import Words
from app.services.announce import incident_event
from app.services.cap_area import Facts, cached_rings, cameras, radius_km
from app.services.mail_items import dashboard_link
from app.services.xml_chars import xml_safe

T = TypeVar("T")
CAP_NS = "urn:oasis:names:tc:emergency:cap:1.2"
CAP_TYPE = "application/cap+xml"
EXPIRES_AFTER = timedelta(hours=1)
LANGUAGES = (("zh-CN", "zh-CN"), ("en-US", "en"))  # CAP language, dashboard catalogue

# the CAP words of each language (the labels of kinds, levels and statuses come from the
# dashboard's catalogues, static/i18n)
TEXT = {
    "en": {
        "sender": "PitWatch mining surveillance ({host})",
        "headline": "{kind} at {where}",
        "what": "PitWatch incident {id}: {kind} ({level}) at {where}{licence}.",
        "licence": ", licence {no}",
        "outside": " Furthest {m:.0f} m outside the licence.",
        "seen": " Seen by camera(s) {cams} from {opened} to {last}: {episodes} episode(s), "
        "{detections} detection(s). Status: {status}.",
        "resolved": " Resolved as {disposition}.",
        "instruction": "Check the incident on the PitWatch dashboard; acknowledge or resolve it.",
        "nowhere": "{lat:.5f}, {lon:.5f}",
        "restriction": "PitWatch supervisors and authorised agencies only; not for broadcast",
    },
    "zh-CN": {
        "sender": "PitWatch 矿山监测（{host}）",
        "headline": "{where}：{kind}",
        "what": "PitWatch 事件 {id}：{where}{licence}发生{kind}（{level}）。",
        "licence": "（采矿许可证 {no}）",
        "outside": "最远越界 {m:.0f} 米。",
        "seen": "摄像机 {cams} 于 {opened} 至 {last} 发现：{episodes} 段告警，{detections} "
        "次检测。状态：{status}。",
        "resolved": "处置结论：{disposition}。",
        "instruction": "请在 PitWatch 监控台查看此事件并确认或处置。",
        "nowhere": "{lat:.5f}，{lon:.5f}",
    },
}


@dataclass(frozen=True)
class Origin:
    """Where the messages come from and how their links are made."""

    base_url: str  # the public URL of the service, no trailing slash
    key: str | None = None  # a read-only key the request came with, carried in feed links
    tz: tzinfo = UTC  # the time zone of `sent` and the other CAP times
    # what one answer computes once (words of a language, polygons of a licence)
    cache: dict[Any, Any] = field(default_factory=dict, compare=False, repr=False)

    def memo(self, key: Any, make: Callable[[], T]) -> T:
        """The value kept under `key` for this answer, made on first use."""
        if key not in self.cache:
            self.cache[key] = make()
        return self.cache[key]  # type: ignore[no-any-return]

    @property
    def host(self) -> str:
        """The service's host name."""
        return urlsplit(self.base_url).hostname or "localhost"

    @property
    def sender(self) -> str:
        """The CAP sender (no spaces, commas, < or &)."""
        return f"pitwatch@{self.host}"

    @property
    def slug(self) -> str:
        """The host as a piece of an identifier."""
        return re.sub(r"[^A-Za-z0-9.-]", "-", self.host)

    def link(self, path: str) -> str:
        """An API link (under /api/v1) for a feed client: with the key when it sent one."""
        return f"{self.base_url}/api/v1{path}" + (
            f"?{urlencode({'key': self.key})}" if self.key else ""
        )

    def dashboard(self, incident_id: int) -> str:
        """The incident on the dashboard (signed in there: no key in it), as e-mails link it."""
        return dashboard_link(self.base_url, incident_id)


def cap_time(t: datetime, tz: tzinfo) -> str:
    """A CAP time: whole seconds with the offset, UTC as -00:00 (CAP 1.2 §3.3.2)."""
    s = t.astimezone(tz).replace(microsecond=0).isoformat()
    return s[:-6] + "-00:00" if s.endswith("+00:00") else s


def msg_type(inc: Incident) -> str:
    """Alert, Update once it changed since it opened, Cancel when resolved."""
    if inc.status == AlarmStatus.RESOLVED:
        return "Cancel"
    further = (inc.max_distance_outside_m or 0.0) > (inc.alerted_distance_m or 0.0) + 0.5
    changed = (
        inc.episode_count > 1
        or len(inc.kinds or []) > 1
        or inc.status != AlarmStatus.OPEN
        or inc.acknowledged_at is not None
        or inc.ended_at is not None
        or further
    )
    return "Update" if changed else "Alert"


def _epoch(t: datetime) -> int:
    return int(t.timestamp())


def alert_identifier(inc: Incident, o: Origin) -> str:
    """The identifier of the incident's first message (its Alert)."""
    return f"pitwatch-{o.slug}-incident-{inc.id}-{_epoch(inc.opened_at)}"


def identifier(inc: Incident, o: Origin) -> str:
    """The identifier of the incident's message as it stands now."""
    if msg_type(inc) == "Alert":
        return alert_identifier(inc, o)
    version = max(_epoch(inc.updated_at), _epoch(inc.opened_at) + 1)
    return f"pitwatch-{o.slug}-incident-{inc.id}-{version}"


def sent(inc: Incident) -> datetime:
    """When the message as it stands now was sent."""
    return inc.opened_at if msg_type(inc) == "Alert" else max(inc.updated_at, inc.opened_at)


def _levels(f: Facts, cancel: bool) -> tuple[str, str, str]:
    """(urgency, severity, certainty) of the incident."""
    if f.inc.kind == AlarmKind.CAMERA_FAULT:
        urgency, severity = "Expected", "Minor"
    elif f.inc.level == Level.VIOLATION:
        urgency, severity = "Immediate", "Severe"
    else:
        urgency, severity = "Expected", "Moderate"
    certainty = "Observed" if len(cameras(f)) > 1 else "Likely"
    return ("Past" if cancel else urgency), severity, certainty


def _sub(parent: ET.Element, tag: str, text: str | None = None) -> ET.Element:
    e = ET.SubElement(parent, tag)
    if text is not None:
        e.text = xml_safe(text)  # a control character in a name would break the document
    return e


def _pair(parent: ET.Element, tag: str, name: str, value: Any) -> None:
    e = _sub(parent, tag)
    _sub(e, "valueName", name)
    _sub(e, "value", "" if value is None else str(value))


def _where(f: Facts, w: dict[str, str]) -> str:
    if f.mine is not None:
        return f.mine.name
    if f.zone is not None:
        return f.zone.name
    return w["nowhere"].format(lat=f.inc.latitude, lon=f.inc.longitude)


def _texts(f: Facts, lang: str, o: Origin) -> dict[str, str]:
    """Headline and description of one language."""
    w, words, inc = TEXT[lang], o.memo(("words", lang), lambda: Words(lang)), f.inc
    where, kind = _where(f, w), words.code(inc.kind)
    licence = w["licence"].format(no=f.mine.licence_no) if f.mine else ""
    desc = w["what"].format(
        id=inc.id, kind=kind, level=words.code(inc.level), where=where, licence=licence
    )
    if inc.max_distance_outside_m:
        desc += w["outside"].format(m=inc.max_distance_outside_m)
    desc += w["seen"].format(
        cams=", ".join(str(c) for c in cameras(f)),
        opened=cap_time(inc.opened_at, o.tz),
        last=cap_time(inc.last_seen_at, o.tz),
        episodes=inc.episode_count,
        detections=inc.detection_count,
        status=words.code(inc.status),
    )
    if inc.status == AlarmStatus.RESOLVED and inc.disposition:
        desc += w["resolved"].format(disposition=words.code(inc.disposition))
    return {"event": kind, "headline": w["headline"].format(kind=kind, where=where), "desc": desc}


def _polygons(o: Origin, owner: Mine | RestrictedZone | None) -> list[str]:
    """The CAP polygons of a licence or zone, computed once per answer."""
    if owner is None:
        return []
    area = owner.licensed_area if isinstance(owner, Mine) else owner.area
    key = (type(owner).__name__, owner.id, owner.updated_at)
    return o.memo(key, lambda: cached_rings(key, area))


def _info(alert: ET.Element, f: Facts, lang: str, cat: str, o: Origin, circle: str) -> None:
    """One <info> block of the alert, in one language."""
    inc, kind = f.inc, msg_type(f.inc)
    urgency, severity, certainty = _levels(f, kind == "Cancel")
    tx = _texts(f, cat, o)
    info = _sub(alert, "info")
    _sub(info, "language", lang)
    _sub(info, "category", "Infra" if inc.kind == AlarmKind.CAMERA_FAULT else "Env")
    _sub(info, "event", tx["event"])
    _sub(info, "responseType", "AllClear" if kind == "Cancel" else "Monitor")
    for tag, value in (("urgency", urgency), ("severity", severity), ("certainty", certainty)):
        _sub(info, tag, value)
    _pair(info, "eventCode", "pitwatch:kind", inc.kind)
    _sub(info, "effective", cap_time(inc.opened_at, o.tz))
    until = max(inc.last_seen_at, inc.updated_at) + EXPIRES_AFTER
    _sub(info, "expires", cap_time(until, o.tz))
    _sub(info, "senderName", TEXT[cat]["sender"].format(host=o.host))
    _sub(info, "headline", tx["headline"])
    _sub(info, "description", tx["desc"])
    if kind != "Cancel":
        _sub(info, "instruction", TEXT[cat]["instruction"])
    _sub(info, "web", o.dashboard(inc.id))
    ev = incident_event(inc)
    for name in ("id", "status", "level", "kind"):
        _pair(info, "parameter", f"incident_{name}" if name == "id" else name, ev[name])
    far = ev["max_distance_outside_m"]
    _pair(info, "parameter", "max_distance_outside_m", None if far is None else round(far, 2))
    _pair(info, "parameter", "kinds", " ".join(ev["kinds"]))
    _pair(info, "parameter", "camera_ids", " ".join(str(c) for c in cameras(f)))
    if f.mine is not None:
        _pair(info, "parameter", "mine_id", f.mine.id)
        _pair(info, "parameter", "licence_no", f.mine.licence_no)
    area = _sub(info, "area")
    _sub(area, "areaDesc", _where(f, TEXT[cat]))
    for ring in _polygons(o, f.mine) if f.mine else _polygons(o, f.zone):
        _sub(area, "polygon", ring)
    if circle:
        _sub(area, "circle", circle)
    if f.zone is not None and f.mine is not None:
        zone = _sub(info, "area")
        _sub(zone, "areaDesc", f.zone.name)
        for ring in _polygons(o, f.zone):
            _sub(zone, "polygon", ring)


def alert(f: Facts, o: Origin) -> ET.Element:
    """The CAP 1.2 <alert> of an incident as it stands now."""
    inc, kind = f.inc, msg_type(f.inc)
    root = ET.Element("alert", {"xmlns": CAP_NS})  # the default namespace, declared as is
    _sub(root, "identifier", identifier(inc, o))
    _sub(root, "sender", o.sender)
    _sub(root, "sent", cap_time(sent(inc), o.tz))
    _sub(root, "status", "Actual")
    _sub(root, "msgType", kind)
    _sub(root, "source", "PitWatch")
    _sub(root, "scope", "Restricted")
    _sub(root, "restriction", TEXT["en"]["restriction"])
    if inc.note:
        _sub(root, "note", inc.note)
    if kind != "Alert":
        ref = f"{o.sender},{alert_identifier(inc, o)},{cap_time(inc.opened_at, o.tz)}"
        _sub(root, "references", ref)
    _sub(root, "incidents", f"pitwatch-{o.slug}-incident-{inc.id}")
    km = radius_km(f)
    circle = "" if km is None else f"{inc.latitude:.6f},{inc.longitude:.6f} {km:.4f}"
    for lang, cat in LANGUAGES:
        _info(root, f, lang, cat, o, circle)
    return root


def document(f: Facts, o: Origin) -> bytes:
    """One CAP message as an XML document (application/cap+xml)."""
    return xml_bytes(alert(f, o))


def xml_bytes(root: ET.Element) -> bytes:
    """An element as a UTF-8 XML document (serialised to text first: much faster)."""
    text = ET.tostring(root, encoding="unicode")
    return ("<?xml version='1.0' encoding='utf-8'?>\n" + text).encode("utf-8")
