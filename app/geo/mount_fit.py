"""The camera mount (and optionally position, height, focal scale) from reference points.

Each reference point is a pixel (u, v) seen at a PTZ reading and the ground point it shows.
The fit minimises pixel residuals (model − observed) with robust least squares
(scipy.optimize.least_squares, trf). Free parameters are chosen from `FREE_CHOICES`:

- azimuth_offset, tilt_offset, roll (degrees), see DESIGN.md §4;
- mount_tilt: the lean of the pan axis as the rotation vector (east, north components in
  degrees), so a level mount is an ordinary point of the parameter space;
- camera_height (metres), camera_position (east, north shift in metres, in the camera's
  local frame; within the fit the shift is planar, which is exact to 1e-4 rad for shifts
  under a kilometre);
- focal_scale: ln of a factor applied to every focal length of the intrinsics.

pan_sign and tilt_sign are not fitted: they come from the starting mount.

When the camera's position or height is free, the pixels alone may put the camera under
the terrain (few points, DEM errors of metres, height and tilt trading off), and every ray
of such a camera starts inside the DEM (raycast: `below_terrain`). A soft one-sided
penalty keeps it out: one extra residual w·ε·softplus(x/ε) with x = ground +
GROUND_CLEARANCE_M − camera height, ground the DEM under the fitted position, w =
GROUND_PENALTY_PX_PER_M and ε = GROUND_SMOOTHING_M: w·x below the floor, vanishing above
it (under 1e-3 px a metre above, e^-650 for a camera 65 m up), so a fit that is already
above the DEM is unchanged. The smoothing matters: with a sharp max(0, x) the optimum sits
on the kink and trf crawls (1600 evaluations instead of 60 on the Aletsch folds).
It is soft, a plain squared residual rather than a bound, so that a wrong DEM is not turned
into a hard failure and a camera that the pixels really want deep underground shows as a
poor fit (a large RMS) rather than a silent clamp. It is kept out of the robust loss (which
only the pixel residuals go through): under soft_l1 a single penalty residual would count
as one outlying observation and be overruled by the pixels. 100 px per metre makes a
decimetre under the floor cost as much as a 10 px miss on one point, well above the pixel
noise of a reference-point fit (a few px): points that pull the camera tens of metres
underground leave it within half a metre of the floor (at 10 px/m they left it metres
under, still below the DEM), while a fit above the floor never feels it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares

from app.geo.camera import CameraModel, Intrinsics, Mount, rotation
from app.geo.errors import GeoError
from app.geo.georef import Site
from app.geo.local import LocalFrame, curvature_coefficient, ground_scale
from app.geo.raycast import LOCATED, STATUS_NAMES, surface_height

FREE_CHOICES = (
    "azimuth_offset",
    "tilt_offset",
    "roll",
    "mount_tilt",
    "camera_height",
    "camera_position",
    "focal_scale",
)
_SLOTS = {
    "azimuth_offset": ("azimuth_offset_deg",),
    "tilt_offset": ("tilt_offset_deg",),
    "roll": ("roll_deg",),
    "mount_tilt": ("mount_tilt_east_deg", "mount_tilt_north_deg"),
    "camera_height": ("camera_height_m",),
    "camera_position": ("camera_shift_east_m", "camera_shift_north_m"),
    "focal_scale": ("log_focal_scale",),
}
NAMES = tuple(n for c in FREE_CHOICES for n in _SLOTS[c])
_STEP = np.array([1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-6])
_ROTATION_ONLY = {"azimuth_offset", "tilt_offset"}
GROUND_PENALTY_PX_PER_M = 100.0  # the soft floor's weight (see the module docstring)
GROUND_CLEARANCE_M = 1.0  # the floor: this far above the DEM under the fitted position
GROUND_SMOOTHING_M = 0.1  # the floor's softplus width
# the robust loss's scale in pixels: below a hundredth the loss overflows to inf
F_SCALE_PX_RANGE = (0.01, 1000.0)


@dataclass(frozen=True)
class RefPoints:
    """Reference points: PTZ reading, pixel, and the ground point (DEM-datum height)."""

    pan: np.ndarray
    tilt: np.ndarray
    zoom: np.ndarray
    u: np.ndarray
    v: np.ndarray
    lon: np.ndarray
    lat: np.ndarray
    height: np.ndarray
    labels: list[str | None] = field(default_factory=list)

    def __len__(self) -> int:
        """Number of points."""
        return len(self.u)

    def subset(self, keep: np.ndarray) -> RefPoints:
        """The points where `keep` is True."""
        labels = [lb for lb, k in zip(self.labels or [None] * len(self), keep, strict=True) if k]
        return RefPoints(
            *(getattr(self, f)[keep] for f in ("pan", "tilt", "zoom", "u", "v", "lon", "lat")),
            self.height[keep],
            labels,
        )


@dataclass(frozen=True)
class Problem:
    """Everything fixed during a fit."""

    site: Site
    intr: Intrinsics
    mount: Mount
    width: int
    height: int
    free: tuple[str, ...]

    def mask(self) -> np.ndarray:
        """Which of NAMES are free."""
        names = {n for c in self.free for n in _SLOTS[c]}
        return np.array([n in names for n in NAMES])


@dataclass
class MountFit:
    """A fitted calibration and its quality figures."""

    mount: Mount
    intr: Intrinsics
    position: dict[str, float] | None  # latitude, longitude, height_m when position/height fitted
    parameters: list[dict[str, Any]]
    points: list[dict[str, Any]]
    rms_px: float  # sqrt(mean(du² + dv²)), OpenCV's convention
    rms_per_axis_px: float  # sqrt(mean over all du and dv), the photogrammetric convention
    loo_median_px: float | None
    loo_median_miss_m: float | None  # check rays' closest approach to the surveyed points
    loo_median_ground_m: float | None  # check rays' DEM hits to the surveyed points
    dof: int
    loss: str
    f_scale_px: float
    converged: bool
    message: str
    camera_above_ground_m: float | None = None  # fitted height − DEM under it (pos./height free)

    def summary(self) -> dict[str, Any]:
        """JSON-ready quality figures."""
        return {
            "rms_px": self.rms_px,
            "rms_per_axis_px": self.rms_per_axis_px,
            "loo_median_px": self.loo_median_px,
            "loo_median_miss_m": self.loo_median_miss_m,
            "loo_median_ground_m": self.loo_median_ground_m,
            "dof": self.dof,
            "loss": self.loss,
            "f_scale_px": self.f_scale_px,
            "converged": self.converged,
            "message": self.message,
            "parameters": self.parameters,
            "points": self.points,
            "position": self.position,
            "camera_above_ground_m": self.camera_above_ground_m,
        }


def _theta0(p: Problem) -> np.ndarray:
    """Full parameter vector of the starting state."""
    m = p.mount
    tau, al = m.mount_tilt_deg, math.radians(m.mount_tilt_azimuth_deg)
    return np.array(
        [
            m.azimuth_offset_deg,
            m.tilt_offset_deg,
            m.roll_deg,
            tau * math.sin(al),
            tau * math.cos(al),
            0.0,
            0.0,
            0.0,
            0.0,
        ]
    )


def _state(p: Problem, th: np.ndarray) -> tuple[Intrinsics, Mount, float, float, float]:
    """(intrinsics, mount, east shift, north shift, camera height) of a parameter vector."""
    tx, ty = th[3], th[4]
    mount = replace(
        p.mount,
        azimuth_offset_deg=float(th[0]),
        tilt_offset_deg=float(th[1]),
        roll_deg=float(th[2]),
        mount_tilt_deg=float(math.hypot(tx, ty)),
        mount_tilt_azimuth_deg=float(math.degrees(math.atan2(tx, ty))) if tx or ty else 0.0,
    )
    intr = p.intr.scaled(math.exp(th[8])) if th[8] else p.intr
    return intr, mount, float(th[6]), float(th[7]), p.site.camera_h + float(th[5])


def _ground_enu(p: Problem, pts: RefPoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground points in the starting camera's tangent plane (e, n) and their heights."""
    e, n = p.site.frame.lonlat_to_enu(pts.lon, pts.lat)
    f = ground_scale(pts.height)
    return e / f, n / f, pts.height


