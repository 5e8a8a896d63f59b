"""Site tracks on the write side: which site track each camera track of a batch belongs
to (new ones, merges, the lead the alarm rule runs on, locks in one order) and the points
each located detection adds (app/services/fusion.py decides the pairs and positions)."""

from __future__ import annotations

import math
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import insert, select, update
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import Detection, SiteTrack, SiteTrackPoint, Track
from app.rules.kinds import EndReason, EventType
from app.services import events
from app.services.alarm_rules import end

FUSED = "fused"
SINGLE = "single"


def cov_of(unc: dict[str, Any] | None) -> np.ndarray:
    """The 2x2 east/north covariance of a stored uncertainty ellipse (10 m when unknown)."""
    if not unc or unc.get("semi_major_m") is None:
        return np.eye(2) * 100.0
    a, b = float(unc["semi_major_m"]), float(unc["semi_minor_m"] or 0.0)
    az = math.radians(float(unc["azimuth_deg"] or 0.0))
    u = np.array([math.sin(az), math.cos(az)])  # the major axis (east, north)
    w = np.array([u[1], -u[0]])
    return a * a * np.outer(u, u) + b * b * np.outer(w, w)


def _new_site_track(session: Session, tr: Track, t: datetime) -> SiteTrack:
    """A site track of its own for a track seen alone so far (its id once flushed)."""
    st = SiteTrack(
        cls=tr.cls,
        first_seen_at=t,
        last_seen_at=t,
        lead_track_id=tr.id,
        camera_ids=[tr.camera_id],
        point_count=0,
    )
    session.add(st)
    return st


def _merge(session: Session, keep: SiteTrack, gone: SiteTrack) -> None:
    """Move a site track's members, points, detections and alarms into another."""
    if keep.id == gone.id:
        return
    for model in (Track, SiteTrackPoint, Detection, Alarm):
        session.execute(
            update(model)
            .where(model.site_track_id == gone.id)  # type: ignore[attr-defined]
            .values(site_track_id=keep.id)
            .execution_options(synchronize_session="fetch")
        )
    keep.camera_ids = sorted({*keep.camera_ids, *gone.camera_ids})
    keep.first_seen_at = min(keep.first_seen_at, gone.first_seen_at)
    keep.last_seen_at = max(keep.last_seen_at, gone.last_seen_at)
    keep.point_count += gone.point_count
    # the lead is the member whose episode is open: one alarm per machine
    if gone.lead_track_id and keep.lead_track_id != gone.lead_track_id:
        if not (keep.lead_track_id and _open_of(session, keep.lead_track_id)):
            keep.lead_track_id = gone.lead_track_id
        else:
            _hand_over(session, gone.lead_track_id, keep.lead_track_id)
    session.delete(gone)
    session.flush()


def _open_of(session: Session, track_id: int) -> list[Alarm]:
    """A track's open alarm episodes."""
    return list(
        session.scalars(select(Alarm).where(Alarm.track_id == track_id, Alarm.ended_at.is_(None)))
    )


def _hand_over(session: Session, from_id: int, to_id: int) -> None:
    """The open episodes of a lead that stops leading: those the new lead already has
    (same kind, mine and zone) end as `merged`; the others move to the new lead."""
    have = {(a.kind, a.mine_id, a.zone_id) for a in _open_of(session, to_id)}
    for a in _open_of(session, from_id):
        if (a.kind, a.mine_id, a.zone_id) in have:
            end(session, a, a.last_seen_at, EndReason.MERGED.value)
        else:
            a.track_id = to_id


def _live_members(
    session: Session, site_ids: set[int], t: datetime, within_s: float
) -> dict[int, dict[int, set[int]]]:
    """Per site track, per camera, its member tracks seen within `within_s` of t."""
    out: dict[int, dict[int, set[int]]] = {}
    if not site_ids:
        return out
    lo, hi = t - timedelta(seconds=within_s), t + timedelta(seconds=within_s)
    for tid, cam, sid in session.execute(
        select(Track.id, Track.camera_id, Track.site_track_id).where(
            Track.site_track_id.in_(site_ids), Track.last_seen_at >= lo, Track.last_seen_at <= hi
        )
    ):
        out.setdefault(sid, {}).setdefault(cam, set()).add(tid)
    return out


