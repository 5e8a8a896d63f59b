"""Detection batches: locate, classify, track, apply the alarm rule and store, all in one
unit of work (DESIGN.md §6, §9)."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from functools import cache
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import flag_modified

from app.config import Settings
from app.db.alarm_models import Alarm
from app.db.detection_models import Track
from app.db.frame_models import Frame
from app.errors import ConflictError, InvalidError
from app.geo.georef import Located, locate
from app.rules.episodes import Settings as EpisodeSettings
from app.rules.incidents import Settings as IncidentSettings
from app.rules.kinds import DetectionStatus, EventType, Relation
from app.rules.physics import HINT_CLASSES, PRIORS, Prior, priors_from
from app.rules.relations import Verdict, classify
from app.services import events, hints, idempotency, physics, terrain
from app.services.alarm_rules import TRACK_FIELDS, Rules, RuleState, apply, end_stale, seen_by
from app.services.area_index import areas_near, excavator_hint_mines, mine_rules
from app.services.camera_cache import CameraState, camera_state
from app.services.detections import DetRow, insert_rows
from app.services.frames import nearest_frame
from app.services.fusion import Fusion, FusionConfig, fuse, sigma_z, with_fused
from app.services.ptz import native as native_ptz
from app.services.site_membership import FUSED, SINGLE, record_points
from app.services.tracks import Gates, Want, resolve_tracks
from app.services.views import View, view_of


@cache
def _priors(text: str | None) -> dict[str, Prior]:
    """The class priors of a PITWATCH_PHYSICS_PRIORS value (parsed once; checked at start)."""
    return priors_from(text)


@dataclass(frozen=True)
class IngestConfig:
    """What ingest needs from the settings."""

    rules: Rules
    gates: Gates
    mining_classes: frozenset[str]
    max_future_s: float
    fusion: FusionConfig = field(default_factory=FusionConfig)
    priors: dict[str, Prior] = field(default_factory=lambda: dict(PRIORS))
    physics_gate: bool = True  # implausible detections raise no alarm

    @classmethod
    def from_settings(cls, s: Settings) -> IngestConfig:
        """The rule, tracking and validation settings of an app."""
        episode = EpisodeSettings(s.alarm_inertia, s.alarm_min_dwell_s, s.episode_timeout_s)
        return cls(
            Rules(
                episode,
                s.evidence_window_s,
                IncidentSettings(s.incident_gap_s, s.incident_escalate_m),
            ),
            Gates(s.track_gate_m, s.track_gate_s),
            s.mining_class_set(),
            s.max_future_s,
            FusionConfig(
                max_skew_s=s.fusion_max_skew_s,
                gate_chi2=s.fusion_gate_chi2,
                min_angle_deg=s.fusion_min_angle_deg,
                speed_mps=s.fusion_speed_mps,
                terrain_change_m=s.fusion_terrain_change_m,
            ),
            _priors(s.physics_priors),
            s.physics_gate,
        )


def _check(body: dict[str, Any], width: int, height: int, max_future_s: float) -> None:
    """Boxes and ground points inside the image, capture time not in the future."""
    t: datetime = body["captured_at"]
    if t > datetime.now(UTC) + timedelta(seconds=max_future_s):
        raise InvalidError(
            f"captured_at is more than {max_future_s:g} s in the future", ["body", "captured_at"]
        )
    for i, o in enumerate(body["objects"]):
        x1, y1, x2, y2 = o["bbox"]
        if x2 <= x1 or y2 <= y1:
            raise InvalidError("bbox must have x2 > x1 and y2 > y1", ["body", "objects", i, "bbox"])
        if x1 < -0.5 or y1 < -0.5 or x2 > width - 0.5 or y2 > height - 0.5:
            raise InvalidError(
                f"bbox {o['bbox']} is not inside the {width}x{height} image",
                ["body", "objects", i, "bbox"],
            )
        gp = o.get("ground_point")
        if gp is not None and not (-0.5 <= gp[0] <= width - 0.5 and -0.5 <= gp[1] <= height - 0.5):
            raise InvalidError(
                f"ground_point {gp} is not inside the image", ["body", "objects", i, "ground_point"]
            )


def _locate(
    session: Session, st: CameraState, body: dict[str, Any], uv: np.ndarray
) -> tuple[View | None, Located | None, str | None]:
    """The view and located points, or why nothing can be located."""
    p = body["ptz"]
    try:
        v = view_of(
            session,
            st.camera,
            st.calibration,
            st.dem,
            p["pan"],
            p["tilt"],
            p["zoom"],
            at=body["captured_at"],
        )
    except (ConflictError, InvalidError) as exc:  # no usable calibration, PTZ out of range
        return None, None, exc.message
    return v, locate(v.site, v.model, uv, v.sigmas), None


def _num(x: float) -> float | None:
    """JSON-safe float."""
    return float(x) if np.isfinite(x) else None


def _detection(
    camera_id: int,
    frame_id: str | None,
    t: datetime,
    ptz: dict[str, float],
    o: dict[str, Any],
    uv: np.ndarray,
    loc: Located | None,
    i: int,
    why: str | None,
    vd: Verdict | None,
    track: Track | None,
) -> DetRow:
    """The row of one object."""
    located = loc is not None and loc.status[i] == "located"
    unc = None
    if located and loc is not None and np.isfinite(loc.ellipse[i]).all():
        e = loc.ellipse[i]
        unc = {"semi_major_m": float(e[0]), "semi_minor_m": float(e[1]), "azimuth_deg": float(e[2])}
    if loc is None:
        reason = why
    elif not located:
        reason = f"the ray found no ground: {loc.status[i]}"
    else:
        reason = vd.reason if vd else None
    val = (lambda a: _num(a[i])) if located and loc is not None else (lambda a: None)
    return DetRow(
        camera_id=camera_id,
        frame_id=frame_id,
        captured_at=t,
        cls=o["class"],
        confidence=o.get("confidence"),
        bbox=list(o["bbox"]),
        ground_u=float(uv[0]),
        ground_v=float(uv[1]),
        pan=ptz["pan"],
        tilt=ptz["tilt"],
        zoom=ptz["zoom"],
        status=DetectionStatus.LOCATED.value if located else DetectionStatus.UNLOCATED.value,
        reason=reason,
        latitude=val(loc.lat) if loc else None,
        longitude=val(loc.lon) if loc else None,
        height_m=val(loc.height) if loc else None,
        range_m=val(loc.range_m) if loc else None,
        uncertainty=unc,
        relation=vd.relation if vd else Relation.UNLOCATED.value,
        mine_id=vd.mine_id if vd else None,
        zone_id=vd.zone_id if vd else None,
        distance_m=vd.distance_m if vd else None,
        p_outside=vd.p_outside if vd else None,
        track_id=track.id if track else None,
    )


def _item(i: int, det: DetRow) -> dict[str, Any]:
    """The response entry of one stored detection (DESIGN.md §9 names)."""
    return {
        "id": det.id,
        "index": i,
        "class": det.cls,
        "status": det.status,
        "reason": det.reason,
        "latitude": det.latitude,
        "longitude": det.longitude,
        "height_m": det.height_m,
        "range_m": det.range_m,
        "relation": det.relation,
        "mine_id": det.mine_id,
        "zone_id": det.zone_id,
        "boundary_distance_m": det.distance_m,
        "distance_to_boundary_m": det.distance_m,  # deprecated alias, one release
        "uncertainty": det.uncertainty,
        "p_outside": det.p_outside,
        "track_id": det.track_id,
        "site_track_id": det.site_track_id,
        "position_source": det.position_source,
        "single_position": det.single_position,
        "fusion": det.fusion,
        "alarm_id": det.alarm_id,
        "plausibility": det.plausibility,
        "physics": det.physics,
    }


def _check_frame(session: Session, camera_id: int, frame_id: str | None) -> None:
    """A named frame must be this camera's."""
    if frame_id is not None:
        f = session.get(Frame, frame_id)
        if f is None or f.camera_id != camera_id:
            raise InvalidError(f"camera {camera_id} has no frame {frame_id}", ["body", "frame_id"])


