"""Detection batches: locate, classify, track, raise alarms and store, all in one unit of work."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import flag_modified

from app.db.alarm_models import Alarm
from app.db.detection_models import Detection, IdempotencyRecord, Track
from app.db.frame_models import Frame
from app.db.pagination import paginate
from app.errors import ConflictError, InvalidError
from app.geo.georef import Located, locate
from app.rules.relations import Verdict, classify
from app.services import events
from app.services.alarm_rules import Rules, RuleState, Want, apply, end_stale, resolve_tracks
from app.services.area_index import areas_near, mine_rules
from app.services.auth import Principal
from app.services.camera_cache import CameraState, camera_state
from app.services.det_rows import DetRow, insert_rows
from app.services.views import View, view_of

TRACK_STATE = (
    "last_seen_at",
    "last_latitude",
    "last_longitude",
    "detection_count",
    "streak_key",
    "streak_count",
    "streak_started_at",
)


@dataclass(frozen=True)
class IngestConfig:
    """What ingest needs from the settings."""

    rules: Rules
    mining_classes: frozenset[str]
    max_future_s: float


def body_hash(body: dict[str, Any]) -> str:
    """SHA-256 of a request body in canonical JSON."""
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()


def idempotency_scope(who: Principal) -> str:
    """Whose Idempotency-Keys these are: a key's or user's id (names repeat), or bootstrap."""
    if who.kind == "key" and who.key_id is not None:
        return f"key#{who.key_id}"
    if who.kind == "user" and who.user_id is not None:
        return f"user#{who.user_id}"
    return f"{who.kind}#"


def replay(session: Session, actor: str, key: str, sha: str) -> dict[str, Any] | None:
    """The stored response of an earlier request with this key; 409 if its body differed."""
    rec = session.scalar(
        select(IdempotencyRecord).where(
            IdempotencyRecord.actor == actor, IdempotencyRecord.key == key
        )
    )
    if rec is None:
        return None
    if rec.body_sha256 != sha:
        raise ConflictError("this Idempotency-Key was used with a different request body")
    return rec.response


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
        v = view_of(session, st.camera, st.calibration, st.dem, p["pan"], p["tilt"], p["zoom"])
    except ConflictError:
        return None, None, "the camera has no calibration"
    except InvalidError as exc:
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
        status="located" if located else "unlocated",
        reason=reason,
        latitude=val(loc.lat) if loc else None,
        longitude=val(loc.lon) if loc else None,
        height_m=val(loc.height) if loc else None,
        range_m=val(loc.range_m) if loc else None,
        uncertainty=unc,
        relation=vd.relation if vd else "unlocated",
        mine_id=vd.mine_id if vd else None,
        zone_id=vd.zone_id if vd else None,
        distance_m=vd.distance_m if vd else None,
        p_outside=vd.p_outside if vd else None,
        track_id=track.id if track else None,
    )


def _item(i: int, det: DetRow) -> dict[str, Any]:
    """The response entry of one stored detection."""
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
        "distance_to_boundary_m": det.distance_m,
        "uncertainty": det.uncertainty,
        "p_outside": det.p_outside,
        "track_id": det.track_id,
        "alarm_id": det.alarm_id,
    }


def ingest(
    session: Session, actor: str, body: dict[str, Any], key: str | None, cfg: IngestConfig
) -> dict[str, Any]:
    """Store one batch; the response per object (see DESIGN.md §9)."""
    st = camera_state(session, body["camera_id"])  # one query when nothing changed
    cam = st.camera
    _check(body, cam.image_width, cam.image_height, cfg.max_future_s)
    frame_id = body.get("frame_id")
    if frame_id is not None:
        f = session.get(Frame, frame_id)
        if f is None or f.camera_id != cam.id:
            raise InvalidError(f"camera {cam.id} has no frame {frame_id}", ["body", "frame_id"])
    t: datetime = body["captured_at"]
    objs = body["objects"]
    end_stale(session, t, cfg.rules.episode_timeout_s)
    uv = np.array(
        [o["ground_point"] or [(o["bbox"][0] + o["bbox"][2]) / 2, o["bbox"][3]] for o in objs],
        float,
    )
    v, loc, why = _locate(session, st, body, uv)
    verdicts: list[Any] = [None] * len(objs)
    if loc is not None and v is not None:
        ok = np.array([s == "located" for s in loc.status])
        if ok.any():
            idx = np.flatnonzero(ok)
            licences, zones = areas_near(
                session, v.site, cam, loc.lon[idx], loc.lat[idx], (st.mines_gen, st.zones_gen)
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
                cfg.mining_classes,
            )
            for i, r in zip(idx, res, strict=True):
                verdicts[i] = r
    located_mask = [loc is not None and loc.status[i] == "located" for i in range(len(objs))]
    wants = [
        Want(
            o["class"],
            o.get("track_id"),
            (float(loc.lon[i]), float(loc.lat[i])) if located_mask[i] and loc is not None else None,
        )
        for i, o in enumerate(objs)
    ]
    episodes: dict[int, list[Alarm]] = {}
    tracks = resolve_tracks(session, v.site if v else None, cam.id, wants, t, cfg.rules, episodes)
    dets = [
        _detection(cam.id, frame_id, t, body["ptz"], o, uv[i], loc, i, why, verdicts[i], tracks[i])
        for i, o in enumerate(objs)
    ]
    state = RuleState(session, tracks, cfg.rules, mine_rules(session, st.mines_gen), episodes)
    with session.no_autoflush:
        for det, track in zip(dets, tracks, strict=True):
            if track is not None:
                alarm = apply(state, track, det)
                det.alarm_id = alarm.id if alarm else None
        # the same columns for every track: the flush sends one executemany
        for tr in {id(t): t for t in tracks if t is not None}.values():
            for f in TRACK_STATE:
                flag_modified(tr, f)
    session.flush()
    insert_rows(session, [d for d in dets if d.id is None])  # one statement, ids included
    out = [_item(i, d) for i, d in enumerate(dets)]
    for item in out:
        if item["status"] == "located":
            events.publish(session, "detection.located", {"camera_id": cam.id, **item})
    response = {"camera_id": cam.id, "captured_at": t.isoformat(), "detections": out}
    if key is not None:
        session.add(
            IdempotencyRecord(
                actor=actor,
                key=key,
                body_sha256=body_hash(body),
                status_code=201,
                response=response,
            )
        )
    session.flush()
    return response


def list_detections(
    session: Session,
    camera_id: int | None,
    relation: str | None,
    since: datetime | None,
    cursor: str | None,
    limit: int,
) -> tuple[list[Detection], str | None]:
    """Stored detections, newest first, filtered."""
    stmt = select(Detection)
    if camera_id is not None:
        stmt = stmt.where(Detection.camera_id == camera_id)
    if relation is not None:
        stmt = stmt.where(Detection.relation == relation)
    if since is not None:
        stmt = stmt.where(Detection.captured_at >= since)
    return paginate(session, stmt, Detection.id, cursor, limit, descending=True)