def _groups(pts: RefPoints) -> list[tuple[float, float, float, np.ndarray]]:
    """Points grouped by identical PTZ reading."""
    key = np.column_stack([pts.pan, pts.tilt, pts.zoom])
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    return [(*map(float, uniq[g]), np.flatnonzero(inv.ravel() == g)) for g in range(len(uniq))]


def _project(
    p: Problem, th: np.ndarray, pts: RefPoints, gnd: tuple
) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[type-arg]
    """Model pixels (n, 2) and depths; points behind the camera are clamped to its edge."""
    intr, mount, de, dn, hc = _state(p, th)
    e, n = gnd[0] - de, gnd[1] - dn
    d = np.hypot(e, n)
    enu = np.column_stack([e, n, gnd[2] - hc - curvature_coefficient(p.site.refraction_k) * d**2])
    uv = np.empty((len(e), 2))
    depth = np.empty(len(e))
    for pan, tilt, zoom, idx in _groups(pts):
        k, dist = intr.at(zoom)
        cam = enu[idx] @ rotation(mount, pan, tilt).T
        depth[idx] = cam[:, 2]
        floor = 0.05 * np.linalg.norm(cam, axis=1)
        cam[:, 2] = np.maximum(cam[:, 2], floor)
        out, _ = cv2.projectPoints(cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, dist)
        uv[idx] = out.reshape(-1, 2)
    return uv, depth


