"""The camera's azimuth and tilt error from the sky/terrain edge, with no reference frame:
the image's skyline against the DEM's (app.geo.overlay.skyline, for the believed pose).

`sky_edge` finds, per image column, the row where the sky ends: a column counts only when
its top looks like sky (smooth, and bright - grey over 150 - or fairly bright and blue:
grey over 100 with blue 15 over red; hazy far terrain at the top is neither), and the edge
is the first strong step going down the column (colour distance between the means of the
STEP_ROWS rows above and below, its sub-pixel peak); an edge row that disagrees with its
neighbours' median by more than OUTLIER_PX is dropped (a bird, a cloud's rim).

`match_skyline` finds the rotation of the camera (Δazimuth about the vertical, Δtilt about
the horizontal axis across the view, as the mount's azimuth_offset and tilt_offset change)
that carries the predicted skyline onto the edge: first a 1-D search of the horizontal
shift (each shift's vertical offset the median difference, scored by the median absolute
residual; the shape of the skyline decides the shift), refused when another basin of the
search scores nearly as well (a repetitive skyline); then least squares (soft-L1) on the
two angles, each predicted point's bearing rotated exactly and projected by K, twice (the
second time without the points over OUTLIER_PX). The sigma of each angle is the larger of
the Jacobian's (residual variance at least NOISE_FLOOR_PX², times the residuals'
correlation time along the skyline) and a delete-a-block jackknife over JACKKNIFE stretches
of the skyline; over MAX_SIGMA_DEG (a flat or straight skyline fixes no shift) or an RMS
over MAX_RMS_PX: None. Measured on the demo's gentle hills the jackknife sigma still reads
2-4x under the azimuth error (the renderer's per-column quantisation is not noise).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import median_filter
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

STEP_ROWS = 3  # rows averaged above and below a candidate edge
MIN_STEP = 12.0  # colour distance (0..255 per channel) of a strong edge
OUTLIER_PX = 3.0
MIN_COLUMNS = 0.3  # fraction of the image columns with an edge
MAX_SHIFT_PX = 120
AMBIGUOUS = 1.5  # another basin scoring within this factor of the best: refused
BARRIER = 1.3  # ... when the scores between rise this much above it
JACKKNIFE = 8  # blocks of the skyline left out in turn for the sigma
NOISE_FLOOR_PX = 0.3  # the per-column error assumed at least (a clean edge is no better)
MAX_RMS_PX = 2.0
MAX_SIGMA_DEG = 0.05


@dataclass(frozen=True)
class SkylineOffset:
    """How far the camera truly points from the believed pose (add to the mount)."""

    azimuth_deg: float  # + : the camera looks further clockwise (east of north)
    tilt_deg: float  # + : the camera looks higher
    rms_px: float
    columns: int  # predicted skyline points used
    sigma_azimuth_deg: float = math.nan
    sigma_tilt_deg: float = math.nan


def sky_edge(img_bgr: np.ndarray) -> np.ndarray:
    """Per image column, the (sub-pixel) row where the sky ends; NaN where unsure."""
    img = cv2.GaussianBlur(np.asarray(img_bgr, np.float32), (0, 0), 1.0)
    h, w = img.shape[:2]
    out = np.full(w, np.nan)
    if h < 4 * STEP_ROWS + 4:
        return out
    c = np.cumsum(np.vstack([np.zeros((1, w, 3), np.float32), img]), axis=0)
    k = STEP_ROWS
    v = np.arange(k, h - k)  # step between rows < v and rows ≥ v
    above = (c[v] - c[v - k]) / k
    below = (c[v + k] - c[v]) / k
    step = np.linalg.norm(below - above, axis=2)  # (len(v), w)
    grey = img.mean(axis=2)
    blue = img[..., 0] - img[..., 2]
    top = slice(0, max(3, h // 50))
    noise = np.median(np.abs(np.diff(grey[top], axis=0)), axis=0)
    g_top, b_top = grey[top].mean(0), blue[top].mean(0)
    sky_top = (
        ((g_top > 150) | ((g_top > 100) & (b_top > 15)))  # bright, or fairly bright and blue
        & (noise < 2.0)
        & (step[0] < MIN_STEP / 2)
    )
    strong = step > MIN_STEP
    for u in np.flatnonzero(sky_top & strong.any(axis=0)):
        i = int(np.argmax(strong[:, u]))
        while i + 1 < len(v) and step[i + 1, u] >= step[i, u]:  # climb to the peak
            i += 1
        if 0 < i < len(v) - 1:
            a, b, cc = step[i - 1, u], step[i, u], step[i + 1, u]
            den = a - 2 * b + cc
            off = 0.5 * (a - cc) / den if den < 0 else 0.0
            out[u] = v[i] - 0.5 + float(np.clip(off, -0.5, 0.5))
    fill = np.where(np.isfinite(out), out, np.nanmedian(out) if np.isfinite(out).any() else 0)
    med = median_filter(fill, size=9, mode="nearest")
    out[np.abs(out - med) > OUTLIER_PX] = np.nan
    return out


def _axis_rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit axis by `angle` radians."""
    return Rotation.from_rotvec(axis * angle).as_matrix()


