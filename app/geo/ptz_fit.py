"""A PTZ mapping fitted from reference points: for each point seen at a reported (ONVIF)
reading, the native pan and tilt at which the calibrated camera sees that ground point at
that pixel; then each axis fitted to (reported, native) pairs (app/geo/ptz_mapping.fit_axis:
direction, offset and scale, or a table)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.errors import GeoError
from app.geo.ptz_mapping import PtzMapping, fit_axis

MAX_POINT_RMS_PX = 0.5  # a point whose pixel cannot be reached this closely is refused


def _start(
    intr: Intrinsics, mount: Mount, zoom: float, enu: np.ndarray, uv: np.ndarray
) -> np.ndarray:
    """Native (pan, tilt) that roughly puts the point at the pixel (small-angle offsets)."""
    k, _ = intr.at(zoom)
    az = math.degrees(math.atan2(enu[0], enu[1]))
    el = math.degrees(math.atan2(enu[2], math.hypot(enu[0], enu[1])))
    d_az = math.degrees(math.atan((uv[0] - k[0, 2]) / k[0, 0])) / max(
        math.cos(math.radians(el)), 0.1
    )
    d_el = -math.degrees(math.atan((uv[1] - k[1, 2]) / k[1, 1]))
    pan = (az - d_az - mount.azimuth_offset_deg) * mount.pan_sign
    tilt = (el - d_el - mount.tilt_offset_deg) * mount.tilt_sign
    return np.array([(pan + 180.0) % 360.0 - 180.0, tilt])


def native_pointing(
    intr: Intrinsics,
    mount: Mount,
    zoom: float,
    width: int,
    height: int,
    enu: np.ndarray,
    uv: np.ndarray,
) -> tuple[float, float, float]:
    """(pan, tilt, rms px): the native reading at which the camera sees the ENU point at
    pixel uv (least squares on the reprojection, from a small-angle start)."""

    def res(x: np.ndarray) -> np.ndarray:
        try:
            cam = CameraModel.at_ptz(intr, mount, x[0], x[1], zoom, width, height)
        except GeoError:
            return np.array([1e6, 1e6])
        p, depth = cam.project_enu(enu[None, :])
        if not depth[0] > 0 or not np.isfinite(p).all():
            return np.array([1e6, 1e6])
        return p[0] - uv

    sol = least_squares(res, _start(intr, mount, zoom, enu, uv), x_scale=0.1, xtol=1e-12)
    rms = float(np.sqrt(np.mean(sol.fun**2)))
    return float(sol.x[0]), float(sol.x[1]), rms


@dataclass(frozen=True)
class MappingFit:
    """The fitted mapping and each point's native reading and residual."""

    mapping: PtzMapping
    native: np.ndarray  # (n, 2) pan, tilt
    point_rms_px: np.ndarray  # (n,)
    axis_residual_deg: np.ndarray  # (n, 2): native − mapping(raw) after the fit


def fit_mapping(
    raw: np.ndarray,
    native: np.ndarray,
    rms_px: np.ndarray,
    current: PtzMapping,
    axes: tuple[str, ...] = ("pan", "tilt"),
    table: bool = False,
) -> MappingFit:
    """Fit the chosen axes of a mapping to (raw (n, 3), native (n, 2)) pairs; the other axes
    (and zoom) keep the current mapping. Pans are unwrapped along the raw axis first."""
    bad = np.flatnonzero(~(rms_px <= MAX_POINT_RMS_PX))
    if bad.size:
        raise GeoError(
            f"point {int(bad[0])} cannot be seen at its pixel from any pan and tilt "
            f"({rms_px[bad[0]]:.2f} px off): check its position and pixel",
            f"points.{int(bad[0])}",
        )
    nat = native.copy()
    order = np.argsort(raw[:, 0])
    nat[order, 0] = np.degrees(np.unwrap(np.radians(nat[order, 0])))
    out = current if current.space == "onvif" else PtzMapping()
    for i, name in enumerate(("pan", "tilt")):
        if name in axes:
            ax = getattr(out, name)
            out = replace(
                out, **{name: fit_axis(raw[:, i], nat[:, i], (ax.raw_min, ax.raw_max), table)}
            )
    pan_d = nat[:, 0] - [out.pan.apply(float(r), "pan") for r in raw[:, 0]]
    resid = np.column_stack(
        [
            (pan_d + 180.0) % 360.0 - 180.0,
            nat[:, 1] - [out.tilt.apply(float(r), "tilt") for r in raw[:, 1]],
        ]
    )
    return MappingFit(out, nat, rms_px, resid)
