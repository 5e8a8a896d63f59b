""" "Look there": the PTZ reading that centres a ground point with a chosen field width — the
inverse of the camera model (app/geo/camera.py). The zoom gives the field width at the
point's slant range; the pan and tilt put the point on the principal point (least squares
on the reprojection, app/geo/ptz_fit.native_pointing)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.ptz_fit import native_pointing


@dataclass(frozen=True)
class Aim:
    """A PTZ reading that centres a point, and how it came out."""

    pan: float
    tilt: float
    zoom: float
    field_width_m: float  # the field width the zoom gives at the point (≠ asked when clamped)
    zoom_clamped: bool  # the zoom range could not give the asked width
    centre_error_px: float  # the point's distance from the principal point at this reading


def field_width(intr: Intrinsics, zoom: float, width_px: int, range_m: float) -> float:
    """Metres across the picture at `range_m` (a plane square to the optical axis)."""
    k, _ = intr.at(zoom)
    return range_m * width_px / float(k[0, 0])


def zoom_for_width(
    intr: Intrinsics,
    width_px: int,
    range_m: float,
    width_m: float,
    limits: tuple[float, float] | None = None,
) -> tuple[float, bool]:
    """(zoom, clamped): the zoom whose picture is `width_m` across at `range_m` (focal length
    grows with zoom; bisection in log zoom over the lens's range, within `limits`)."""
    lo, hi = intr.zoom_range()
    if limits is not None:
        lo, hi = max(lo, min(limits)), min(hi, max(limits))
    if field_width(intr, lo, width_px, range_m) <= width_m:
        return lo, field_width(intr, lo, width_px, range_m) < width_m * 0.999
    if field_width(intr, hi, width_px, range_m) >= width_m:
        return hi, field_width(intr, hi, width_px, range_m) > width_m * 1.001
    a, b = math.log(lo), math.log(hi)
    for _ in range(60):
        m = (a + b) / 2
        if field_width(intr, math.exp(m), width_px, range_m) > width_m:
            a = m
        else:
            b = m
    return math.exp((a + b) / 2), False


def aim_at(
    intr: Intrinsics,
    mount: Mount,
    width: int,
    height: int,
    enu: np.ndarray,
    field_width_m: float,
    zoom_limits: tuple[float, float] | None = None,
) -> Aim:
    """The native reading that centres the camera-frame ENU point with the asked width
    (the zoom within the lens's range and `zoom_limits`, e.g. the head's)."""
    rng = float(np.linalg.norm(enu))
    zoom, clamped = zoom_for_width(intr, width, rng, field_width_m, zoom_limits)
    k, _ = intr.at(zoom)
    centre = np.array([k[0, 2], k[1, 2]])
    pan, tilt, _ = native_pointing(intr, mount, zoom, width, height, np.asarray(enu, float), centre)
    pan = (pan + 180.0) % 360.0 - 180.0
    cam = CameraModel.at_ptz(intr, mount, pan, tilt, zoom, width, height)
    uv, _ = cam.project_enu(np.asarray(enu, float)[None, :])
    err = float(np.hypot(*(uv[0] - centre))) if np.isfinite(uv).all() else math.inf
    return Aim(pan, tilt, zoom, field_width(intr, zoom, width, rng), clamped, err)
