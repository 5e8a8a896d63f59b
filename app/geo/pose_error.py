"""A measured rotation between a reference view and a new frame, as the camera's pose error
in PTZ terms: the change of the mount's azimuth offset, tilt offset and roll.

The reference view's rotation R_ref = rotation(mount, pan_ref, tilt_ref) is taken as true
(it was captured right after the calibration). A registration gives r (camera_ref →
camera_new, b_new = r·b_ref), so the new frame's true world → camera rotation is
R_true = r·R_ref. The error is the (Δazimuth, Δtilt, Δroll) with
rotation(mount + Δ, pan_new, tilt_new) = R_true, found by least squares on the rotation
vector of rotation(mount + Δ, ...)·R_trueᵀ; what is left is `residual_deg` (≈ 0 unless the
head is near a singular pose, tilt ±90°).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from app.geo.camera import Mount, rotation


@dataclass(frozen=True)
class PoseError:
    """What to add to the mount's azimuth offset, tilt offset and roll (degrees)."""

    pan_deg: float
    tilt_deg: float
    roll_deg: float
    residual_deg: float  # the rotation angle the three cannot explain


def corrected(mount: Mount, err: PoseError) -> Mount:
    """The mount with the pose error applied (the camera as it truly points)."""
    return replace(
        mount,
        azimuth_offset_deg=mount.azimuth_offset_deg + err.pan_deg,
        tilt_offset_deg=mount.tilt_offset_deg + err.tilt_deg,
        roll_deg=mount.roll_deg + err.roll_deg,
    )


def pose_error(
    mount: Mount, ref_pt: Sequence[float], new_pt: Sequence[float], r: np.ndarray
) -> PoseError:
    """The pose error of the new frame: ref_pt, new_pt are (pan, tilt) readings (native
    degrees; a third item such as zoom is ignored), r the measured camera_ref → camera_new
    rotation."""
    r = np.asarray(r, float)
    if r.shape != (3, 3) or not np.isfinite(r).all():
        raise ValueError("r must be a finite 3x3 rotation (a refused estimate has none)")
    r_ref = rotation(mount, float(ref_pt[0]), float(ref_pt[1]))
    r_true = r @ r_ref
    pan, tilt = float(new_pt[0]), float(new_pt[1])

    def fun(x: np.ndarray) -> np.ndarray:
        err = PoseError(float(x[0]), float(x[1]), float(x[2]), 0.0)
        m = rotation(corrected(mount, err), pan, tilt) @ r_true.T
        return Rotation.from_matrix(m).as_rotvec(degrees=True)

    sol = least_squares(fun, np.zeros(3), xtol=1e-12, ftol=1e-12, gtol=1e-12)
    x = sol.x
    return PoseError(float(x[0]), float(x[1]), float(x[2]), float(np.linalg.norm(sol.fun)))


def metres_at(err: PoseError, range_m: float, depression_deg: float) -> float:
    """How far the ground point seen at slant range `range_m`, `depression_deg` below the
    horizontal, moves on flat ground when the camera truly points as `err` says.

    With h = s·sin δ the camera's height above the point and d = s·cos δ its horizontal
    distance (s the slant range, δ the depression):
    - across the line of sight, a pan error Δθ turns the point about the vertical through
      the camera, on a circle of radius d: a = d·Δθ (radians) = s·cos δ·Δθ;
    - along it, the ray's true depression is δ − Δφ (a camera tilted up by Δφ looks
      further), so the ground distance becomes h / tan(δ − Δφ): b = |h/tan(δ − Δφ) − d|,
      ≈ s·Δφ / sin δ for small Δφ (d = h/tan δ, ∂d/∂δ = −h/sin²δ): at 2 km from a 50 m
      mast 0.05° is 69.8 m linearised, 72.4 m exactly (looking higher), 67.5 m (lower);
      infinite when δ − Δφ ≤ 0 (the ray no longer reaches the ground).
    The roll moves nothing at the image centre and is left out. Returns √(a² + b²).
    """
    s = float(range_m)
    dep = math.radians(depression_deg)
    h, d = s * math.sin(dep), s * math.cos(dep)
    across = d * math.radians(abs(err.pan_deg))
    true_dep = dep - math.radians(err.tilt_deg)
    if true_dep <= 0:
        return math.inf
    along = abs(h / math.tan(true_dep) - d)
    return math.hypot(across, along)