def _start(p: Problem, pts: RefPoints, gnd: tuple) -> np.ndarray:  # type: ignore[type-arg]
    """Starting vector: data-driven azimuth and tilt offsets where they are free."""
    th = _theta0(p)
    e, n, h = gnd
    d = np.hypot(e, n)
    az = np.degrees(np.arctan2(e, n))
    el = np.degrees(
        np.arctan2(h - p.site.camera_h - curvature_coefficient(p.site.refraction_k) * d**2, d)
    )
    k = np.array([p.intr.at(z)[0] for z in pts.zoom])
    du = np.degrees(np.arctan((pts.u - k[:, 0, 2]) / k[:, 0, 0]))
    dv = np.degrees(np.arctan((pts.v - k[:, 1, 2]) / k[:, 1, 1]))
    m = p.mount
    if "azimuth_offset" in p.free:
        off = np.radians(az - m.pan_sign * pts.pan - du)
        th[0] = math.degrees(math.atan2(np.sin(off).mean(), np.cos(off).mean()))
    if "tilt_offset" in p.free:
        th[1] = float(np.median(el - m.tilt_sign * pts.tilt + dv))
    return th


def _residuals(p: Problem, th: np.ndarray, pts: RefPoints, gnd: tuple) -> np.ndarray:  # type: ignore[type-arg]
    """Flattened pixel residuals (model − observed)."""
    uv, _ = _project(p, th, pts, gnd)
    return (uv - np.column_stack([pts.u, pts.v])).ravel()


def _ground_under(p: Problem, th: np.ndarray) -> float:
    """DEM height under the camera's fitted position (NaN off the DEM or on no-data)."""
    _, _, de, dn, _ = _state(p, th)
    return surface_height(p.site.terrain, p.site.frame, de, dn)


def _ground_penalty(p: Problem, th: np.ndarray) -> float:
    """The soft floor's residual (px): ~0 above GROUND_CLEARANCE_M over the DEM, w·depth below."""
    g = _ground_under(p, th)
    if not math.isfinite(g):
        return 0.0
    x = (g + GROUND_CLEARANCE_M - _state(p, th)[4]) / GROUND_SMOOTHING_M
    return GROUND_PENALTY_PX_PER_M * GROUND_SMOOTHING_M * float(np.logaddexp(0.0, x))


def _jacobian(
    p: Problem, th: np.ndarray, pts: RefPoints, gnd: tuple, mask: np.ndarray
) -> np.ndarray:  # type: ignore[type-arg]
    """Central-difference Jacobian of the raw residuals with respect to the free parameters."""
    cols = []
    for i in np.flatnonzero(mask):
        a, b = th.copy(), th.copy()
        a[i] += _STEP[i]
        b[i] -= _STEP[i]
        cols.append((_residuals(p, a, pts, gnd) - _residuals(p, b, pts, gnd)) / (2 * _STEP[i]))
    return np.column_stack(cols)


