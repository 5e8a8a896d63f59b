"""The evidence sheet of one alarm: a self-contained HTML page a supervisor prints and files
(the facts, the evidence picture and its zoomed crop embedded as data URIs, the detections
and the audit trail, print CSS). Its words come from the dashboard's own catalogues
(static/i18n/<lang>.json); every text from a user or a client is escaped."""

from __future__ import annotations

import base64
import json
from datetime import UTC, date, datetime, tzinfo
from functools import lru_cache
from html import escape
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from app.errors import ConflictError, NotFoundError
from app.rules.kinds import LABELS
from app.services import evidence, mine_elevations
from app.services.alarm_page import page

CATALOGUES = Path(__file__).resolve().parents[2] / "static" / "i18n"
LANGUAGES = ("zh-CN", "en")
DETECTION_ROWS = 500  # detections listed on the sheet (the rest are counted)

# the sheet's own look: black on white, A4, no screen theme; nothing is fetched
CSS = """
@page { size: A4; margin: 12mm; }
* { box-sizing: border-box; }
body { font: 11pt/1.4 "Noto Sans CJK SC", "Source Han Sans SC", "Microsoft YaHei", system-ui,
  sans-serif; color: #000; background: #fff; margin: 0 auto; max-width: 190mm; padding: 6mm; }
h1 { font-size: 16pt; margin: 0 0 2mm; }
h2 { font-size: 12pt; margin: 5mm 0 2mm; border-bottom: 1px solid #000; }
.sub { color: #333; margin: 0 0 4mm; }
table { border-collapse: collapse; width: 100%; }
th, td { text-align: left; vertical-align: top; padding: 1mm 2mm; border: 1px solid #999; }
table.facts th { width: 38%; background: #eee; font-weight: 600; }
table.list { font-size: 9pt; }
table.list th { background: #eee; }
.pictures { display: grid; grid-template-columns: 3fr 2fr; gap: 4mm; align-items: start; }
figure { margin: 0; break-inside: avoid; }
figure img { width: 100%; border: 1px solid #000; display: block; }
figcaption { font-size: 9pt; color: #333; }
.warn { font-weight: 700; }
.sign { margin-top: 8mm; display: grid; grid-template-columns: 1fr 1fr; gap: 8mm; }
.sign div { border-top: 1px solid #000; padding-top: 1mm; font-size: 9pt; }
.hint { font-size: 9pt; color: #555; }
@media print { .hint { display: none; } h2 { break-after: avoid; } tr { break-inside: avoid; } }
"""


@lru_cache(maxsize=8)
def _catalogue(lang: str, mtime: float) -> dict[str, str]:
    """A language's catalogue as the dashboard loads it (re-read when the file changes)."""
    text = (CATALOGUES / f"{lang}.json").read_text(encoding="utf-8")
    return {k: str(v) for k, v in json.loads(text).items()}


def catalogue(lang: str) -> dict[str, str]:
    """The catalogue of `lang`, over English (a missing key falls back to it)."""
    out: dict[str, str] = {}
    for code in dict.fromkeys(("en", lang)):
        path = CATALOGUES / f"{code}.json"
        if path.exists():
            out.update(_catalogue(code, path.stat().st_mtime))
    return out


class Words:
    """`t(key, **vars)` over one catalogue, like static/js/i18n.js."""

    def __init__(self, lang: str) -> None:
        self.lang = lang
        self.cat = catalogue(lang)

    def t(self, key: str, **vars: Any) -> str:
        """The text of a key with its `{name}` placeholders filled (the key itself when
        neither catalogue has it)."""
        s = self.cat.get(key, key)
        for k, v in vars.items():
            s = s.replace("{" + k + "}", str(v))
        return s

    def code(self, value: str | None) -> str:
        """The label of a wire value (code.<value>, else the alarm page's words for an audit
        action, else the vocabulary's, else itself)."""
        if value is None:
            return ""
        return (
            self.cat.get(f"code.{value}")
            or self.cat.get(f"detail.audit_{value}")
            or LABELS.get(value, value)
        )


def _data_uri(jpeg: bytes) -> str:
    """A JPEG as a data: URI."""
    return "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii")


def duration_text(w: Words, seconds: float) -> str:
    """`1 h 4 min 5 s` in the catalogue's words."""
    s = int(round(max(seconds, 0.0)))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    parts = []
    if h:
        parts.append(w.t("detail.dur_h", n=h))
    if h or m:
        parts.append(w.t("detail.dur_min", n=m))
    parts.append(w.t("detail.dur_s", n=s))
    return " ".join(parts)


def distance_text(w: Words, d: float | None, nearest: bool = False) -> str:
    """A signed boundary distance in words: positive outside (the alarm's licence, or with
    `nearest` the nearest one), negative inside."""
    if d is None:
        return w.t("detail.distance_none")
    n = f"{abs(d):.0f}"
    if round(d) > 0:
        key = "detail.distance_outside_nearest" if nearest else "detail.distance_outside"
        return w.t(key, n=n, signed=f"+{n}")
    if round(d) < 0:
        return w.t("detail.distance_inside", n=n, signed=f"\u2212{n}")
    return w.t("detail.distance_on")


