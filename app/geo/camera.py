"""PTZ camera model: intrinsics by zoom, mount and PTZ rotation, pixels <-> rays (OpenCV).

Frames. World is east-north-up (ENU) at the camera. Camera axes follow OpenCV: x right,
y down, z forward. `R` maps world vectors to camera vectors (its rows are the camera axes
expressed in ENU).

Rotation chain, world -> camera:  R = R_roll · R_ptz(θ, φ) · R_mount

- R_mount: the pan axis leans from the vertical by τ = mount_tilt_deg towards the azimuth
  α = mount_tilt_azimuth_deg. The head frame is ENU rotated about k = up × a (a = the
  horizontal unit vector at azimuth α) by +τ, which carries "up" towards a. A world vector
  in head coordinates is R_tilt(k, τ)ᵀ · v, so R_mount = R_tilt(k, τ)ᵀ. τ = 0: identity.
- R_ptz: in the head frame, θ = azimuth_offset_deg + pan_sign·pan (clockwise from north)
  and φ = tilt_offset_deg + tilt_sign·tilt (above the horizontal) give, per DESIGN.md §4,
  z = (sin θ cos φ, cos θ cos φ, sin φ), x = (cos θ, −sin θ, 0), y = z × x; rows x, y, z.
- R_roll: a rotation of the image about the optical axis by ρ = roll_deg. Positive ρ turns
  the camera's x axis towards its y axis (clockwise as seen from behind the camera), so the
  scene appears turned counter-clockwise in the picture:
  x' = cos ρ·x + sin ρ·y,  y' = −sin ρ·x + cos ρ·y,  z' = z.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from typing import Annotated, Literal

import cv2
import numpy as np
from annotated_types import Ge, Gt, Le, MaxLen, MinLen, doc

from app.geo.errors import GeoError

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)

# The parameters' bounds and meaning, declared once. The API's request and answer models
# and the validator of stored calibrations are derived from these dataclasses
# (app/services/camera_json.py): a field added here appears in the API and the stored JSON.
# A calibration version as a whole (intrinsics, mount, refraction, sigmas) is in
# app/geo/calibration.py.
Zoom = Annotated[float, Gt(0), Le(1e4), doc("zoom reading")]
Focal = Annotated[float, Gt(1.0), Le(1e7), doc("focal length, pixels")]
Centre = Annotated[float, Ge(-1e5), Le(1e5), doc("principal point, pixels")]
Coeff = Annotated[float, Ge(-1e6), Le(1e6)]  # a telephoto Zhang fit gives |k3| > 1000
Dist = Annotated[
    tuple[Coeff, ...], MaxLen(5), doc("OpenCV distortion k1, k2, p1, p2, k3 (missing: 0)")
]
Sign = Literal[-1, 1]
NO_DIST = (0.0, 0.0, 0.0, 0.0, 0.0)


def dist5(dist: tuple[float, ...]) -> tuple[float, float, float, float, float]:
    """Up to five distortion coefficients as exactly five floats."""
    if len(dist) > 5:
        raise ValueError("dist has at most 5 coefficients (k1, k2, p1, p2, k3)")
    return tuple(float(v) for v in dist) + (0.0,) * (5 - len(dist))  # type: ignore[return-value]


def increasing(zooms: list[float], what: str) -> None:
    """Refuse a table whose zooms do not increase."""
    if any(b <= a for a, b in itertools.pairwise(zooms)):
        raise ValueError(f"{what} must have strictly increasing zoom")


@dataclass(frozen=True)
class ZoomStop:
    """Intrinsics measured at one zoom."""

    zoom: Zoom
    fx: Focal
    fy: Focal
    cx: Centre
    cy: Centre
    dist: Dist = NO_DIST

    def __post_init__(self) -> None:
        object.__setattr__(self, "dist", dist5(tuple(self.dist)))


class Intrinsics:
    """Zoom-dependent intrinsics: `LinearZoom` (fx = zoom·fx1) or a `ZoomTable`."""

    model: str

    @staticmethod
    def linear(
        fx1: float, fy1: float, cx: float, cy: float, dist: tuple[float, ...] = NO_DIST
    ) -> LinearZoom:
        """The source paper's f = z·f1 model."""
        return LinearZoom(fx1, fy1, cx, cy, tuple(dist))

    def scaled(self, factor: float) -> Intrinsics:
        """The same model with every focal length multiplied by `factor`."""
        raise NotImplementedError

    def zoom_range(self) -> tuple[float, float]:
        """Zooms this model may be asked for."""
        raise NotImplementedError

    def at(self, zoom: float) -> tuple[np.ndarray, np.ndarray]:
        """(K, dist) at a zoom (GeoError naming ptz.zoom outside the calibrated range)."""
        lo, hi = self.zoom_range()
        if not (math.isfinite(zoom) and lo - 1e-9 <= zoom <= hi + 1e-9):
            raise GeoError(f"zoom {zoom} is outside the calibrated range [{lo}, {hi}]", "ptz.zoom")
        fx, fy, cx, cy, dist = self._at(zoom)
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return k, np.array(dist, float)

    def _at(self, zoom: float) -> tuple[float, float, float, float, tuple[float, ...]]:
        """fx, fy, cx, cy, dist at a zoom inside the range."""
        raise NotImplementedError