def _check_determined(jac: np.ndarray, names: list[str]) -> None:
    """Refuse a fit whose free parameters trade off against each other."""
    norms = np.linalg.norm(jac, axis=0)
    if (norms < 1e-12).any():
        bad = [n for n, z in zip(names, norms < 1e-12, strict=True) if z]
        raise GeoError(f"the points do not constrain {', '.join(bad)}", "fit")
    _, sv, vt = np.linalg.svd(jac / norms, full_matrices=False)
    if sv[-1] < 1e-6 * sv[0]:
        v = np.abs(vt[-1])
        bad = [n for n, c in zip(names, v, strict=True) if c > 0.25]
        raise GeoError(
            f"these points cannot tell {', '.join(bad)} apart (they trade off against each "
            "other): add points elsewhere in the view or at other PTZ positions, or fix some",
            "fit",
        )


def _validate(p: Problem, pts: RefPoints, gnd: tuple) -> None:  # type: ignore[type-arg]
    """Refuse what cannot be fitted, with the reason and the field."""
    nfree = int(p.mask().sum())
    if nfree == 0:
        raise GeoError("choose at least one parameter to fit", "fit")
    if 2 * len(pts) < nfree + 1:
        need = (nfree + 2) // 2
        raise GeoError(
            f"{len(pts)} points give {2 * len(pts)} equations; fitting {nfree} parameters "
            f"needs at least {need} points",
            "points",
        )
    e, n, h = gnd
    if not np.isfinite(h).all():
        i = int(np.argmax(~np.isfinite(h)))
        raise GeoError("no height given and the DEM has none there", f"points[{i}].height")
    d = np.hypot(e, n)
    if (d < 1.0).any():
        i = int(np.argmax(d < 1.0))
        raise GeoError("the point is at the camera's own position", f"points[{i}]")
    if len(pts) >= 3 and set(p.free) - _ROTATION_ONLY:
        xyz = np.column_stack([e, n, h])
        sv = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
        if sv[1] < 0.01 * sv[0]:
            raise GeoError(
                "all reference points lie on one line on the ground: spread them across the view",
                "points",
            )
    lo, hi = p.intr.zoom_range()
    for i, z in enumerate(pts.zoom):
        if not lo <= z <= hi:
            raise GeoError(
                f"zoom {z} is outside the calibrated range [{lo}, {hi}]", f"points[{i}].zoom"
            )


def _rho(loss: str, z: np.ndarray) -> np.ndarray:
    """(rho, rho', rho'') of scipy's robust losses at z = (r / f_scale)²."""
    if loss == "soft_l1":
        t = 1.0 + z
        return np.array([2.0 * (np.sqrt(t) - 1.0), t**-0.5, -0.5 * t**-1.5])
    if loss == "huber":
        big = z > 1.0
        zs = np.where(big, z, 1.0)
        return np.array(
            [
                np.where(big, 2.0 * np.sqrt(zs) - 1.0, z),
                np.where(big, zs**-0.5, 1.0),
                np.where(big, -0.5 * zs**-1.5, 0.0),
            ]
        )
    if loss == "cauchy":
        return np.array([np.log1p(z), 1.0 / (1.0 + z), -1.0 / (1.0 + z) ** 2])
    if loss == "arctan":
        return np.array([np.arctan(z), 1.0 / (1.0 + z**2), -2.0 * z / (1.0 + z**2) ** 2])
    raise ValueError(f"unknown loss {loss!r}")


def _robust_but_last(loss: str):  # type: ignore[no-untyped-def]
    """A least_squares loss: `loss` on every residual but the last, which stays squared."""

    def rho(z: np.ndarray) -> np.ndarray:
        out = np.empty((3, len(z)))
        out[:, :-1] = _rho(loss, z[:-1])
        out[:, -1] = (z[-1], 1.0, 0.0)
        return out

    return rho


