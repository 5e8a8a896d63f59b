"""Site tracks as the API and the map read them: one machine across cameras, its member
camera tracks, its open alarms and its path of positions, each fused from several cameras'
rays or one camera's DEM hit (issue 19; written by app/services/fusion.py).

A point's ellipse comes from the horizontal (east, north) block of its `cov_enu`, 1-sigma,
the major axis' azimuth clockwise from north, as detections' ellipses are
(app.geo.georef.ellipse_of)."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import and_, func, select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import SiteTrack, SiteTrackPoint, Track
from app.db.pagination import paginate
from app.errors import NotFoundError
from app.geo.georef import ellipse_of
from app.rules.kinds import AlarmStatus
from app.services.track_motion import motion_facts

RECENT_S = 600.0  # a list without `since` (nor `active`) covers the last 10 minutes
POINTS_MAX = 10_000  # points of one answer at most


def ellipse(cov_enu: Any) -> dict[str, float] | None:
    """{semi_major_m, semi_minor_m, azimuth_deg} of a point's horizontal covariance (its
    top-left 2x2, east and north, m²); None when it is missing or not finite."""
    try:
        cov = np.asarray(cov_enu, float)
    except (TypeError, ValueError):
        return None
    if cov.ndim != 2 or cov.shape[0] < 2 or cov.shape[1] < 2:
        return None
    h = cov[:2, :2]
    h = (h + h.T) / 2  # a JSON round trip may leave it a hair off symmetric
    a, b, az = (float(x) for x in ellipse_of(h[None])[0])
    if not all(math.isfinite(x) for x in (a, b, az)):
        return None
    return {"semi_major_m": a, "semi_minor_m": b, "azimuth_deg": az}


def point_json(p: SiteTrackPoint) -> dict[str, Any]:
    """One position of the path, as GET /tracks/{id} answers it."""
    e = ellipse(p.cov_enu) or {}
    return {
        "captured_at": p.captured_at,
        "latitude": p.latitude,
        "longitude": p.longitude,
        "height_m": p.height_m,
        "source": p.source,
        "sigma_m": p.sigma_m,
        "sigma_z_m": p.sigma_z_m,
        "semi_major_m": e.get("semi_major_m"),
        "semi_minor_m": e.get("semi_minor_m"),
        "azimuth_deg": e.get("azimuth_deg"),
        "intersection_angle_deg": p.intersection_angle_deg,
        "camera_ids": list(p.camera_ids or []),
        "detection_ids": list(p.detection_ids or []),
    }


def _facts(session: Session, rows: list[SiteTrack]) -> list[dict[str, Any]]:
    """The answers of these site tracks: members, open alarms and the sigma of the newest
    point by capture time (three queries however many)."""
    ids = [r.id for r in rows]
    members: dict[int, list[dict[str, Any]]] = {i: [] for i in ids}
    rows_of: dict[int, list[Track]] = {i: [] for i in ids}
    alarms: dict[int, list[int]] = {i: [] for i in ids}
    sigma: dict[int, float | None] = {}
    if ids:
        for tr in session.scalars(
            select(Track).where(Track.site_track_id.in_(ids)).order_by(Track.id)
        ):
            members[tr.site_track_id].append(  # type: ignore[index]
                {"id": tr.id, "camera_id": tr.camera_id, "client_track_id": tr.client_track_id}
            )
            rows_of[tr.site_track_id].append(tr)  # type: ignore[index]
        for aid, sid in session.execute(
            select(Alarm.id, Alarm.site_track_id)
            .where(Alarm.site_track_id.in_(ids), Alarm.status == AlarmStatus.OPEN.value)
            .order_by(Alarm.id)
        ):
            alarms[sid].append(aid)
        p = SiteTrackPoint
        newest = (
            select(p.site_track_id, func.max(p.captured_at).label("at"))
            .where(p.site_track_id.in_(ids))
            .group_by(p.site_track_id)
            .subquery()
        )
        for sid, s in session.execute(
            select(p.site_track_id, p.sigma_m)
            .join(
                newest,
                and_(p.site_track_id == newest.c.site_track_id, p.captured_at == newest.c.at),
            )
            .order_by(p.id)  # of two points at the same time, the later written
        ):
            sigma[sid] = s
    return [
        {
            "id": r.id,
            "cls": r.cls,
            "first_seen_at": r.first_seen_at,
            "last_seen_at": r.last_seen_at,
            "camera_ids": list(r.camera_ids or []),
            "last_latitude": r.last_latitude,
            "last_longitude": r.last_longitude,
            "last_height_m": r.last_height_m,
            "last_source": r.last_source,
            "last_sigma_m": sigma.get(r.id),
            "point_count": r.point_count or 0,
            "member_tracks": members[r.id],
            "open_alarm_ids": alarms[r.id],
            **motion_facts(rows_of[r.id]),
        }
        for r in rows
    ]


def list_tracks(
    session: Session,
    since: datetime | None,
    active_s: float | None,
    cursor: str | None,
    limit: int,
    now: datetime | None = None,
) -> tuple[list[dict[str, Any]], str | None]:
    """Site tracks seen at or after `since` (default: the last 10 minutes), or, with
    `active_s`, seen within that many seconds of `now` (and after `since` when given);
    newest first, one page."""
    now = now or datetime.now(UTC)
    stmt = select(SiteTrack)
    if active_s is not None:
        stmt = stmt.where(SiteTrack.last_seen_at >= now - timedelta(seconds=active_s))
    if since is None and active_s is None:
        since = now - timedelta(seconds=RECENT_S)
    if since is not None:
        stmt = stmt.where(SiteTrack.last_seen_at >= since)
    rows, nxt = paginate(session, stmt, SiteTrack.id, cursor, limit, descending=True)
    return _facts(session, rows), nxt


def get_track(
    session: Session, track_id: int, since: datetime | None = None, limit: int = 1000
) -> dict[str, Any]:
    """A site track with its path: the newest `limit` points captured at or after `since`,
    oldest first (`points_truncated`: older ones were left out)."""
    row = session.get(SiteTrack, track_id)
    if row is None:
        raise NotFoundError(f"site track {track_id} not found")
    limit = max(1, min(limit, POINTS_MAX))
    stmt = select(SiteTrackPoint).where(SiteTrackPoint.site_track_id == track_id)
    if since is not None:
        stmt = stmt.where(SiteTrackPoint.captured_at >= since)
    pts = list(
        session.scalars(
            stmt.order_by(SiteTrackPoint.captured_at.desc(), SiteTrackPoint.id.desc()).limit(
                limit + 1
            )
        )
    )
    more = len(pts) > limit
    pts = pts[:limit][::-1]
    return {
        **_facts(session, [row])[0],
        "points": [point_json(p) for p in pts],
        "points_truncated": more,
    }
