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
from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from app.db.detection_models import Detection, SiteTrack, SiteTrackPoint, Track
from app.errors import ConflictError, InvalidError, NotFoundError
from app.geo.association import Obs, assign, cost_matrix
from app.geo.georef import Located, ellipse_of
from app.geo.raycast import surface_height
from app.geo.triangulate import (
    Ray,
    enu_cov,
    ray_of,
    ray_sigma_rad,
    to_ecef,
    to_geodetic,
    triangulate,
)
from app.rules.kinds import DetectionStatus
from app.rules.physics import Plausibility
from app.services.site_membership import FUSED, cov_of, leads, site_tracks
from app.services.views import View, view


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
            # a sighting judged no machine (a bird's ray, a box too large) fuses with nothing
            or_(
                Detection.plausibility.is_(None),
                Detection.plausibility == Plausibility.PLAUSIBLE.value,
            ),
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
        out.setdefault(d.camera_id, []).append(_Cand(d, np.array([de, dn]), cov_of(d.uncertainty)))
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


def _intersect(
    v: View, rays: list[Ray], used: list[Detection], cfg: FusionConfig
) -> tuple[FusedPosition, float] | None:
    """The rays' intersection and its chi² when it is one machine: wide enough, the rays
    meeting within their sigmas, and on (or near) the ground."""
    fx = triangulate(rays, cfg.min_angle_deg, v.site.refraction_k)
    if fx is None:
        return None
    sig = np.array([r.sigma_rad for r in rays])
    chi2 = float(np.sum((fx.residuals_rad / sig) ** 2))
    if chi2 > cfg.gate_chi2:
        return None  # the rays pass each other: not one machine
    lat, lon, h = to_geodetic(fx.point_ecef)
    e, n = v.site.frame.lonlat_to_enu(np.array([lon]), np.array([lat]))
    ground = surface_height(v.site.terrain, v.site.frame, float(e[0]), float(n[0]))
    if np.isfinite(ground) and abs(h - ground) > 3.0 * cfg.terrain_change_m:
        return None  # the rays cross in the air or deep underground: two machines
    cov = enu_cov(lat, lon, fx.cov_ecef)
    pos = FusedPosition(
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
    return pos, chi2


def _fuse_one(
    v: View, uv: np.ndarray, partners: list[Detection], views: _Views, cfg: FusionConfig
) -> tuple[FusedPosition | None, list[Detection]]:
    """The intersection of this detection's ray with its partners' rays and the partners
    it holds for (all of them, else the best single one); none when no ray agrees."""
    mine = _ray(v, uv)
    rays: list[Ray] = []
    used: list[Detection] = []
    for d in partners:
        pv = views.of(d)
        if pv is None:
            continue
        rays.append(_ray(pv, np.array([d.ground_u, d.ground_v])))
        used.append(d)
    if not rays:
        return None, []
    whole = _intersect(v, [mine, *rays], used, cfg)
    if whole is not None or len(rays) == 1:
        return (whole[0], used) if whole else (None, [])
    each = [(_intersect(v, [mine, r], [d], cfg), d) for r, d in zip(rays, used, strict=True)]
    ok = [(res, d) for res, d in each if res is not None]
    if not ok:
        return None, []
    (pos, _), d = min(ok, key=lambda x: x[0][1])
    return pos, [d]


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
    # only pairs whose rays meet are one machine: they alone join site tracks
    fused: list[FusedPosition | None] = [None] * len(objs)
    if partners and v is not None:
        for i, ps in list(partners.items()):
            fused[i], partners[i] = _fuse_one(v, uv[i], ps, views, cfg)
    held = {i: list(ps) for i, ps in partners.items()}
    merges: list[int] = []
    sts = site_tracks(session, tracks, partners, their, t, max(cfg.max_skew_s, 5.0), merges)
    for i, ps in held.items():  # a pairing refused there (a conflict) is not fused either
        if fused[i] is not None and len(partners.get(i, [])) != len(ps):
            fused[i] = None
    contradicted = _contradicted(session, v, loc, uv, idx, sts, fused, t, cfg)
    return Fusion(sts, fused, leads(session, tracks, sts), contradicted, bool(merges))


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