def _solve(
    p: Problem, pts: RefPoints, th0: np.ndarray, loss: str, f_scale: float
) -> tuple[np.ndarray, Any]:
    """Robust least squares from th0 over the free parameters."""
    mask = p.mask()
    gnd = _ground_enu(p, pts)
    floor = bool(mask[5] or mask[6] or mask[7])  # height or position free

    def fun(x: np.ndarray) -> np.ndarray:
        th = th0.copy()
        th[mask] = x
        r = _residuals(p, th, pts, gnd)
        return np.append(r, _ground_penalty(p, th)) if floor else r

    res = least_squares(
        fun,
        th0[mask],
        loss=_robust_but_last(loss) if floor and loss != "linear" else loss,
        f_scale=f_scale,
        x_scale=_STEP[mask] * 1e3,
        method="trf",
        max_nfev=2000,
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
    )
    th = th0.copy()
    th[mask] = res.x
    return th, res


def _site_at(p: Problem, th: np.ndarray) -> Site:
    """The site seen from the fitted position and height."""
    _, _, de, dn, hc = _state(p, th)
    if de == 0 and dn == 0:
        return replace(p.site, camera_h=hc)
    lon, lat = p.site.frame.enu_to_lonlat(np.array([de]), np.array([dn]))
    frame = LocalFrame.build(p.site.frame.grid, float(lat[0]), float(lon[0]), p.site.max_range_m)
    return replace(p.site, frame=frame, camera_h=hc)


def ground_errors(p: Problem, th: np.ndarray, pts: RefPoints) -> tuple[np.ndarray, list[str]]:
    """Horizontal distance (m) from where each observed pixel's ray meets the DEM to the
    surveyed point, and the cast status (NaN distance when the ray finds no ground)."""
    intr, mount, *_ = _state(p, th)
    site = _site_at(p, th)
    dist = np.full(len(pts), np.nan)
    status = [""] * len(pts)
    for pan, tilt, zoom, idx in _groups(pts):
        cam = CameraModel.at_ptz(intr, mount, pan, tilt, zoom, p.width, p.height)
        res = site.cast(cam.pixels_to_rays(np.column_stack([pts.u[idx], pts.v[idx]])))
        ge, gn = site.frame.lonlat_to_enu(pts.lon[idx], pts.lat[idx])
        he, hn = res.ground_offsets()
        ok = res.status == LOCATED
        dist[idx] = np.where(ok, np.hypot(he - ge, hn - gn), np.nan)
        for j, s in zip(idx, res.status, strict=True):
            status[j] = STATUS_NAMES[s]
    return dist, status


def ray_miss(p: Problem, th: np.ndarray, pts: RefPoints) -> np.ndarray:
    """Distance (m) by which each observed pixel's ray passes the surveyed 3-D point
    (closest approach; independent of DEM errors)."""
    intr, mount, de, dn, hc = _state(p, th)
    e, n, h = _ground_enu(p, pts)
    e, n = e - de, n - dn
    d = np.hypot(e, n)
    enu = np.column_stack([e, n, h - hc - curvature_coefficient(p.site.refraction_k) * d**2])
    miss = np.empty(len(pts))
    for pan, tilt, zoom, idx in _groups(pts):
        cam = CameraModel.at_ptz(intr, mount, pan, tilt, zoom, p.width, p.height)
        ray = cam.pixels_to_rays(np.column_stack([pts.u[idx], pts.v[idx]]))
        along = (enu[idx] * ray).sum(axis=1, keepdims=True)
        miss[idx] = np.linalg.norm(enu[idx] - along * ray, axis=1)
    return miss


def _pixel_rms(r: np.ndarray) -> float:
    """sqrt(mean(du² + dv²)) of (n, 2) residuals (OpenCV's RMS convention)."""
    return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))


