"""Cross-camera fusion in a detection batch: which other cameras see the same machine, the
site track it belongs to, and its position from the intersection of their rays.

For each located, tracked detection of the batch, the newest located detection of each
live track of the other cameras captured within `max_skew_s` is a candidate. Candidates and
the batch are paired per other camera by a global assignment (app.geo.association: the
Mahalanobis distance of the two ground ellipses, widened by the distance the machine can
drive in the capture skew, gated at `gate_chi2`, same class). A paired detection's ray and
its partners' rays (rebuilt from their stored pixel, PTZ and the camera's active
calibration) are intersected (app.geo.triangulate: DLT, then refinement weighted by each
ray's angular sigma); when the widest intersection angle is under `min_angle_deg` the
position stays the camera's own terrain hit.

Every camera track is a member of one site track. A track first seen alone gets a site
track of its own; paired tracks end in the same one (the older site track survives a
merge, the younger one's members, points and alarms move to it). The alarm rule runs on
the site track's lead member, so a machine seen by two cameras raises one alarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import insert, select, update
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import Detection, SiteTrack, SiteTrackPoint, Track
from app.errors import ConflictError, InvalidError, NotFoundError
from app.geo.association import Obs, assign, cost_matrix
from app.geo.georef import Located, ellipse_of
from app.geo.triangulate import (
    Ray,
    enu_cov,
    ray_of,
    ray_sigma_rad,
    to_ecef,
    to_geodetic,
    triangulate,
)
from app.rules.kinds import DetectionStatus, EndReason, EventType
from app.services import events
from app.services.alarm_rules import end
from app.services.views import View, view

FUSED = "fused"
SINGLE = "single"


@dataclass(frozen=True, kw_only=True)
class FusionConfig:
    """How detections of different cameras are paired and when their rays are intersected."""

    max_skew_s: float = 2.0
    gate_chi2: float = 13.8  # 99.9 % for two degrees of freedom
    min_angle_deg: float = 5.0
    speed_mps: float = 5.0  # how far a machine may drive between two capture times
    hold_s: float = 300.0  # a fused fix this recent is checked against a lone terrain hit
    work_speed_mps: float = 1.0  # how far a working machine moves off such a fix
    terrain_change_m: float = 30.0  # how far the ground may have moved since the DEM
    near_m: float = 1500.0  # candidates further than this from every batch point are skipped


@dataclass(frozen=True)
class FusedPosition:
    """A batch detection's position from several cameras' rays."""

    lon: float
    lat: float
    height: float
    east: float  # in the batch camera's local frame
    north: float
    cov_en: np.ndarray  # 2x2, m²
    cov_enu: np.ndarray  # 3x3, m²
    sigma_z: float
    angle_deg: float
    camera_ids: list[int]
    detection_ids: list[int]  # the partners' stored detections


@dataclass
class Fusion:
    """Per object of a batch: its site track and fused position (None when not fused)."""

    site_tracks: list[SiteTrack | None]
    fused: list[FusedPosition | None]
    leads: list[Track | None] = field(default_factory=list)  # the track the rule runs on
    # why a lone terrain hit is not believed: it contradicts the machine's recent fused fix
    contradicted: list[str | None] = field(default_factory=list)
    merged: bool = False  # site tracks were merged: open episodes may have changed tracks


@dataclass(frozen=True)
class _Cand:
    """A located detection of another camera's live track."""

    det: Detection
    en: np.ndarray
    cov: np.ndarray


def _cov_of(unc: dict[str, Any] | None) -> np.ndarray:
    """The 2x2 east/north covariance of a stored uncertainty ellipse (10 m when unknown)."""
    if not unc or unc.get("semi_major_m") is None:
        return np.eye(2) * 100.0
    a, b = float(unc["semi_major_m"]), float(unc["semi_minor_m"] or 0.0)
    az = math.radians(float(unc["azimuth_deg"] or 0.0))
    u = np.array([math.sin(az), math.cos(az)])  # the major axis (east, north)
    w = np.array([u[1], -u[0]])
    return a * a * np.outer(u, u) + b * b * np.outer(w, w)