def _ground_points(objs: list[dict[str, Any]]) -> np.ndarray:
    """Each object's ground pixel: its explicit ground point, else its box's bottom centre."""
    return np.array(
        [o["ground_point"] or [(o["bbox"][0] + o["bbox"][2]) / 2, o["bbox"][3]] for o in objs],
        float,
    )


def terrain_sigma(v: View, loc: Located) -> np.ndarray:
    """The terrain's vertical 1-sigma at each located hit (the DEM's elsewhere)."""
    return terrain.sigma_at(v.site, loc.east, loc.north, v.sigmas.dem_m)


def _classify(
    session: Session,
    st: CameraState,
    v: View,
    loc: Located,
    objs: list[dict[str, Any]],
    t: datetime,
    cfg: IngestConfig,
    sigma_z: np.ndarray | None = None,
    also_mining: frozenset[str] = frozenset(),
) -> list[Verdict | None]:
    """The relation of each located object to the licences and zones near it (`sigma_z`:
    each object's vertical 1-sigma, the terrain's when not given; `also_mining`: classes
    judged as mining equipment besides the configured ones)."""
    out: list[Verdict | None] = [None] * len(objs)
    idx = np.flatnonzero([s == "located" for s in loc.status])
    if idx.size == 0:
        return out
    licences, zones = areas_near(
        session, v.site, st.camera, loc.lon[idx], loc.lat[idx], (st.mines_gen, st.zones_gen)
    )
    res = classify(
        loc.lon[idx],
        loc.lat[idx],
        loc.east[idx],
        loc.north[idx],
        loc.cov[idx],
        [objs[i]["class"] for i in idx],
        t.date(),
        licences,
        zones,
        cfg.mining_classes | also_mining,
        height=loc.height[idx],  # the DEM hit's height: its vertical sigma is the DEM's
        sigma_z=np.full(idx.size, v.sigmas.dem_m) if sigma_z is None else sigma_z[idx],
    )
    for i, r in zip(idx, res, strict=True):
        out[i] = r
    return out