def _lean(tx: float, ty: float, cov: np.ndarray, names: list[str]) -> list[dict[str, Any]]:
    """The pan axis' lean as magnitude and azimuth, with propagated standard errors."""
    k = [names.index("mount_tilt_east_deg"), names.index("mount_tilt_north_deg")]
    c = cov[np.ix_(k, k)]
    tau = math.hypot(tx, ty)
    radial = np.array([tx, ty]) / tau if tau > 0 else np.array([1.0, 0.0])
    across = np.array([ty, -tx]) / tau**2 if tau > 0 else None
    return [
        {
            "name": "mount_tilt_deg",
            "value": tau,
            "std_error": float(np.sqrt(radial @ c @ radial)),
            "unit": "deg",
        },
        {
            "name": "mount_tilt_azimuth_deg",
            "value": math.degrees(math.atan2(tx, ty)) % 360.0,
            "std_error": None
            if across is None
            else math.degrees(float(np.sqrt(across @ c @ across))),
            "unit": "deg",
        },
    ]


def _parameters(
    th: np.ndarray, cov: np.ndarray, mask: np.ndarray, base_height_m: float
) -> list[dict[str, Any]]:
    """Fitted parameters with standard errors, in the units people use (the height is
    absolute, the position a shift from the starting one)."""
    names = [n for n, m in zip(NAMES, mask, strict=True) if m]
    std = dict(zip(names, np.sqrt(np.maximum(np.diag(cov), 0)), strict=True))
    out: list[dict[str, Any]] = []
    for name in names:
        i = NAMES.index(name)
        value, se = float(th[i]), float(std[name])
        if name == "log_focal_scale":
            out.append(
                {
                    "name": "focal_scale",
                    "value": math.exp(value),
                    "std_error": math.exp(value) * se,
                    "unit": "",
                }
            )
            continue
        if name == "camera_height_m":
            value += base_height_m
        unit = "deg" if name.endswith("_deg") else "m"
        out.append({"name": name, "value": value, "std_error": se, "unit": unit})
    if mask[3]:
        out += _lean(th[3], th[4], cov, names)
    return out


LOO_MAX_POINTS = 30
KFOLDS = 10


def _leave_one_out(
    p: Problem, th: np.ndarray, pts: RefPoints, loss: str, f_scale: float
) -> dict[str, np.ndarray]:
    """Refit without each point in turn (above LOO_MAX_POINTS points: without each of
    KFOLDS interleaved folds) and measure how well the others predict it."""
    n = len(pts)
    folds = n if n <= LOO_MAX_POINTS else KFOLDS
    out = {k: np.full(n, np.nan) for k in ("px", "miss_m", "ground_m", "rms_others")}
    obs = np.column_stack([pts.u, pts.v])
    for k in range(folds):
        held = np.arange(n) % folds == k
        sub, out_pts = pts.subset(~held), pts.subset(held)
        th_k, _ = _solve(p, sub, th, loss, f_scale)
        uv_k, _ = _project(p, th_k, out_pts, _ground_enu(p, out_pts))
        out["px"][held] = np.hypot(*(uv_k - obs[held]).T)
        sub_uv, _ = _project(p, th_k, sub, _ground_enu(p, sub))
        out["rms_others"][held] = _pixel_rms(sub_uv - obs[~held])
        out["miss_m"][held] = ray_miss(p, th_k, out_pts)
        out["ground_m"][held] = ground_errors(p, th_k, out_pts)[0]
    return out


def _median(a: np.ndarray) -> float | None:
    """Median of the finite values, None when there are none."""
    good = a[np.isfinite(a)]
    return float(np.median(good)) if len(good) else None


