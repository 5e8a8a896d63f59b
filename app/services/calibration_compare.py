"""Compare two calibration versions: what changed, and how far it moves things on the ground."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.db.models import CameraCalibration
from app.errors import InvalidError
from app.geo.georef import locate
from app.services import calibrations as cal_service
from app.services import camera_json
from app.services.views import view

GRID = (7, 5)


def _flat(prefix: str, d: Any, out: dict[str, Any]) -> None:
    """Flatten nested dicts/lists into dotted keys."""
    if isinstance(d, dict):
        for k, v in d.items():
            _flat(f"{prefix}.{k}" if prefix else k, v, out)
    elif isinstance(d, list) and d and isinstance(d[0], dict):
        for i, v in enumerate(d):
            _flat(f"{prefix}[{i}]", v, out)
    else:
        out[prefix] = d


def _changes(a: CameraCalibration, b: CameraCalibration) -> list[dict[str, Any]]:
    """Every field whose value differs (the camera model as stored, and the method)."""
    fa: dict[str, Any] = {}
    fb: dict[str, Any] = {}
    for row, out in ((a, fa), (b, fb)):
        _flat("", {**camera_json.columns(camera_json.load(row)), "method": row.method}, out)
    return [
        {"field": k, "a": fa.get(k), "b": fb.get(k)}
        for k in sorted(set(fa) | set(fb))
        if fa.get(k) != fb.get(k)
    ]


def _default_zoom(cal: CameraCalibration) -> float:
    """A zoom every version can be asked for: 1 for the linear model, else the first stop."""
    lo, hi = camera_json.load(cal).intrinsics.zoom_range()
    return float(min(max(1.0, lo), hi))


def _stats(v: np.ndarray) -> dict[str, float | None]:
    """Median and maximum of the finite values."""
    v = v[np.isfinite(v)]
    return {
        "median": float(np.median(v)) if len(v) else None,
        "max": float(v.max()) if len(v) else None,
    }


def compare(
    session: Session,
    camera_id: int,
    va: int,
    vb: int,
    pan: float = 0.0,
    tilt: float = 0.0,
    zoom: float | None = None,
) -> dict[str, Any]:
    """Differences between versions a and b, and their effect over a 7x5 grid of pixels."""
    a = cal_service.get_version(session, camera_id, va)
    b = cal_service.get_version(session, camera_id, vb)
    if zoom is None:
        zoom = max(_default_zoom(a), _default_zoom(b))
    view_a = view(session, camera_id, pan, tilt, zoom, a)
    view_b = view(session, camera_id, pan, tilt, zoom, b)
    w, h = view_a.model.width, view_a.model.height
    uu, vv = np.meshgrid(
        np.linspace(0.05, 0.95, GRID[0]) * (w - 1), np.linspace(0.1, 0.95, GRID[1]) * (h - 1)
    )
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    la = locate(view_a.site, view_a.model, uv, with_uncertainty=False)
    lb = locate(view_b.site, view_b.model, uv, with_uncertainty=False)
    ea, na = view_a.site.frame.lonlat_to_enu(la.lon, la.lat)
    eb, nb = view_a.site.frame.lonlat_to_enu(lb.lon, lb.lat)
    shift = np.hypot(ea - eb, na - nb)
    za = view_a.model.r[2]
    zb = view_b.model.r[2]
    axis = math.degrees(math.acos(float(np.clip(za @ zb, -1.0, 1.0))))
    if not np.isfinite(shift).any() and la.status == lb.status and "located" not in la.status:
        note = "no pixel of the grid meets the ground at this PTZ state under either version"
    else:
        note = None
    return {
        "camera_id": camera_id,
        "a": va,
        "b": vb,
        "ptz": {"pan": pan, "tilt": tilt, "zoom": zoom},
        "changes": _changes(a, b),
        "optical_axis_angle_deg": axis,
        "ground_shift_m": {
            **_stats(shift),
            "pixels": len(uv),
            "located_by_both": int(np.isfinite(shift).sum()),
        },
        "note": note,
    }


def check_versions(va: int, vb: int) -> None:
    """Refuse comparing a version with itself."""
    if va == vb:
        raise InvalidError("a and b must be different versions", ["query", "b"])