def _wants(objs: list[dict[str, Any]], loc: Located | None) -> list[Want]:
    """What each object needs of a track."""
    return [
        Want(
            o["class"],
            o.get("track_id"),
            (float(loc.lon[i]), float(loc.lat[i]))
            if loc is not None and loc.status[i] == "located"
            else None,
        )
        for i, o in enumerate(objs)
    ]


def _mark_fused(dets: list[DetRow], fusion: Fusion, loc: Located | None) -> None:
    """Each row's site track and position source; a fused row keeps its own terrain hit."""
    for i, (det, st, f) in enumerate(zip(dets, fusion.site_tracks, fusion.fused, strict=True)):
        det.site_track_id = st.id if st is not None else None
        if det.status != DetectionStatus.LOCATED or loc is None:
            continue
        det.position_source = FUSED if f is not None else SINGLE
        if f is not None:
            det.single_position = {
                "latitude": _num(loc.lat[i]),
                "longitude": _num(loc.lon[i]),
                "height_m": _num(loc.height[i]),
            }
            det.fusion = {
                "camera_ids": f.camera_ids,
                "detection_ids": f.detection_ids,
                "intersection_angle_deg": round(f.angle_deg, 3),
                "sigma_z_m": round(f.sigma_z, 3),
            }


_SEEN = ("last_seen_at", "last_latitude", "last_longitude", "detection_count")


def _pin_evidence(session: Session, det: DetRow, window_s: float) -> None:
    """Keep the frame of a camera that joins an alarm (its evidence, as the opener's is)."""
    frame = session.get(Frame, det.frame_id) if det.frame_id else None
    frame = frame or nearest_frame(session, det.camera_id, det.captured_at, window_s)
    if frame is not None:
        frame.is_evidence = True


def _apply_rules(
    session: Session,
    state: RuleState,
    dets: list[DetRow],
    tracks: list[Any],
    fusion: Fusion,
    gate: bool,
) -> None:
    """Run the alarm rule on each tracked detection, in batch order, on the lead track of
    its site track (one alarm per machine, whichever camera sees it); with `gate`, a
    physically implausible detection is stored but not judged."""
    with session.no_autoflush:
        for det, track, lead, st in zip(
            dets, tracks, fusion.leads, fusion.site_tracks, strict=True
        ):
            if track is None or lead is None:
                continue
            if gate and not physics.raises_alarms(det.plausibility):
                # the lead's own camera sees no machine: its streak starts again (as after an
                # uncertain one), so a car's first plausible sightings on two cameras do not
                # add up to an alarm; a partner camera's bad box (a machine half behind a
                # bench) does not break the lead's streak
                if lead is track:
                    lead.streak_key, lead.streak_count, lead.streak_started_at = None, 0, None
                continue
            if lead is not track:
                seen_by(track, det)
                # the lead keeps its own camera's last sighting: only its streak is shared
                own = tuple(getattr(lead, f) for f in _SEEN)
                alarm = apply(state, lead, det)
                for f, val in zip(_SEEN, own, strict=True):
                    setattr(lead, f, val)
            else:
                alarm = apply(state, lead, det)
            det.alarm_id = alarm.id if alarm else None
            if alarm is not None and st is not None:
                alarm.site_track_id = st.id
                if det.camera_id not in (alarm.camera_ids or []):
                    alarm.camera_ids = sorted({*(alarm.camera_ids or []), det.camera_id})
                    _pin_evidence(session, det, state.rules.evidence_window_s)
        # the same columns for every track: the flush sends one executemany
        every = [*tracks, *fusion.leads]
        for tr in {id(t): t for t in every if t is not None}.values():
            for f in TRACK_FIELDS:
                flag_modified(tr, f)


