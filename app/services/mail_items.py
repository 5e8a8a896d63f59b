"""The incidents a mail tells about, read from the database at send time: labels from the
dashboard's catalogues, the current state, and a small evidence crop."""

from __future__ import annotations

import json
import logging
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm, Incident
from app.db.models import Camera, Mine
from app.errors import ServiceError
from app.services import evidence
from app.services.mail_compose import MailItem

log = logging.getLogger(__name__)
CATALOGUES = Path(__file__).resolve().parents[2] / "static" / "i18n"
CROP_WIDTH = 480  # pixels: small enough for any mailbox
MAX_CROPS = 5  # a digest shows the evidence of its first few incidents
MAX_DIGEST_ITEMS = 100  # a digest lists at most this many, then "and N more"


class BadPayloadError(ValueError):
    """An outbox message whose payload no mail can be made of (it never will be)."""


@lru_cache(maxsize=2)
def _catalogue(lang: str) -> dict[str, str]:
    """The dashboard's strings of one language (empty if missing)."""
    try:
        return json.loads((CATALOGUES / f"{lang}.json").read_text("utf-8"))  # type: ignore[no-any-return]
    except (OSError, ValueError):
        return {}


def label(code: str, lang: str) -> str:
    """The dashboard's label of a code (kind, level) in `lang`, else the code."""
    return _catalogue(lang).get(f"code.{code}", code)


def dashboard_link(base: str, incident_id: int | None = None) -> str:
    """The dashboard, opened on an incident when given (static/js/app.js reads the hash)."""
    url = f"{base.rstrip('/')}/static/index.html"
    return f"{url}#incident-{incident_id}" if incident_id is not None else url


def small_crop(session: Session, alarm_id: int) -> bytes | None:
    """The evidence crop of an alarm, at most CROP_WIDTH wide (None without evidence)."""
    try:
        jpeg = evidence.crop(session, alarm_id)
    except ServiceError:
        return None
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        return None
    if img.shape[1] > CROP_WIDTH:
        h = max(1, round(img.shape[0] * CROP_WIDTH / img.shape[1]))
        img = cv2.resize(img, (CROP_WIDTH, h), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    return buf.tobytes() if ok else None


def _mine_label(mine: Mine | None) -> str:
    """A mine's name with its licence number."""
    if mine is None:
        return ""
    return f"{mine.name} ({mine.licence_no})" if mine.licence_no else mine.name


def _evidence_alarm(session: Session, inc: Incident, alarm_id: int | None) -> int | None:
    """The alarm whose evidence the mail shows: the cause, else the incident's first with a
    frame."""
    if alarm_id is not None:
        a = session.get(Alarm, alarm_id)
        if a is not None and a.evidence_frame_id is not None:
            return alarm_id
    return session.scalar(
        select(Alarm.id)
        .where(Alarm.incident_id == inc.id, Alarm.evidence_frame_id.is_not(None))
        .order_by(Alarm.id)
        .limit(1)
    )


Crops = dict[int, bytes | None]  # alarm id -> its small crop, shared by one batch's mails


def item(
    session: Session,
    incident_id: int,
    base: str,
    alarm_id: int | None,
    with_crop: bool,
    crops: Crops | None = None,
) -> MailItem | None:
    """One incident as it stands now (None if it is gone); `crops` caches the pictures."""
    inc = session.get(Incident, incident_id)
    if inc is None:
        return None
    mine = session.get(Mine, inc.mine_id) if inc.mine_id else None
    cams = [session.get(Camera, c) for c in inc.camera_ids or []]
    crop = None
    if with_crop:
        aid = _evidence_alarm(session, inc, alarm_id)
        if aid is not None:
            crops = {} if crops is None else crops
            if aid not in crops:
                crops[aid] = small_crop(session, aid)
            crop = crops[aid]
    return MailItem(
        incident_id=inc.id,
        kind=inc.kind,
        kind_zh=label(inc.kind, "zh-CN"),
        kind_en=label(inc.kind, "en"),
        level_zh=label(inc.level, "zh-CN"),
        level_en=label(inc.level, "en"),
        status=inc.status,
        mine=_mine_label(mine),
        cameras=", ".join(c.name for c in cams if c is not None),
        opened_at=inc.opened_at.strftime("%Y-%m-%d %H:%M:%S UTC"),
        distance_m=inc.max_distance_outside_m,
        link=dashboard_link(base, inc.id),
        crop_jpeg=crop,
    )


def _digest_ids(data: dict[str, Any]) -> list[int]:
    """The incident ids a digest lists (BadPayloadError if they are not ids)."""
    try:
        return [int(i) for i in data.get("incident_ids", [])]
    except (TypeError, ValueError) as exc:
        raise BadPayloadError(f"digest incident_ids: {exc}") from exc


def digest_overflow(event_type: str, payload: dict[str, Any]) -> int:
    """How many incidents of a digest are beyond MAX_DIGEST_ITEMS (0 for other mails)."""
    if event_type != "digest" or not isinstance(payload.get("data"), dict):
        return 0
    return max(0, len(_digest_ids(payload["data"])) - MAX_DIGEST_ITEMS)


def items_of(
    session: Session,
    event_type: str,
    payload: dict[str, Any],
    base: str,
    crops: Crops | None = None,
) -> list[MailItem]:
    """The incidents of an outbox message: one for an incident event, the first
    MAX_DIGEST_ITEMS listed ones for a digest (the first MAX_CROPS with their evidence);
    BadPayloadError when the payload is not one of these."""
    data = payload.get("data") if isinstance(payload, dict) else None
    if not isinstance(data, dict):
        raise BadPayloadError("payload without data")
    if event_type == "digest":
        ids = _digest_ids(data)[:MAX_DIGEST_ITEMS]
        got = [item(session, i, base, None, n < MAX_CROPS, crops) for n, i in enumerate(ids)]
    else:
        try:
            inc_id = (data.get("incident") or {}).get("id")
            cause = (data.get("cause") or {}).get("alarm_id")
            inc = int(inc_id) if inc_id is not None else None
            cause = int(cause) if cause is not None else None
        except (AttributeError, TypeError, ValueError) as exc:
            raise BadPayloadError(f"incident message: {exc}") from exc
        got = [item(session, inc, base, cause, True, crops)] if inc is not None else []
    return [i for i in got if i is not None]