def validity_text(w: Words, mine: dict[str, Any]) -> str:
    """`2010-01-01 – 2020-12-31, expired today` in the catalogue's words."""
    lo, hi = mine["valid_from"], mine["valid_to"]
    span = w.t(
        "detail.validity_span",
        start=lo.isoformat() if lo else w.t("detail.validity_open"),
        end=hi.isoformat() if hi else w.t("detail.validity_open"),
    )
    if lo is None and hi is None:
        span = w.t("detail.validity_none")
    if mine["licence_valid_today"]:
        today = w.t("detail.valid_today")
    elif hi is not None and hi < date.today():
        today = w.t("detail.expired_today")
    else:
        today = w.t("detail.not_yet_valid")
    at = w.t(
        "detail.valid_at_opening"
        if mine["licence_valid_at_opening"]
        else "detail.invalid_at_opening"
    )
    sep = w.t("detail.sep")
    return f"{span}{sep}{today}{sep}{at}"


def position_crs_text(p: dict[str, Any] | None) -> str:
    """`EPSG:2056  x 2651234.12  y 1140567.89 (metre)`, language-neutral."""
    if p is None:
        return "\u2014"
    digits = 2 if p["unit"] in ("metre", "meter", "US survey foot", "foot") else 7
    return f"{p['crs']}: x = {p['x']:.{digits}f}, y = {p['y']:.{digits}f} ({p['unit']})"


def _row(th: str, td: str, key: str) -> str:
    """One facts row; both texts already escaped."""
    return f'<tr data-fact="{key}"><th>{th}</th><td>{td}</td></tr>'


def facts_rows(w: Words, d: dict[str, Any], zone: tzinfo | None) -> list[str]:
    """The facts table's rows (escaped HTML)."""
    a, mine = d["alarm"], d["mine"]
    e = escape

    def when(t: datetime | None) -> str:
        return evidence.stamp_time(t, zone) if t else "\u2014"

    rows = [
        _row(e(w.t("detail.fact_kind")), e(w.code(a.kind)), "kind"),
        _row(e(w.t("detail.fact_status")), e(w.code(a.status)), "status"),
    ]
    if mine is not None:
        rows += [
            _row(e(w.t("detail.fact_mine")), e(mine["name"]), "mine"),
            _row(e(w.t("detail.fact_licence")), e(mine["licence_no"]), "licence"),
            _row(e(w.t("detail.fact_validity")), e(validity_text(w, mine)), "validity"),
        ]
        elev = mine_elevations.words(w.t, mine)  # the licence's elevation limits (issue 19)
        if elev:
            rows.append(_row(e(w.t("detail.fact_elevation")), e(elev), "elevation"))
    else:
        rows.append(_row(e(w.t("detail.fact_mine")), e(w.t("detail.no_mine")), "mine"))
    if d["zone"] is not None:
        rows.append(_row(e(w.t("detail.fact_zone")), e(d["zone"]["name"]), "zone"))
    cam = d["camera"]
    rows += [
        _row(e(w.t("detail.fact_camera")), e(cam["name"] if cam else str(a.camera_id)), "camera"),
        _row(e(w.t("detail.fact_first_seen")), e(when(a.opened_at)), "first_seen"),
        _row(e(w.t("detail.fact_last_seen")), e(when(a.last_seen_at)), "last_seen"),
        _row(e(w.t("detail.fact_duration")), e(duration_text(w, d["duration_s"])), "duration"),
    ]
    if d["ongoing"]:
        state = w.t("detail.ongoing")
    else:
        state = w.t("detail.ended", at=when(a.ended_at), reason=w.code(a.end_reason))
    rows.append(_row(e(w.t("detail.fact_state")), e(state), "state"))
    dist = distance_text(w, d["boundary_distance_m"], nearest=mine is None)
    rows.append(
        _row(
            e(w.t("detail.fact_distance")),
            f"{e(dist)}<br><small>{e(w.t('detail.distance_sign'))}</small>",
            "distance",
        )
    )
    if a.max_distance_outside_m is not None:
        far = w.t("detail.max_outside", n=f"{a.max_distance_outside_m:.0f}")
        rows.append(_row(e(w.t("detail.fact_max_outside")), e(far), "max_outside"))
    rows += [
        _row(
            e(w.t("detail.fact_position")),
            e(f"{a.latitude:.6f}, {a.longitude:.6f} (WGS 84)"),
            "position",
        ),
        _row(
            e(w.t("detail.fact_position_crs")),
            e(position_crs_text(d["position_in_licence_crs"])),
            "position_crs",
        ),
        _row(e(w.t("detail.fact_detections")), e(str(a.detection_count)), "detections"),
    ]
    incident = getattr(a, "incident_id", None)
    if incident is not None:
        rows.append(_row(e(w.t("detail.fact_incident")), e(f"#{incident}"), "incident"))
    if a.disposition:
        who = f"{w.code(a.disposition)} ({a.resolved_by or ''}, {when(a.resolved_at)})"
        rows.append(_row(e(w.t("detail.fact_disposition")), e(who), "disposition"))
    if a.acknowledged_by:
        who = f"{a.acknowledged_by}, {when(a.acknowledged_at)}"
        rows.append(_row(e(w.t("detail.fact_acknowledged")), e(who), "acknowledged"))
    if a.note:
        rows.append(_row(e(w.t("detail.fact_note")), e(a.note), "note"))
    return rows