def _frames(r_world: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(believed world → camera R, world up, the horizontal axis across the view)."""
    if r_world is None:  # a level, unrolled camera looking north
        r_world = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    up = np.array([0.0, 0.0, 1.0])
    x_h = np.cross(r_world[2], up)
    n = np.linalg.norm(x_h)
    x_h = x_h / n if n > 1e-9 else r_world[0]
    return r_world, up, x_h


def _pixels(
    d: np.ndarray, az: float, tilt: float, k: np.ndarray, frames: tuple[np.ndarray, ...]
) -> np.ndarray:
    """Pixels in the true camera of believed-camera bearings, the camera turned by az, tilt
    (radians): R_true = R·Aᵀ with A = rot(up, −az)·rot(x_h, tilt) the body's rotation."""
    r, up, x_h = frames
    a = _axis_rot(up, -az) @ _axis_rot(x_h, tilt)
    p = d @ (r @ a.T @ r.T).T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = p[:, :2] / p[:, 2:3]
    uv = uv * np.diag(k)[:2] + k[:2, 2]
    uv[p[:, 2] <= 0] = np.nan
    return uv


def _edge_at(edge: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The edge row at fractional columns (linear; NaN next to a missing column)."""
    i = np.floor(u).astype(int)
    ok = np.isfinite(u) & (i >= 0) & (i < len(edge) - 1)
    out = np.full(len(u), np.nan)
    j = i[ok]
    t = u[ok] - j
    out[ok] = (1 - t) * edge[j] + t * edge[j + 1]
    return out


def _coarse(edge: np.ndarray, uv: np.ndarray) -> tuple[float, float, float] | None:
    """The best horizontal shift (px), its vertical offset and score, or None if ambiguous."""
    shifts = np.arange(-MAX_SHIFT_PX, MAX_SHIFT_PX + 1, 1.0)
    scores = np.full(len(shifts), np.inf)
    offs = np.zeros(len(shifts))
    for i, s in enumerate(shifts):
        res = _edge_at(edge, uv[:, 0] + s) - uv[:, 1]
        res = res[np.isfinite(res)]
        if len(res) < 0.5 * len(uv):
            continue
        offs[i] = np.median(res)
        scores[i] = np.median(np.abs(res - offs[i])) + 0.05
    b = int(np.argmin(scores))
    if not np.isfinite(scores[b]):
        return None
    # another basin (a local minimum behind a real rise) nearly as good: ambiguous
    for m in range(1, len(shifts) - 1):
        if m == b or not (scores[m] <= scores[m - 1] and scores[m] <= scores[m + 1]):
            continue
        lo, hi = sorted((b, m))
        barrier = float(np.max(scores[lo : hi + 1]))
        if scores[m] < AMBIGUOUS * scores[b] and barrier > BARRIER * scores[m]:
            return None
    return float(shifts[b]), float(offs[b]), float(scores[b])


def _correlation_time(res: np.ndarray) -> float:
    """1 + 2·Σ ρ_k over the lags until the autocorrelation ρ_k of the residuals drops
    below 0.05 (the number of samples that count as one independent one)."""
    r = res - res.mean()
    var = float(r @ r)
    if var <= 0 or len(r) < 8:
        return 1.0
    tau = 1.0
    for lag in range(1, len(r) // 4):
        rho = float(r[:-lag] @ r[lag:]) / var
        if rho < 0.05:
            break
        tau += 2 * rho
    return tau


def _jackknife(
    resid: Callable[[np.ndarray, np.ndarray], np.ndarray], x: np.ndarray, d: np.ndarray
) -> np.ndarray:
    """Delete-a-block jackknife sigma (degrees) of the two angles over JACKKNIFE contiguous
    blocks of the skyline: errors that vary along the skyline (correlated, or a part of it
    that does not fit) show here, not in the Jacobian's."""
    blocks = np.array_split(np.arange(len(d)), JACKKNIFE)
    xs = []
    for b in blocks:
        keep = np.ones(len(d), bool)
        keep[b] = False
        dd = d[keep]
        sol = least_squares(
            lambda x, dd=dd: np.nan_to_num(resid(x, dd), nan=10.0),
            x,
            loss="soft_l1",
            f_scale=1.0,
            x_scale=1e-3,
        )
        xs.append(sol.x)
    xs = np.array(xs)
    n = len(xs)
    return np.degrees(np.sqrt((n - 1) / n * ((xs - xs.mean(0)) ** 2).sum(0)))


def match_skyline(
    edge_rows: np.ndarray,
    predicted_uv: np.ndarray,
    k: np.ndarray,
    r_world: np.ndarray | None = None,
) -> SkylineOffset | None:
    """The azimuth and tilt offsets that carry the predicted skyline (n, 2 pixels, the
    believed pose) onto the image's edge rows; None when too little edge or ambiguous.
    r_world: the believed world → camera rotation (CameraModel.r) for the exact axes (the
    world's vertical: a leaned pan axis, mount_tilt_deg, is not modelled); without it the
    camera is taken as level and unrolled (pan about the image's vertical)."""
    edge = np.asarray(edge_rows, float)
    uv = np.asarray(predicted_uv, float).reshape(-1, 2)
    uv = uv[np.isfinite(uv).all(axis=1)]
    if np.isfinite(edge).mean() < MIN_COLUMNS or len(uv) < 8:
        return None
    coarse = _coarse(edge, uv)
    if coarse is None:
        return None
    du, dv, _ = coarse
    fr = _frames(r_world)
    d = np.column_stack([(uv - k[:2, 2]) / np.diag(k)[:2], np.ones(len(uv))])

    def resid(x: np.ndarray, dd: np.ndarray) -> np.ndarray:
        p = _pixels(dd, float(x[0]), float(x[1]), k, fr)
        return p[:, 1] - _edge_at(edge, p[:, 0])

    x = np.array([-du / k[0, 0], dv / k[1, 1]])
    use = np.isfinite(resid(x, d))
    for _ in range(2):  # fit, then again on the points within OUTLIER_PX of the fit
        if use.sum() < 8:
            return None
        dd = d[use]
        sol = least_squares(
            lambda x, dd=dd: np.nan_to_num(resid(x, dd), nan=10.0),
            x,
            loss="soft_l1",
            f_scale=1.0,
            x_scale=1e-3,
        )
        x = sol.x
        r_all = resid(x, d)
        use = np.isfinite(r_all) & (np.abs(r_all) < OUTLIER_PX)
    res = r_all[use]
    if len(res) < 8:
        return None
    rms = float(np.sqrt(np.mean(res**2)))
    eps = 1e-7
    jac = np.column_stack([(resid(x + eps * e, d[use]) - res) / eps for e in np.eye(2)])
    # neighbouring columns' errors are correlated (a skyline edge quantised to pixel rows is
    # a sawtooth along it): the variance is inflated by the residuals' correlation time
    s2 = max(float(res @ res) / max(len(res) - 2, 1), NOISE_FLOOR_PX**2)
    s2 *= _correlation_time(res)
    jac = jac[np.isfinite(jac).all(axis=1)]  # a point stepping onto a missing column
    try:
        sig = np.degrees(np.sqrt(np.maximum(np.diag(s2 * np.linalg.inv(jac.T @ jac)), 0)))
    except np.linalg.LinAlgError:
        return None
    sig = np.maximum(sig, _jackknife(resid, x, d[use]))
    if rms > MAX_RMS_PX or max(sig) > MAX_SIGMA_DEG:
        return None
    return SkylineOffset(
        math.degrees(x[0]), math.degrees(x[1]), rms, int(use.sum()), float(sig[0]), float(sig[1])
    )
