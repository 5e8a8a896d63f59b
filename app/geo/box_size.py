"""A detection box's metric width and height at the terrain hit of its ground point."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.geo.camera import CameraModel


@dataclass(frozen=True)
class BoxSize:
    """Metres across and up of each box, with 1-sigma from the box edges' pixel noise."""

    width_m: np.ndarray
    height_m: np.ndarray
    width_sigma_m: np.ndarray
    height_sigma_m: np.ndarray
    metres_per_px: np.ndarray  # across the line of sight at the hit's range


def _on_plane(rays: np.ndarray, normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Where each ray from the camera (the origin) meets the plane through `point`."""
    den = (rays * normal).sum(axis=1)
    t = (point * normal).sum(axis=1) / np.where(np.abs(den) > 1e-12, den, np.nan)
    return rays * t[:, None]


def box_sizes(
    cam: CameraModel,
    boxes: np.ndarray,
    ground_uv: np.ndarray,
    range_m: np.ndarray,
    sigma_px: float = 1.0,
) -> BoxSize:
    """Metric size of (n, 4) boxes x1, y1, x2, y2 whose ground pixel lies `range_m` away
    along its ray: the box is measured on the upright plane through that hit facing the
    camera (the machine's face), so a steep look down is corrected for, not a small angle
    times the range. NaN where the range is not finite."""
    b = np.asarray(boxes, float).reshape(-1, 4)
    g = np.asarray(ground_uv, float).reshape(-1, 2)
    rng = np.asarray(range_m, float).reshape(-1)
    n = len(b)
    hit = cam.pixels_to_rays(g) * rng[:, None]  # ENU from the camera
    normal = np.column_stack([hit[:, 0], hit[:, 1], np.zeros(n)])  # upright, facing us
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    mid = (b[:, 0] + b[:, 2]) / 2
    corners = {
        "left": np.column_stack([b[:, 0], b[:, 3]]),
        "right": np.column_stack([b[:, 2], b[:, 3]]),
        "top": np.column_stack([mid, b[:, 1]]),
        "bottom": np.column_stack([mid, b[:, 3]]),
    }
    pts = {k: _on_plane(cam.pixels_to_rays(uv), normal, hit) for k, uv in corners.items()}
    width = np.linalg.norm(pts["right"] - pts["left"], axis=1)
    height = pts["top"][:, 2] - pts["bottom"][:, 2]
    # one pixel across at the hit: the same plane, the ground pixel moved by one column
    step = _on_plane(cam.pixels_to_rays(g + np.array([1.0, 0.0])), normal, hit)
    per_px = np.linalg.norm(step - hit, axis=1)
    sig = np.sqrt(2.0) * sigma_px * per_px  # two edges, each sigma_px
    bad = ~np.isfinite(rng)
    for a in (width, height, per_px, sig):
        a[bad] = np.nan
    return BoxSize(width, height, sig, sig.copy(), per_px)