@dataclass(frozen=True)
class LinearZoom(Intrinsics):
    """fx = zoom · fx1, fy = zoom · fy1 (the source paper's f = z·f1); the rest fixed."""

    model: Literal["linear_zoom"] = field(default="linear_zoom", init=False)
    fx1: Annotated[Focal, doc("at zoom 1")]
    fy1: Annotated[Focal, doc("at zoom 1")]
    cx: Centre
    cy: Centre
    dist: Dist = NO_DIST

    def __post_init__(self) -> None:
        object.__setattr__(self, "dist", dist5(tuple(self.dist)))

    @property
    def stops(self) -> tuple[ZoomStop, ...]:
        """The model as its one stop at zoom 1."""
        return (ZoomStop(1.0, self.fx1, self.fy1, self.cx, self.cy, self.dist),)

    def scaled(self, factor: float) -> LinearZoom:
        """The same model with every focal length multiplied by `factor`."""
        return replace(self, fx1=self.fx1 * factor, fy1=self.fy1 * factor)

    def zoom_range(self) -> tuple[float, float]:
        """Zooms this model may be asked for."""
        return (1e-3, 1e4)

    def _at(self, zoom: float) -> tuple[float, float, float, float, tuple[float, ...]]:
        return zoom * self.fx1, zoom * self.fy1, self.cx, self.cy, self.dist


@dataclass(frozen=True)
class ZoomTable(Intrinsics):
    """Stops at increasing zooms; fx, fy interpolate in log space, the rest linearly."""

    model: Literal["zoom_table"] = field(default="zoom_table", init=False)
    stops: Annotated[tuple[ZoomStop, ...], MinLen(1), MaxLen(200)]

    def __post_init__(self) -> None:
        object.__setattr__(self, "stops", tuple(self.stops))
        if not self.stops:
            raise ValueError("stops must have at least one stop")
        increasing([s.zoom for s in self.stops], "stops")

    def scaled(self, factor: float) -> ZoomTable:
        """The same model with every focal length multiplied by `factor`."""
        return ZoomTable(tuple(replace(s, fx=s.fx * factor, fy=s.fy * factor) for s in self.stops))

    def zoom_range(self) -> tuple[float, float]:
        """Zooms this model may be asked for."""
        return (self.stops[0].zoom, self.stops[-1].zoom)

    def _at(self, zoom: float) -> tuple[float, float, float, float, tuple[float, ...]]:
        """log fx, log fy linear in log zoom; the rest linear in zoom."""
        zs = np.array([s.zoom for s in self.stops])
        i = int(np.clip(np.searchsorted(zs, zoom) - 1, 0, len(zs) - 2)) if len(zs) > 1 else 0
        a, b = self.stops[i], self.stops[min(i + 1, len(zs) - 1)]
        w = 0.0 if b.zoom == a.zoom else (zoom - a.zoom) / (b.zoom - a.zoom)
        # log f is linear in log zoom, so an optical zoom (f ∝ zoom) is reproduced exactly
        wl = 0.0 if b.zoom == a.zoom else math.log(zoom / a.zoom) / math.log(b.zoom / a.zoom)
        fx = math.exp((1 - wl) * math.log(a.fx) + wl * math.log(b.fx))
        fy = math.exp((1 - wl) * math.log(a.fy) + wl * math.log(b.fy))
        cx, cy = (1 - w) * a.cx + w * b.cx, (1 - w) * a.cy + w * b.cy
        dist = (1 - w) * np.array(a.dist, float) + w * np.array(b.dist, float)
        return fx, fy, cx, cy, tuple(dist)


Deg = Annotated[float, doc("degrees")]


@dataclass(frozen=True)
class Mount:
    """How PTZ readings become angles (DESIGN.md §4)."""

    azimuth_offset_deg: Annotated[Deg, Ge(-720), Le(720), doc("θ = offset + pan_sign·pan")] = 0.0
    pan_sign: Sign = 1
    tilt_offset_deg: Annotated[Deg, Ge(-720), Le(720), doc("φ = offset + tilt_sign·tilt")] = 0.0
    tilt_sign: Sign = 1
    roll_deg: Annotated[Deg, Ge(-180), Le(180), doc("image rotation about the axis")] = 0.0
    mount_tilt_deg: Annotated[Deg, Ge(0), Le(45), doc("lean of the pan axis")] = 0.0
    mount_tilt_azimuth_deg: Annotated[Deg, Ge(-360), Le(360), doc("towards which")] = 0.0

    def angles(self, pan: float, tilt: float) -> tuple[float, float]:
        """(azimuth θ, elevation φ) in degrees for a PTZ reading."""
        return (
            self.azimuth_offset_deg + self.pan_sign * pan,
            self.tilt_offset_deg + self.tilt_sign * tilt,
        )