def _candidates(
    session: Session, v: View, cam_id: int, t: datetime, classes: set[str], cfg: FusionConfig
) -> dict[int, list[_Cand]]:
    """The newest located detection of each other camera's track near the batch's time."""
    skew = timedelta(seconds=cfg.max_skew_s)
    rows = session.scalars(
        select(Detection)
        .where(
            Detection.camera_id != cam_id,
            Detection.status == DetectionStatus.LOCATED.value,
            Detection.captured_at >= t - skew,
            Detection.captured_at <= t + skew,
            Detection.cls.in_(sorted(classes)),
            Detection.track_id.is_not(None),
        )
        .order_by(Detection.captured_at.desc(), Detection.id.desc())
        .limit(2000)
    ).all()
    newest: dict[int, Detection] = {}
    for d in rows:
        newest.setdefault(d.track_id or 0, d)
    if not newest:
        return {}
    dets = list(newest.values())
    e, n = v.site.frame.lonlat_to_enu(
        np.array([d.longitude for d in dets], float), np.array([d.latitude for d in dets], float)
    )
    out: dict[int, list[_Cand]] = {}
    for d, de, dn in zip(dets, e, n, strict=True):
        out.setdefault(d.camera_id, []).append(_Cand(d, np.array([de, dn]), _cov_of(d.uncertainty)))
    return out


class _Views:
    """Other cameras' views at their detections' PTZ, built once per batch."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self._cache: dict[tuple[int, float, float, float], View | None] = {}

    def of(self, d: Detection) -> View | None:
        """The view a stored detection was taken in (None when it can no longer be built)."""
        key = (d.camera_id, d.pan, d.tilt, d.zoom)
        if key not in self._cache:
            try:
                self._cache[key] = view(self.session, d.camera_id, d.pan, d.tilt, d.zoom)
            except (ConflictError, InvalidError, NotFoundError):
                self._cache[key] = None
        return self._cache[key]


def _ray(v: View, uv: np.ndarray) -> Ray:
    """A pixel's ray with its angular sigma."""
    origin, direction = ray_of(v.site.frame, v.site.camera_h, v.model, uv)
    focal = float(v.model.k[0, 0])
    sigma = ray_sigma_rad(v.sigmas.pixel_px, focal, v.sigmas.calibration_deg)
    return Ray(origin, direction, sigma)


def _along_ray(
    cov: np.ndarray, en: np.ndarray, cam_en: np.ndarray, drop_m: float, dz: float
) -> np.ndarray:
    """A terrain hit's covariance widened along its ray for ground that moved by `dz` (1
    sigma) since the DEM: a pit dug dz deep moves the hit by about dz / tan(depression)."""
    d = np.asarray(en, float) - cam_en
    dist = float(np.hypot(*d))
    if dist < 1.0 or dz <= 0:
        return cov
    u = d / dist
    along = dz * dist / max(drop_m, dist * 0.01)  # depression floored at ~0.6°
    return cov + along * along * np.outer(u, u)


def _pairs(
    v: View,
    loc: Located,
    idx: list[int],
    classes: list[str],
    t: datetime,
    cands: dict[int, list[_Cand]],
    views: _Views,
    cfg: FusionConfig,
    mine: dict[int, int | None],
    their: dict[int, int | None],
) -> dict[int, list[Detection]]:
    """Each batch object's partner detections, at most one per other camera; a pair
    already in one site track costs a tenth (identities are kept where two machines meet).

    The gate allows for terrain that changed since the DEM (`terrain_change_m`): a terrain
    hit moves along its ray when the ground under it is dug or filled, so each hit's
    ellipse is widened along its ray before the two are compared; the intersection of the
    rays is checked afterwards (`_fuse_one`)."""
    t0 = t.timestamp()
    here = np.zeros(2)
    left = []
    for i in idx:
        en = np.array([loc.east[i], loc.north[i]])
        drop = v.site.camera_h - float(loc.height[i])
        cov = _along_ray(loc.cov[i], en, here, drop, cfg.terrain_change_m)
        left.append(Obs(i, classes[i], t0, en, cov))
    pts = np.array([o.en for o in left])
    out: dict[int, list[Detection]] = {}
    for cs in cands.values():
        near = [c for c in cs if np.min(np.hypot(*(pts - c.en).T)) <= cfg.near_m]
        right, kept = [], []
        for c in near:
            pv = views.of(c.det)
            if pv is None:
                continue
            ce, cn = v.site.frame.lonlat_to_enu(
                np.array([pv.site.frame.lon]), np.array([pv.site.frame.lat])
            )
            cov = c.cov
            if c.det.position_source != FUSED and c.det.height_m is not None:
                drop = pv.site.camera_h - float(c.det.height_m)
                cov = _along_ray(cov, c.en, np.array([ce[0], cn[0]]), drop, cfg.terrain_change_m)
            dt = abs(c.det.captured_at.timestamp() - t0)
            slack = (cfg.speed_mps * dt) ** 2
            right.append(
                Obs(
                    c.det.id,
                    c.det.cls,
                    c.det.captured_at.timestamp(),
                    c.en,
                    cov + slack * np.eye(2),
                )
            )
            kept.append(c)
        if not right:
            continue
        cost = cost_matrix(left, right, cfg.gate_chi2, cfg.max_skew_s)
        for a, o in enumerate(left):
            for b, c in enumerate(kept):
                sid = mine.get(int(o.key))
                if sid is not None and sid == their.get(c.det.track_id or 0):
                    cost[a, b] *= 0.1
        for a, b in assign(cost):
            out.setdefault(left[a].key, []).append(kept[b].det)
    return out