def fit(
    p: Problem,
    pts: RefPoints,
    loss: str = "soft_l1",
    f_scale_px: float | None = None,
    pixel_sigma_px: float = 1.0,
    leave_one_out: bool = True,
) -> MountFit:
    """Fit the free parameters; report residuals, leave-one-out checks and outliers.

    With `f_scale_px` None the robust loss's scale is 3 × the residuals' robust sigma
    (1.4826 · MAD of a plain least-squares fit), never below 3 × `pixel_sigma_px`.
    """
    lo, hi = F_SCALE_PX_RANGE
    if f_scale_px is not None and not lo <= f_scale_px <= hi:
        raise GeoError(f"f_scale_px must lie between {lo:g} and {hi:g} px", "f_scale_px")
    gnd = _ground_enu(p, pts)
    _validate(p, pts, gnd)
    mask = p.mask()
    names = [n for n, m in zip(NAMES, mask, strict=True) if m]
    th0 = _start(p, pts, gnd)
    _check_determined(_jacobian(p, th0, pts, gnd, mask), names)
    obs = np.column_stack([pts.u, pts.v])
    if f_scale_px is None:
        th_lin, _ = _solve(p, pts, th0, "linear", 1.0)
        r_lin = _residuals(p, th_lin, pts, gnd)
        robust = max(1.4826 * float(np.median(np.abs(r_lin))), pixel_sigma_px)
        f_scale_px = max(3.0 * robust, lo)
        th0 = th_lin
    th, res = _solve(p, pts, th0, loss, f_scale_px)
    th[0] = (th[0] + 180.0) % 360.0 - 180.0
    uv, depth = _project(p, th, pts, gnd)
    if (depth <= 0).any():
        i = int(np.argmax(depth <= 0))
        raise GeoError(
            "the point is behind the camera at the best-fitting pose: check its pan and tilt "
            "and the mount's pan_sign and tilt_sign",
            f"points[{i}]",
        )
    jac = _jacobian(p, th, pts, gnd, mask)
    _check_determined(jac, names)
    r = uv - obs
    dof = 2 * len(pts) - int(mask.sum())
    cov = np.linalg.pinv(jac.T @ jac) * float((r**2).sum()) / dof
    rms = _pixel_rms(r)
    ground, status = ground_errors(p, th, pts)
    miss = ray_miss(p, th, pts)
    n = len(pts)
    held_out = 1 if n <= LOO_MAX_POINTS else -(-n // KFOLDS)
    can_loo = leave_one_out and 2 * (n - held_out) >= int(mask.sum()) + 1
    nan = np.full(n, np.nan)
    loo = (
        _leave_one_out(p, th, pts, loss, f_scale_px)
        if can_loo
        else {k: nan for k in ("px", "miss_m", "ground_m", "rms_others")}
    )
    floor = max(pixel_sigma_px, 1e-9)
    points = []
    for i in range(n):
        norm = float(np.hypot(*r[i]))
        if can_loo:
            outlier = bool(loo["px"][i] > 3 * max(loo["rms_others"][i], floor))
        else:
            outlier = bool(norm > 3 * max(rms, floor))
        points.append(
            {
                "index": i,
                "label": pts.labels[i] if pts.labels else None,
                "u": float(pts.u[i]),
                "v": float(pts.v[i]),
                "residual_px": {"du": float(r[i, 0]), "dv": float(r[i, 1]), "norm": norm},
                "ray_miss_m": _num(miss[i]),
                "ground_error_m": _num(ground[i]),
                "ray_status": status[i],
                "loo_px": _num(loo["px"][i]),
                "loo_miss_m": _num(loo["miss_m"][i]),
                "loo_ground_m": _num(loo["ground_m"][i]),
                "outlier": outlier,
            }
        )
    intr, mount, de, dn, hc = _state(p, th)
    position = None
    above = None
    if mask[5] or mask[6]:
        lon, lat = p.site.frame.enu_to_lonlat(np.array([de]), np.array([dn]))
        position = {"latitude": float(lat[0]), "longitude": float(lon[0]), "height_m": hc}
        above = _num(hc - _ground_under(p, th))
    return MountFit(
        mount=mount,
        intr=intr,
        position=position,
        parameters=_parameters(th, cov, mask, p.site.camera_h),
        points=points,
        rms_px=rms,
        rms_per_axis_px=float(np.sqrt(np.mean(r**2))),
        loo_median_px=_median(loo["px"]),
        loo_median_miss_m=_median(loo["miss_m"]),
        loo_median_ground_m=_median(loo["ground_m"]),
        dof=dof,
        loss=loss,
        f_scale_px=f_scale_px,
        converged=bool(res.success),
        message=str(res.message),
        camera_above_ground_m=above,
    )


def _num(v: float) -> float | None:
    """JSON-safe float."""
    return float(v) if np.isfinite(v) else None