def _conflicts(
    live: dict[int, dict[int, set[int]]], site_id: int | None, cam: int, tid: int
) -> bool:
    """Whether a site track has another live member on this camera: then it is another
    machine this camera sees at the same time, and the two cannot be one."""
    if site_id is None:
        return False
    return bool(live.get(site_id, {}).get(cam, set()) - {tid})


def site_tracks(
    session: Session,
    tracks: list[Track | None],
    partners: dict[int, list[Detection]],
    their: dict[int, int | None],
    t: datetime,
    live_s: float,
    merges: list[int],
) -> list[SiteTrack | None]:
    """The site track of each object: its track's, merged with its partners' (the ids of
    merged-away site tracks appended to `merges`). A pairing
    that would join two machines one camera sees apart at the same time is dropped from
    `partners` (two machines passing each other swap no identities)."""
    wanted = {tr.site_track_id for tr in tracks if tr is not None and tr.site_track_id}
    wanted |= {s for s in their.values() if s}
    _lock_leads(session, wanted, tracks)  # leads before site tracks: one lock order
    rows = session.scalars(
        select(SiteTrack).where(SiteTrack.id.in_(wanted)).order_by(SiteTrack.id).with_for_update()
    ).all()
    by_id: dict[int, SiteTrack] = {s.id: s for s in rows}
    gone_ids = wanted - set(by_id)
    if gone_ids:  # merged away by another batch meanwhile: follow the members' rows
        for tr in tracks:
            if tr is not None and tr.site_track_id in gone_ids:
                session.refresh(tr, ["site_track_id"])
        for k, v in list(their.items()):
            if v in gone_ids:
                their[k] = session.scalar(select(Track.site_track_id).where(Track.id == k))
        again = {tr.site_track_id for tr in tracks if tr is not None and tr.site_track_id}
        again |= {v for v in their.values() if v}
        more = again - set(by_id)
        if more:
            for st in session.scalars(
                select(SiteTrack)
                .where(SiteTrack.id.in_(more))
                .order_by(SiteTrack.id)
                .with_for_update()
            ):
                by_id[st.id] = st
    live = _live_members(session, set(by_id), t, live_s) if partners else {}
    out: list[SiteTrack | None] = []
    fresh: dict[int, SiteTrack] = {}  # new site tracks by the id of their track
    for i, tr in enumerate(tracks):
        if tr is None:
            out.append(None)
            continue
        if tr.id in fresh:  # a track named twice in one batch
            out.append(fresh[tr.id])
            continue
        mine = by_id.get(tr.site_track_id or 0)
        kept = []
        for d in partners.get(i, []):
            other = by_id.get(their.get(d.track_id or 0) or 0)
            if other is None:
                continue
            joins = mine is None or other.id != mine.id
            if joins and (
                _conflicts(live, other.id, tr.camera_id, tr.id)
                or (mine is not None and _conflicts(live, mine.id, d.camera_id, d.track_id or 0))
            ):
                continue
            kept.append(d)
            if mine is None:
                mine = other
                tr.site_track_id = other.id
            elif other.id != mine.id:
                keep, gone = (mine, other) if mine.id < other.id else (other, mine)
                _merge(session, keep, gone)
                merges.append(gone.id)
                by_id.pop(gone.id, None)
                out = [keep if o is gone else o for o in out]  # earlier objects of the batch
                for k, v in list(their.items()):
                    if v == gone.id:
                        their[k] = keep.id
                for cam, ids in live.pop(gone.id, {}).items():
                    live.setdefault(keep.id, {}).setdefault(cam, set()).update(ids)
                mine = keep
                tr.site_track_id = keep.id
            live.setdefault(mine.id, {}).setdefault(tr.camera_id, set()).add(tr.id)
        if i in partners:
            partners[i] = kept
        if mine is None:
            mine = fresh[tr.id] = _new_site_track(session, tr, t)
        if tr.camera_id not in mine.camera_ids:
            mine.camera_ids = sorted({*mine.camera_ids, tr.camera_id})
        if mine.lead_track_id is None:
            mine.lead_track_id = tr.id
        out.append(mine)
    if fresh:
        session.flush()  # one statement for the batch's new site tracks
        for tr in tracks:
            if tr is not None and tr.id in fresh:
                tr.site_track_id = fresh[tr.id].id
    return out