def _fuse_one(
    v: View, uv: np.ndarray, partners: list[Detection], views: _Views, cfg: FusionConfig
) -> FusedPosition | None:
    """The intersection of this detection's ray with its partners' rays, if wide enough."""
    rays = [_ray(v, uv)]
    used: list[Detection] = []
    for d in partners:
        pv = views.of(d)
        if pv is None:
            continue
        rays.append(_ray(pv, np.array([d.ground_u, d.ground_v])))
        used.append(d)
    if len(rays) < 2:
        return None
    fx = triangulate(rays, cfg.min_angle_deg, v.site.refraction_k)
    if fx is None:
        return None
    sig = np.array([r.sigma_rad for r in rays])
    if float(np.sum((fx.residuals_rad / sig) ** 2)) > cfg.gate_chi2:
        return None  # the rays pass each other: not one machine
    lat, lon, h = to_geodetic(fx.point_ecef)
    cov = enu_cov(lat, lon, fx.cov_ecef)
    e, n = v.site.frame.lonlat_to_enu(np.array([lon]), np.array([lat]))
    return FusedPosition(
        float(lon),
        float(lat),
        float(h),
        float(e[0]),
        float(n[0]),
        cov[:2, :2],
        cov,
        float(math.sqrt(max(cov[2, 2], 0.0))),
        float(fx.angle_deg),
        sorted({v.camera.id, *(d.camera_id for d in used)}),
        [d.id for d in used],
    )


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


