"""Intrinsics by Zhang's method (OpenCV calibrateCameraExtended) with outlier-view rejection.

The principal point convention is OpenCV's: the centre of the top-left pixel is (0, 0), so
the image centre is ((W − 1)/2, (H − 1)/2); that is where a fixed principal point stays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from app.geo.errors import GeoError
from app.geo.patterns import Found

MIN_VIEWS = 3
COVERAGE_CELLS = (8, 6)
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class ZhangFlags:
    """Which parameters are held fixed."""

    fix_aspect_ratio: bool = False
    fix_principal_point: bool = False
    zero_tangent_dist: bool = False
    fix_k3: bool = False

    def cv_flags(self) -> int:
        """OpenCV's flag bits."""
        f = 0
        f |= cv2.CALIB_FIX_ASPECT_RATIO if self.fix_aspect_ratio else 0
        f |= cv2.CALIB_FIX_PRINCIPAL_POINT if self.fix_principal_point else 0
        f |= cv2.CALIB_ZERO_TANGENT_DIST if self.zero_tangent_dist else 0
        f |= cv2.CALIB_FIX_K3 if self.fix_k3 else 0
        return f


@dataclass
class ZhangResult:
    """Intrinsics, their standard deviations and how every view fared."""

    image_size: tuple[int, int]
    fx: float
    fy: float
    cx: float
    cy: float
    dist: list[float]
    rms_px: float
    std: dict[str, float]
    views: list[dict[str, Any]]  # used views: name, error_px, points
    rejected: list[dict[str, Any]]  # name, reason (not found / dropped as an outlier)
    coverage: float  # share of the image's 8x6 cells holding a detected point
    flags: dict[str, bool]
    points: list[np.ndarray] = field(default_factory=list, repr=False)  # per used view (n, 2)

    def summary(self) -> dict[str, Any]:
        """JSON-ready result (without the raw points)."""
        return {
            "image_width": self.image_size[0],
            "image_height": self.image_size[1],
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "dist": self.dist,
            "rms_px": self.rms_px,
            "std": self.std,
            "views": self.views,
            "rejected": self.rejected,
            "coverage": self.coverage,
            "flags": self.flags,
        }


def _run(
    obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int], flags: ZhangFlags
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One calibrateCameraExtended call: rms, K, dist, std devs of intrinsics, per-view errors."""
    w, h = size
    k0 = np.array([[1.0, 0, (w - 1) / 2], [0, 1.0, (h - 1) / 2], [0, 0, 1]])
    out = cv2.calibrateCameraExtended(
        obj, img, size, k0, np.zeros(5), flags=flags.cv_flags(), criteria=_CRITERIA
    )
    rms, k, dist, _, _, std_in, _, per_view = out
    return float(rms), k, dist.ravel(), std_in.ravel(), per_view.ravel()


def coverage_grid(points: list[np.ndarray], size: tuple[int, int]) -> np.ndarray:
    """(rows, cols) of the image's coarse 8x6 cells: True where a detected point falls."""
    w, h = size
    nx, ny = COVERAGE_CELLS
    hit = np.zeros((ny, nx), bool)
    for p in points:
        i = np.clip((p[:, 0] + 0.5) / w * nx, 0, nx - 1).astype(int)
        j = np.clip((p[:, 1] + 0.5) / h * ny, 0, ny - 1).astype(int)
        hit[j, i] = True
    return hit


def calibrate(
    views: list[tuple[str, Found]],
    size: tuple[int, int],
    flags: ZhangFlags = ZhangFlags(),
    outlier_factor: float = 3.0,
) -> ZhangResult:
    """Calibrate from found patterns; views with error > factor × median are dropped."""
    rejected = [{"name": n, "reason": f.reason} for n, f in views if f.image_points is None]
    used = [(n, f) for n, f in views if f.image_points is not None]
    if len(used) < MIN_VIEWS:
        why = "; ".join(f"{r['name']}: {r['reason']}" for r in rejected[:5])
        more = f" (and {len(rejected) - 5} more)" if len(rejected) > 5 else ""
        raise GeoError(
            f"the pattern was found in {len(used)} image(s); at least {MIN_VIEWS} are needed. "
            f"{why}{more}".strip(),
            "files",
        )
    while True:
        obj = [f.object_points for _, f in used]
        img = [f.image_points for _, f in used]
        try:
            rms, k, dist, std, per_view = _run(obj, img, size, flags)  # type: ignore[arg-type]
        except cv2.error as exc:
            raise GeoError(f"OpenCV could not calibrate: {exc.err}", "files") from exc
        med = float(np.median(per_view))
        worst = int(np.argmax(per_view))
        limit = outlier_factor * med
        if per_view[worst] <= max(limit, 0.05) or len(used) <= MIN_VIEWS:
            break
        rejected.append(
            {
                "name": used[worst][0],
                "reason": f"dropped: error {per_view[worst]:.3f} px > {outlier_factor:g} × "
                f"median {med:.3f} px",
                "error_px": float(per_view[worst]),
            }
        )
        used.pop(worst)
    sd = dict(zip(_STD_NAMES, (float(s) for s in std[:9]), strict=True))
    if flags.fix_aspect_ratio:
        sd["fx"] = sd["fy"] = max(sd["fx"], sd["fy"])
    pts = [f.image_points.reshape(-1, 2) for _, f in used]  # type: ignore[union-attr]
    return ZhangResult(
        image_size=size,
        fx=float(k[0, 0]),
        fy=float(k[1, 1]),
        cx=float(k[0, 2]),
        cy=float(k[1, 2]),
        dist=[float(d) for d in dist[:5]],
        rms_px=rms,
        std=sd,
        views=[
            {"name": n, "error_px": float(e), "points": len(f.image_points)}  # type: ignore[arg-type]
            for (n, f), e in zip(used, per_view, strict=True)
        ],
        rejected=rejected,
        coverage=float(coverage_grid(pts, size).mean()),
        flags={
            "fix_aspect_ratio": flags.fix_aspect_ratio,
            "fix_principal_point": flags.fix_principal_point,
            "zero_tangent_dist": flags.zero_tangent_dist,
            "fix_k3": flags.fix_k3,
        },
        points=pts,
    )


def scale_to(result: ZhangResult, width: int, height: int) -> dict[str, float]:
    """fx, fy, cx, cy for another image size of the same aspect (a resized stream)."""
    w, h = result.image_size
    sx, sy = width / w, height / h
    if abs(sx - sy) > 0.005 * max(sx, sy):
        raise GeoError(
            f"calibration images are {w}x{h} but the camera is {width}x{height}: "
            "not the same aspect ratio",
            "files",
        )
    return {
        "fx": result.fx * sx,
        "fy": result.fy * sy,
        "cx": (result.cx + 0.5) * sx - 0.5,
        "cy": (result.cy + 0.5) * sy - 0.5,
    }
