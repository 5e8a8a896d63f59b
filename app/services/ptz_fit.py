"""A camera's PTZ mapping fitted from reference points reported in ONVIF units, stored as
a new calibration version (method `ptz_mapping`) with the points as its provenance."""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.errors import ConflictError, InvalidError
from app.geo.errors import GeoError
from app.geo.georef import ground_enu
from app.geo.ptz_fit import fit_mapping, native_pointing
from app.services import calibrations as cal_service
from app.services import camera_json
from app.services.cameras import get_camera
from app.services.ptz import mapping_of
from app.services.views import geo_error, site_for


def fit_and_store(
    session: Session, camera_id: int, body: dict[str, Any], actor: str
) -> dict[str, Any]:
    """Fit the mapping's pan and/or tilt to the points (the intrinsics, mount and zoom axis
    of the active version kept); store it as a new version unless `save` is false."""
    cam = get_camera(session, camera_id)
    active = cal_service.active_calibration(session, camera_id)
    if active is None:
        raise ConflictError(f"camera {camera_id} has no calibration: calibrate it first")
    intr, mount = cal_service.to_models(active)
    current = mapping_of(active)
    pts = body["points"]
    w, h = cam.image_width, cam.image_height
    raw = np.array([[p["pan"], p["tilt"], p["zoom"]] for p in pts], float)
    uv = np.array([[p["u"], p["v"]] for p in pts], float)
    for i, (u, v) in enumerate(uv):
        if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
            raise InvalidError(f"({u}, {v}) is outside the {w}x{h} image", ["body", "points", i])
    site = site_for(session, cam, active)
    heights = np.array([np.nan if p.get("height") is None else p["height"] for p in pts])
    enu, _ = ground_enu(
        site,
        np.array([p["longitude"] for p in pts]),
        np.array([p["latitude"] for p in pts]),
        heights,
    )
    native, rms = np.zeros((len(pts), 2)), np.zeros(len(pts))
    for i, p in enumerate(pts):
        try:
            zoom = current.zoom.apply(p["zoom"], "zoom") if current.space == "onvif" else p["zoom"]
        except GeoError as exc:
            raise InvalidError(exc.message, ["body", "points", i, "zoom"]) from exc
        pan, tilt, rms[i] = native_pointing(intr, mount, zoom, w, h, enu[i], uv[i])
        native[i] = (pan, tilt)
    try:
        res = fit_mapping(raw, native, rms, current, tuple(body["axes"]), body["table"])
    except GeoError as exc:
        raise geo_error(exc) from exc
    summary = {
        "ptz_mapping": camera_json.dump(res.mapping),
        "points": [
            {
                "native_pan": float(res.native[i, 0]),
                "native_tilt": float(res.native[i, 1]),
                "pixel_rms_px": float(rms[i]),
                "pan_residual_deg": float(res.axis_residual_deg[i, 0]),
                "tilt_residual_deg": float(res.axis_residual_deg[i, 1]),
            }
            for i in range(len(pts))
        ],
        "rms_residual_deg": float(np.sqrt(np.mean(res.axis_residual_deg**2))),
    }
    out: dict[str, Any] = {"fit": summary, "calibration": None}
    if body.get("save", True):
        data = camera_json.columns(camera_json.load(active))
        data["ptz_mapping"] = summary["ptz_mapping"]
        provenance = {
            "points": pts,
            "axes": body["axes"],
            "table": body["table"],
            "based_on_version": active.version,
            "result": summary,
        }
        out["calibration"] = cal_service.add_calibration(
            session, camera_id, data, actor, "ptz_mapping", provenance
        )
    return out