def _axis_angle(k: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix about unit axis k by `angle` radians."""
    kx, ky, kz = k
    kmat = np.array([[0, -kz, ky], [kz, 0, -kx], [-ky, kx, 0]])
    return np.eye(3) + math.sin(angle) * kmat + (1 - math.cos(angle)) * kmat @ kmat


def rotation(mount: Mount, pan: float, tilt: float) -> np.ndarray:
    """World (ENU) -> camera rotation for a PTZ reading; see the module docstring."""
    th, ph = (math.radians(a) for a in mount.angles(pan, tilt))
    z = np.array([math.sin(th) * math.cos(ph), math.cos(th) * math.cos(ph), math.sin(ph)])
    x = np.array([math.cos(th), -math.sin(th), 0.0])
    y = np.cross(z, x)
    r = np.vstack([x, y, z])
    rho = math.radians(mount.roll_deg)
    if rho:
        c, s = math.cos(rho), math.sin(rho)
        r = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) @ r
    tau = math.radians(mount.mount_tilt_deg)
    if tau:
        al = math.radians(mount.mount_tilt_azimuth_deg)
        a = np.array([math.sin(al), math.cos(al), 0.0])
        k = np.cross([0.0, 0.0, 1.0], a)
        r = r @ _axis_angle(k, tau).T
    return r


@dataclass(frozen=True)
class CameraModel:
    """A calibrated camera at one PTZ state: K, distortion, R, image size."""

    k: np.ndarray
    dist: np.ndarray
    r: np.ndarray
    width: int
    height: int

    @staticmethod
    def at_ptz(
        intr: Intrinsics,
        mount: Mount,
        pan: float,
        tilt: float,
        zoom: float,
        width: int,
        height: int,
    ) -> CameraModel:
        """The model at a PTZ state."""
        for name, v in (("pan", pan), ("tilt", tilt), ("zoom", zoom)):
            if not math.isfinite(v):
                raise GeoError(f"{name} must be a finite number", f"ptz.{name}")
        _, el = mount.angles(pan, tilt)
        if not -90.0 <= el <= 90.0:
            raise GeoError(f"tilt {tilt} gives elevation {el:.3f}°, outside [-90, 90]", "ptz.tilt")
        if zoom <= 0:
            raise GeoError("zoom must be positive", "ptz.zoom")
        k, dist = intr.at(zoom)
        return CameraModel(k, dist, rotation(mount, pan, tilt), width, height)

    def pixels_to_rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions in ENU for (n, 2) pixels (distortion removed with OpenCV)."""
        pts = np.asarray(uv, np.float64).reshape(-1, 1, 2)
        if np.any(self.dist):
            norm = cv2.undistortPoints(
                pts, self.k, self.dist, None, None, None, _UNDISTORT_CRITERIA
            ).reshape(-1, 2)
        else:
            norm = (pts.reshape(-1, 2) - self.k[:2, 2]) / np.diag(self.k)[:2]
        cam = np.column_stack([norm, np.ones(len(norm))])
        world = cam @ self.r  # = (Rᵀ · cam_i) for each row
        return world / np.linalg.norm(world, axis=1, keepdims=True)

    def project_enu(self, enu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (n, 2) of ENU points and their depth along the optical axis."""
        cam = np.asarray(enu, float) @ self.r.T
        depth = cam[:, 2]
        uv = np.full((len(cam), 2), np.nan)
        front = depth > 1e-9
        if front.any() and not np.any(self.dist):  # pinhole: OpenCV's formula, vectorised
            c = cam[front]
            uv[front, 0] = self.k[0, 0] * c[:, 0] / c[:, 2] + self.k[0, 2]
            uv[front, 1] = self.k[1, 1] * c[:, 1] / c[:, 2] + self.k[1, 2]
        elif front.any():
            pts, _ = cv2.projectPoints(
                cam[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.k, self.dist
            )
            uv[front] = pts.reshape(-1, 2)
        return uv, depth

    def view_angles(self) -> tuple[float, float, float]:
        """Azimuth and elevation of the optical axis and the horizontal field of view (°)."""
        e, n, u = self.r[2]  # the camera's z axis in ENU
        az = math.degrees(math.atan2(e, n)) % 360.0
        el = math.degrees(math.asin(max(-1.0, min(1.0, u))))
        return az, el, math.degrees(2 * math.atan(self.width / 2 / self.k[0, 0]))

    def in_frame(self, uv: np.ndarray) -> np.ndarray:
        """True for pixels inside the image (pixel centres 0..W-1, edges at ±0.5)."""
        u, v = uv[:, 0], uv[:, 1]
        return (u >= -0.5) & (u <= self.width - 0.5) & (v >= -0.5) & (v <= self.height - 0.5)