def _picture(session: Session, alarm_id: int, zone: tzinfo | None, crop: bool) -> bytes | None:
    """The evidence picture or its crop, None when there is none to draw."""
    try:
        return (
            evidence.crop(session, alarm_id) if crop else evidence.render(session, alarm_id, zone)
        )
    except (NotFoundError, ConflictError):
        return None


def render(session: Session, alarm_id: int, lang: str, zone: tzinfo | None, by: str) -> str:
    """The sheet's HTML in `lang` (times in `zone`, else UTC), printed by `by`."""
    w = Words(lang)
    d = page(session, alarm_id)
    a = d["alarm"]
    e = escape
    title = w.t("detail.sheet_title", id=a.id, kind=w.code(a.kind))
    printed = w.t("detail.sheet_printed", at=evidence.stamp_time(datetime.now(UTC), zone), by=by)
    out = [
        "<!doctype html>",
        f'<html lang="{e(lang)}"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{e(title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{e(title)}</h1>",
        f'<p class="sub">{e(printed)}</p>',
        f'<p class="hint">{e(w.t("detail.sheet_hint"))}</p>',
        f"<h2>{e(w.t('detail.facts'))}</h2>",
        '<table class="facts">',
        *facts_rows(w, d, zone),
        "</table>",
        f"<h2>{e(w.t('detail.evidence'))}</h2>",
    ]
    pic = _picture(session, alarm_id, zone, crop=False) if d["evidence_url"] else None
    zoom = _picture(session, alarm_id, zone, crop=True) if d["evidence_crop"] else None
    if pic is None:
        out.append(f"<p>{e(w.t('detail.no_evidence'))}</p>")
    else:
        out.append('<div class="pictures">')
        out.append(
            f'<figure><img id="sheet-evidence" alt="{e(w.t("detail.evidence"))}" '
            f'src="{_data_uri(pic)}"><figcaption>{e(w.t("detail.evidence_caption"))}'
            "</figcaption></figure>"
        )
        if zoom is not None:
            crop = d["evidence_crop"]
            src = crop["source_box"]
            caption = w.t(
                "detail.crop_caption",
                zoom=f"{crop['width'] / (src[2] - src[0]):.1f}",
                box=", ".join(str(v) for v in src),
            )
            out.append(
                f'<figure><img id="sheet-crop" alt="{e(w.t("detail.crop_title"))}" '
                f'src="{_data_uri(zoom)}"><figcaption>{e(caption)}</figcaption></figure>'
            )
        out.append("</div>")
    dets = d["detections"]
    out += [
        f"<h2>{e(w.t('detail.sheet_detections', n=len(dets)))}</h2>",
        '<table class="list"><tr>',
        *(
            f"<th>{e(w.t(k))}</th>"
            for k in (
                "detail.col_time",
                "detail.col_class",
                "detail.col_relation",
                "detail.col_distance",
                "detail.col_position",
            )
        ),
        "</tr>",
    ]
    for det in dets[:DETECTION_ROWS]:
        dist = "\u2014" if det.distance_m is None else f"{det.distance_m:+.0f} m"
        pos = "\u2014" if det.latitude is None else f"{det.latitude:.6f}, {det.longitude:.6f}"
        out.append(
            f"<tr><td>{e(evidence.stamp_time(det.captured_at, zone))}</td><td>{e(det.cls)}</td>"
            f"<td>{e(w.code(det.relation))}</td><td>{e(dist)}</td><td>{e(pos)}</td></tr>"
        )
    out.append("</table>")
    if len(dets) > DETECTION_ROWS:
        out.append(f"<p>{e(w.t('detail.sheet_more', n=len(dets) - DETECTION_ROWS))}</p>")
    out += [
        f"<h2>{e(w.t('detail.audit'))}</h2>",
        '<table class="list" id="sheet-audit"><tr>',
        *(
            f"<th>{e(w.t(k))}</th>"
            for k in ("detail.col_time", "detail.col_actor", "detail.col_action", "detail.col_note")
        ),
        "</tr>",
    ]
    for step in d["audit"]:
        details = step.details or {}
        note = details.get("note") or ""
        extra = details.get("disposition") or details.get("reason") or ""
        action = w.code(step.action) + (f" ({w.code(extra)})" if extra else "")
        out.append(
            f"<tr><td>{e(evidence.stamp_time(step.at, zone))}</td><td>{e(step.actor)}</td>"
            f"<td>{e(action)}</td><td>{e(str(note))}</td></tr>"
        )
    out += [
        "</table>",
        '<div class="sign">',
        f"<div>{e(w.t('detail.sheet_reviewed'))}</div><div>{e(w.t('detail.sheet_date'))}</div>",
        "</div></body></html>",
    ]
    return "\n".join(out)