def ingest(
    session: Session, actor: str, body: dict[str, Any], key: str | None, cfg: IngestConfig
) -> dict[str, Any]:
    """Store one batch; the response per object (see DESIGN.md §9)."""
    st = camera_state(session, body["camera_id"])  # one query when nothing changed
    cam = st.camera
    if body["ptz"].get("moving"):
        raise InvalidError(
            "the head was moving (ptz.moving is true): a moving picture is not analysed; "
            "post the frame alone and send detections once the head has settled",
            ["body", "ptz", "moving"],
        )
    original = body
    ptz, _raw = native_ptz(st.calibration, body["ptz"], ("body", "ptz"))
    body = {**body, "ptz": ptz}
    _check(body, cam.image_width, cam.image_height, cfg.max_future_s)
    frame_id = body.get("frame_id")
    _check_frame(session, cam.id, frame_id)
    t: datetime = body["captured_at"]
    objs = body["objects"]
    end_stale(session, t, cfg.rules.episode.episode_timeout_s)
    uv = _ground_points(objs)
    v, loc, why = _locate(session, st, body, uv)
    episodes: dict[int, list[Alarm]] = {}
    site = v.site if v else None
    tracks = resolve_tracks(session, site, cam.id, _wants(objs, loc), t, cfg.gates, episodes)
    fusion = fuse(session, v, loc, objs, uv, tracks, t, cfg.fusion)
    for k, eps in episodes.items():  # a merge of site tracks may have ended or moved some
        episodes[k] = [a for a in eps if a.ended_at is None and a.track_id == k]
    merged = (
        {tr.id for tr in fusion.leads if tr is not None} & set(episodes) if fusion.merged else set()
    )
    for k in merged:  # a lead that took over open episodes
        session.flush()
        episodes[k] = list(
            session.scalars(select(Alarm).where(Alarm.track_id == k, Alarm.ended_at.is_(None)))
        )
    floc = with_fused(loc, fusion.fused) if loc is not None else None  # what the rule judges
    # the vertical sigma of a terrain hit: that of the layer it lies on (a survey patch's)
    sz = sigma_z(terrain_sigma(v, loc), fusion.fused) if v and loc is not None else None
    verdicts = (
        _classify(session, st, v, floc, objs, t, cfg, sz) if v and floc else [None] * len(objs)
    )
    for i, why_not in enumerate(fusion.contradicted):
        if why_not is not None and verdicts[i] is not None:
            verdicts[i] = Verdict(Relation.UNCERTAIN.value, reason=why_not)
    probe = (  # where trucks stand, as if mining equipment: the suspected-excavator hint
        _classify(session, st, v, floc, objs, t, cfg, sz, HINT_CLASSES)
        if v and floc and hints.wanted(objs, cfg.mining_classes)
        else None
    )
    opted = excavator_hint_mines(session, st.mines_gen) if probe else frozenset()
    verdicts, inside = hints.relabel(verdicts, probe, tracks, opted)
    dets = [
        _detection(cam.id, frame_id, t, body["ptz"], o, uv[i], floc, i, why, verdicts[i], tracks[i])
        for i, o in enumerate(objs)
    ]
    _mark_fused(dets, fusion, loc)
    hinted = hints.before(tracks)
    judged = physics.judge(
        v.model if v else None,
        objs,
        uv,
        loc,
        floc,
        tracks,
        inside,
        t,
        cfg.priors,
        v.sigmas.pixel_px if v else 1.0,
        v.site if v else None,
    )
    for det, j in zip(dets, judged, strict=True):
        det.plausibility = j.plausibility
        det.physics = {**j.physics, "reason": j.reason} if j.physics is not None else None
    hints.annotate(tracks, dets)
    state = RuleState(session, fusion.leads, cfg.rules, mine_rules(session, st.mines_gen), episodes)
    _apply_rules(session, state, dets, tracks, fusion, cfg.physics_gate)
    session.flush()  # new alarms and the tracks, before the rows that name them
    insert_rows(session, dets)  # one statement, ids included
    state.announce()
    hints.announce(session, hinted, tracks, dets)
    record_points(session, fusion.site_tracks, fusion.fused, dets)
    out = [_item(i, d) for i, d in enumerate(dets)]
    for item in out:
        if item["status"] == DetectionStatus.LOCATED:
            events.publish(
                session, EventType.DETECTION_LOCATED.value, {"camera_id": cam.id, **item}
            )
    response = {"camera_id": cam.id, "captured_at": t.isoformat(), "detections": out}
    if key is not None:
        idempotency.remember(session, actor, key, original, response)
    session.flush()
    return response
