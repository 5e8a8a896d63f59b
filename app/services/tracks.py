"""Equipment tracks: which track each detection of a batch joins (DESIGN.md §6).

A detection with a client `track_id` joins that (camera, track_id) track. Without one, a
located detection joins the nearest server track of the same camera and class seen within
`gate_s` and `gate_m`; otherwise it starts a new track.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import and_, select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import Track
from app.geo.georef import Site


@dataclass(frozen=True)
class Gates:
    """How far and how long a server track waits for its next detection."""

    gate_m: float = 30.0
    gate_s: float = 60.0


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
    gates: Gates,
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
                    Track.last_seen_at >= t - timedelta(seconds=gates.gate_s),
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
            site, [c for c in pool if c.cls == w.cls and id(c) not in taken], w.lonlat, gates.gate_m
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