def _lock_leads(session: Session, site_ids: set[int], tracks: list[Track | None]) -> None:
    """Lock the leads of these site tracks that the batch has not locked yet (in id order,
    before any site track: a partner's batch takes them in the same order)."""
    if not site_ids:
        return
    mine = {tr.id for tr in tracks if tr is not None}
    leads = session.scalars(select(SiteTrack.lead_track_id).where(SiteTrack.id.in_(site_ids))).all()
    want = sorted({i for i in leads if i is not None} - mine)
    if want:
        session.execute(
            select(Track.id).where(Track.id.in_(want)).order_by(Track.id).with_for_update()
        ).all()


def leads(
    session: Session, tracks: list[Track | None], sts: list[SiteTrack | None]
) -> list[Track | None]:
    """The track the alarm rule runs on for each object: its site track's lead, locked."""
    want = {
        s.lead_track_id
        for tr, s in zip(tracks, sts, strict=True)
        if tr is not None and s is not None and s.lead_track_id and s.lead_track_id != tr.id
    }
    have = {tr.id: tr for tr in tracks if tr is not None}
    missing = sorted(want - set(have))
    if missing:
        for tr in session.scalars(
            select(Track).where(Track.id.in_(missing)).order_by(Track.id).with_for_update()
        ):
            have[tr.id] = tr
    out: list[Track | None] = []
    for tr, s in zip(tracks, sts, strict=True):
        if tr is None or s is None or not s.lead_track_id:
            out.append(tr)
            continue
        lead = have.get(s.lead_track_id)
        if lead is None:  # the lead was deleted: this member leads from now on
            s.lead_track_id = tr.id
            lead = tr
        out.append(lead)
    return out


def record_points(
    session: Session, sts: list[SiteTrack | None], fused: list[Any], dets: list[Any]
) -> None:
    """One site track point per located detection, the site tracks' newest position, and a
    `track.updated` event for each (the points in one executemany)."""
    rows: list[dict[str, Any]] = []
    for st, f, det in zip(sts, fused, dets, strict=True):
        if st is None or det.latitude is None:
            continue
        if f is not None:
            cov = f.cov_enu.tolist()
            sig = float(math.sqrt(max(np.linalg.eigvalsh(f.cov_en).max(), 0.0)))
            src, sz, ang, cams = FUSED, f.sigma_z, f.angle_deg, f.camera_ids
            ids = [det.id, *f.detection_ids]
        else:
            unc = det.uncertainty or {}
            c2 = cov_of(unc) if unc else None
            cov = c2.tolist() if c2 is not None else None
            sig = unc.get("semi_major_m")
            src, sz, ang, cams, ids = SINGLE, None, None, [det.camera_id], [det.id]
        rows.append(
            {
                "site_track_id": st.id,
                "captured_at": det.captured_at,
                "latitude": det.latitude,
                "longitude": det.longitude,
                "height_m": det.height_m,
                "source": src,
                "sigma_m": sig,
                "cov_enu": cov,
                "sigma_z_m": sz,
                "intersection_angle_deg": ang,
                "camera_ids": cams,
                "detection_ids": ids,
            }
        )
        if det.captured_at >= st.last_seen_at or st.point_count == 0:
            st.last_seen_at = det.captured_at
            st.last_latitude, st.last_longitude = det.latitude, det.longitude
            st.last_height_m, st.last_source = det.height_m, src
        st.point_count += 1
        events.publish(
            session,
            EventType.TRACK_UPDATED.value,
            {
                "site_track_id": st.id,
                "cls": st.cls,
                "captured_at": det.captured_at.isoformat(),
                "latitude": det.latitude,
                "longitude": det.longitude,
                "height_m": det.height_m,
                "source": src,
                "sigma_m": sig,
                "sigma_z_m": sz,
                "camera_ids": cams,
                "detection_id": det.id,
            },
        )
    if rows:
        session.execute(insert(SiteTrackPoint), rows)