def _site_tracks(
    session: Session,
    tracks: list[Track | None],
    partners: dict[int, list[Detection]],
    their: dict[int, int | None],
    t: datetime,
    cfg: FusionConfig,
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
    live = _live_members(session, set(by_id), t, max(cfg.max_skew_s, 5.0)) if partners else {}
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


def _leads(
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


def fuse(
    session: Session,
    v: View | None,
    loc: Located | None,
    objs: list[dict[str, Any]],
    uv: np.ndarray,
    tracks: list[Track | None],
    t: datetime,
    cfg: FusionConfig,
) -> Fusion:
    """Site tracks, fused positions and rule tracks of a batch's objects."""
    idx = []
    if v is not None and loc is not None:
        idx = [i for i, tr in enumerate(tracks) if tr is not None and loc.status[i] == "located"]
    partners: dict[int, list[Detection]] = {}
    their: dict[int, int | None] = {}
    views = _Views(session)
    if idx and v is not None and loc is not None:
        classes = [o["class"] for o in objs]
        cands = _candidates(session, v, v.camera.id, t, {classes[i] for i in idx}, cfg)
        ids = {c.det.track_id for cs in cands.values() for c in cs if c.det.track_id}
        if ids:
            their = {
                tid: sid
                for tid, sid in session.execute(
                    select(Track.id, Track.site_track_id).where(Track.id.in_(ids))
                )
            }
        if cands:
            mine = {i: tracks[i].site_track_id for i in idx}  # type: ignore[union-attr]
            partners = _pairs(v, loc, idx, classes, t, cands, views, cfg, mine, their)
    merges: list[int] = []
    sts = _site_tracks(session, tracks, partners, their, t, cfg, merges)
    fused: list[FusedPosition | None] = [None] * len(objs)
    if partners and v is not None:
        for i, ps in partners.items():
            if ps:
                fused[i] = _fuse_one(v, uv[i], ps, views, cfg)
    contradicted = _contradicted(session, v, loc, uv, idx, sts, fused, t, cfg)
    return Fusion(sts, fused, _leads(session, tracks, sts), contradicted, bool(merges))


def _contradicted(
    session: Session,
    v: View | None,
    loc: Located | None,
    uv: np.ndarray,
    idx: list[int],
    sts: list[SiteTrack | None],
    fused: list[FusedPosition | None],
    t: datetime,
    cfg: FusionConfig,
) -> list[str | None]:
    """For each lone terrain hit of a machine fused within `hold_s`: why it is not believed
    when this camera's ray still passes through that fix (the machine has not moved off
    it) but the terrain hit lies outside the gate around it — the ground there has changed
    since the DEM, and one camera alone lands on the old ground; else None."""
    out: list[str | None] = [None] * len(sts)
    lone = [i for i in idx if fused[i] is None and sts[i] is not None]
    if v is None or loc is None or not lone:
        return out
    ids = {sts[i].id for i in lone}  # type: ignore[union-attr]
    newest: dict[int, SiteTrackPoint] = {}
    for p in session.scalars(
        select(SiteTrackPoint)
        .where(
            SiteTrackPoint.site_track_id.in_(ids),
            SiteTrackPoint.source == FUSED,
            SiteTrackPoint.captured_at >= t - timedelta(seconds=cfg.hold_s),
            SiteTrackPoint.captured_at <= t,
        )
        .order_by(SiteTrackPoint.captured_at.desc())
    ):
        newest.setdefault(p.site_track_id, p)
    for i in lone:
        p = newest.get(sts[i].id)  # type: ignore[union-attr]
        if p is None or p.height_m is None:
            continue
        ray = _ray(v, uv[i])
        rel = to_ecef(p.latitude, p.longitude, p.height_m) - ray.origin_ecef
        along = float(rel @ ray.direction_ecef)
        off = float(np.linalg.norm(rel - along * ray.direction_ecef))
        fix_sigma = p.sigma_m or 1.0
        dt = (t - p.captured_at).total_seconds()
        reach = 3.0 * (ray.sigma_rad * along + fix_sigma) + 2.0 + cfg.work_speed_mps * dt
        if along <= 0 or off > reach:
            continue  # the ray misses the fix: the machine moved, judge the hit as it is
        e, n = v.site.frame.lonlat_to_enu(np.array([p.longitude]), np.array([p.latitude]))
        d = np.array([loc.east[i] - e[0], loc.north[i] - n[0]])
        cov = np.asarray(loc.cov[i], float) + (fix_sigma**2 + 1.0) * np.eye(2)
        try:
            d2 = float(d @ np.linalg.solve(cov, d))
        except np.linalg.LinAlgError:
            continue
        if d2 > cfg.gate_chi2:
            out[i] = (
                f"the ray passes {off:.1f} m from the machine's fused position of {dt:.0f} s "
                f"ago (cameras {', '.join(map(str, p.camera_ids))}) but meets the terrain "
                f"{float(np.hypot(*d)):.0f} m from it: the ground has changed since the DEM; "
                "not judged until the cameras see it together again"
            )
    return out


def with_fused(loc: Located, fused: list[FusedPosition | None]) -> Located:
    """The located points with fused positions in place of the terrain hits."""
    if not any(fused):
        return loc
    lon, lat, height = loc.lon.copy(), loc.lat.copy(), loc.height.copy()
    east, north, cov, ell = loc.east.copy(), loc.north.copy(), loc.cov.copy(), loc.ellipse.copy()
    for i, f in enumerate(fused):
        if f is None:
            continue
        lon[i], lat[i], height[i] = f.lon, f.lat, f.height
        east[i], north[i], cov[i] = f.east, f.north, f.cov_en
        ell[i] = ellipse_of(f.cov_en[None])[0]
    return Located(
        loc.status,
        lon,
        lat,
        height,
        loc.range_m,
        loc.distance_m,
        loc.incidence_deg,
        loc.grazing,
        east,
        north,
        ell,
        cov,
    )


def sigma_z(loc_sigma_m: float | np.ndarray, fused: list[FusedPosition | None]) -> np.ndarray:
    """Each object's vertical 1-sigma: the fused one, else the terrain's (one for all, or
    per object: the terrain's sigma at each one's hit)."""
    loc = np.broadcast_to(np.asarray(loc_sigma_m, float), (len(fused),))
    return np.array([f.sigma_z if f else loc[i] for i, f in enumerate(fused)], float)


def record_points(session: Session, fusion: Fusion, dets: list[Any]) -> None:
    """One site track point per located detection, the site tracks' newest position, and a
    `track.updated` event for each (the points in one executemany)."""
    rows: list[dict[str, Any]] = []
    for st, f, det in zip(fusion.site_tracks, fusion.fused, dets, strict=True):
        if st is None or det.latitude is None:
            continue
        if f is not None:
            cov = f.cov_enu.tolist()
            sig = float(math.sqrt(max(np.linalg.eigvalsh(f.cov_en).max(), 0.0)))
            src, sz, ang, cams = FUSED, f.sigma_z, f.angle_deg, f.camera_ids
            ids = [det.id, *f.detection_ids]
        else:
            unc = det.uncertainty or {}
            c2 = _cov_of(unc) if unc else None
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
