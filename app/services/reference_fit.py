"""Mount from reference points: build the problem from a camera, fit, store a version."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.errors import InvalidError, loc_of
from app.geo.calib_report import reference_points_report
from app.geo.camera import Intrinsics, Mount
from app.geo.crs import parse_crs
from app.geo.datums import link_for
from app.geo.errors import GeoError
from app.geo.mount_fit import Problem, RefPoints, fit
from app.services import calibrations as cal_service
from app.services import camera_json
from app.services.cameras import get_camera
from app.services.datums import max_error_m, site_from_request
from app.services.views import geo_error, site_for

DEFAULT_HFOV_DEG = 60.0


def _intrinsics(
    body: dict[str, Any], base: dict[str, Any], free: list[str], w: int, h: int
) -> tuple[Intrinsics, str]:
    """Starting intrinsics: given, else the active calibration's, else a 60° guess."""
    if body.get("intrinsics"):
        return camera_json.intrinsics(body["intrinsics"], w, h), "request"
    if base.get("intrinsics"):
        return camera_json.intrinsics(base["intrinsics"], w, h), "active calibration"
    if "focal_scale" not in free:
        raise InvalidError(
            "the camera has no intrinsics yet: calibrate them, send `intrinsics`, or add "
            "focal_scale to `fit`",
            ["body", "fit"],
        )
    f = (w / 2) / math.tan(math.radians(DEFAULT_HFOV_DEG / 2))
    return Intrinsics.linear(f, f, (w - 1) / 2, (h - 1) / 2), f"{DEFAULT_HFOV_DEG:g}° guess"


def _to_wgs84(session: Session, body: dict[str, Any]) -> dict[str, Any] | None:
    """Give points given as x/y in `crs` their WGS84 latitude and longitude (in place);
    the datum transformation's record, or None when all points are WGS84."""
    pts = body["points"]
    xy = [i for i, p in enumerate(pts) if p.get("x") is not None]
    if not xy:
        return None
    if not body.get("crs"):
        raise InvalidError("points give x and y: say their crs", ["body", "crs"])
    site = site_from_request(session, body)
    xs = np.array([pts[i]["x"] for i in xy], float)
    ys = np.array([pts[i]["y"] for i in xy], float)
    try:
        link = link_for(parse_crs(body["crs"], "crs"), xs, ys, site, max_error_m())
        lon, lat = link.to_wgs84(xs, ys)
    except GeoError as exc:
        raise InvalidError(exc.message, ["body", *loc_of(exc.field)]) from exc
    for k, i in enumerate(xy):
        if not (np.isfinite(lon[k]) and np.isfinite(lat[k]) and abs(lat[k]) <= 90):
            raise InvalidError(
                f"x, y = {xs[k]}, {ys[k]} is not a place on Earth in {body['crs'][:80]}",
                ["body", "points", i],
            )
        pts[i] = {**pts[i], "longitude": float(lon[k]), "latitude": float(lat[k])}
    return link.record()


def _points(body: dict[str, Any], w: int, h: int) -> RefPoints:
    """Arrays of the request's points (pixels checked against the image)."""
    pts = body["points"]
    for i, p in enumerate(pts):
        for key, size in (("u", w), ("v", h)):
            if not -0.5 <= p[key] <= size - 0.5:
                raise InvalidError(
                    f"{key} = {p[key]} is outside the {w}x{h} image", ["body", "points", i, key]
                )

    def col(k: str) -> np.ndarray:
        return np.array([np.nan if p.get(k) is None else p[k] for p in pts], float)

    return RefPoints(
        col("pan"),
        col("tilt"),
        col("zoom"),
        col("u"),
        col("v"),
        col("longitude"),
        col("latitude"),
        col("height"),
        [p.get("label") for p in pts],
    )


def fit_and_store(
    session: Session, camera_id: int, body: dict[str, Any], actor: str
) -> dict[str, Any]:
    """Fit the chosen parameters; store a new calibration version unless `save` is false."""
    cam = get_camera(session, camera_id)
    active = cal_service.active_calibration(session, camera_id)
    base = cal_service.settings_of(active)
    w, h = cam.image_width, cam.image_height
    free = list(dict.fromkeys(body["fit"]))
    intr, intr_from = _intrinsics(body, base, free, w, h)
    start = {**base["mount"], **(body.get("initial_mount") or {})}
    mount: Mount = camera_json.parse(Mount, start, ("body", "initial_mount"))
    site = site_for(session, cam, active)
    datum = _to_wgs84(session, body)
    pts = _points(body, w, h)
    missing = ~np.isfinite(pts.height)
    if missing.any():
        e, n = site.frame.lonlat_to_enu(pts.lon[missing], pts.lat[missing])
        heights = pts.height.copy()
        heights[missing] = site.frame.ground_height(e, n)
        pts = RefPoints(
            pts.pan, pts.tilt, pts.zoom, pts.u, pts.v, pts.lon, pts.lat, heights, pts.labels
        )
    prob = Problem(site, intr, mount, w, h, tuple(free))
    try:
        res = fit(prob, pts, body["loss"], body.get("f_scale_px"), base["pixel_sigma_px"])
    except GeoError as exc:
        raise geo_error(exc) from exc
    summary = res.summary()
    summary["intrinsics_from"] = intr_from
    summary["heights_from_dem"] = [int(i) for i in np.flatnonzero(missing)]
    summary["datum_transformation"] = datum
    intrinsics = camera_json.dump(res.intr)
    out: dict[str, Any] = {"fit": summary, "calibration": None}
    if not body.get("save", True):
        return out
    fx = float(res.intr.at(float(np.median(pts.zoom)))[0][0, 0])
    angular = max(
        [math.degrees(res.rms_px / fx)]
        + [p["std_error"] for p in res.parameters if p["unit"] == "deg" and p["std_error"]]
    )
    data = {
        **base,
        "intrinsics": intrinsics,
        "mount": camera_json.canonical_mount(camera_json.dump(res.mount)),
        "position": res.position or base.get("position"),
        "calibration_sigma_deg": min(max(angular, 0.005), 10.0),
    }
    provenance = {
        "fit": free,
        "loss": res.loss,
        "inputs": {"points": body["points"], "initial_mount": body.get("initial_mount")},
        "result": summary,
        "based_on_version": active.version if active else None,
    }
    report = reference_points_report(w, h, res.points, res.rms_px)
    out["calibration"] = cal_service.add_calibration(
        session, camera_id, data, actor, "reference_points", provenance, report
    )
    return out
