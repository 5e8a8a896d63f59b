"""What a frame sees: its ground footprint, and polygons drawn into the picture."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
from pyproj import Geod

from app.geo.camera import CameraModel
from app.geo.georef import Site, project
from app.geo.raycast import LOCATED

_GEOD = Geod(ellps="WGS84")


def frame_border(cam: CameraModel, per_edge: int = 24) -> np.ndarray:
    """Pixels along the image border, clockwise from the top-left corner."""
    w, h = cam.width - 0.5, cam.height - 0.5
    t = np.linspace(0, 1, per_edge, endpoint=False)
    top = np.column_stack([-0.5 + t * (w + 0.5), np.full_like(t, -0.5)])
    right = np.column_stack([np.full_like(t, w), -0.5 + t * (h + 0.5)])
    bottom = np.column_stack([w - t * (w + 0.5), np.full_like(t, h)])
    left = np.column_stack([np.full_like(t, -0.5), h - t * (h + 0.5)])
    return np.vstack([top, right, bottom, left])


def footprint(site: Site, cam: CameraModel, per_edge: int = 24) -> dict[str, Any]:
    """GeoJSON polygon of the ground seen: border rays' hits, or max range where sky."""
    border = frame_border(cam, per_edge)
    dirs = cam.pixels_to_rays(border)
    res = site.cast(dirs)
    ok = res.status == LOCATED
    dist = np.where(ok, res.ground, site.max_range_m)
    if not ok.any() and (res.rise > 0).all():
        return {"type": "Polygon", "coordinates": [], "properties": {"sky_only": True}}
    e, n = dist * res.horiz[:, 0], dist * res.horiz[:, 1]
    lon, lat = site.frame.enu_to_lonlat(e, n)
    ring = [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]
    clon, clat = site.frame.enu_to_lonlat(np.array([0.0]), np.array([0.0]))
    if not ok[-per_edge:].any() or not ok[2 * per_edge : 3 * per_edge].any():
        ring.append([float(clon[0]), float(clat[0])])  # the frame looks past the camera's feet
    ring.append(ring[0])
    return {
        "type": "Polygon",
        "coordinates": [ring],
        "properties": {"located_fraction": float(ok.mean()), "max_range_m": site.max_range_m},
    }


def densify_ring(ring: np.ndarray, step_m: float, max_points: int = 20000) -> np.ndarray:
    """Geodesically densified lon/lat ring so projected edges follow the terrain."""
    out = []
    for (lo0, la0), (lo1, la1) in itertools.pairwise(ring):
        _, _, dist = _GEOD.inv(lo0, la0, lo1, la1)
        k = int(min(max(np.ceil(dist / step_m), 1), max_points))
        out.append([lo0, la0])
        if k > 1:
            out.extend(_GEOD.npts(lo0, la0, lo1, la1, k - 1))
    out.append(list(ring[-1]))
    return np.asarray(out, float)


def _clip(p0: np.ndarray, p1: np.ndarray, w: float, h: float) -> tuple[float, float] | None:
    """Liang-Barsky: the parameter range of segment p0-p1 inside the image, or None."""
    t0, t1 = 0.0, 1.0
    d = p1 - p0
    for pv, qv in (
        (-d[0], p0[0] + 0.5),
        (d[0], w - 0.5 - p0[0]),
        (-d[1], p0[1] + 0.5),
        (d[1], h - 0.5 - p0[1]),
    ):
        if pv == 0:
            if qv < 0:
                return None
            continue
        r = qv / pv
        if pv < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return None
    return t0, t1


def clip_polyline(
    uv: np.ndarray, usable: np.ndarray, visible: np.ndarray, width: int, height: int
) -> list[dict[str, Any]]:
    """Split a pixel polyline into pieces inside the frame; `usable` flags trustworthy
    vertices, `visible` is carried per vertex (clipped ends take their segment's flag)."""
    lines: list[dict[str, Any]] = []
    cur: list[list[float]] = []
    vis: list[bool] = []

    def cut() -> None:
        nonlocal cur, vis
        if len(cur) > 1:
            lines.append({"points": cur, "visible": vis})
        cur, vis = [], []

    for i in range(len(uv) - 1):
        if not (usable[i] and usable[i + 1]):
            cut()
            continue
        a, b = uv[i], uv[i + 1]
        span = _clip(a, b, width, height)
        if span is None:
            cut()
            continue
        t0, t1 = span
        pa, pb = a + t0 * (b - a), a + t1 * (b - a)
        if not cur:
            cur.append([round(float(pa[0]), 2), round(float(pa[1]), 2)])
            vis.append(bool(visible[i]))
        cur.append([round(float(pb[0]), 2), round(float(pb[1]), 2)])
        vis.append(bool(visible[i + 1]))
        if t1 < 1.0:
            cut()
    cut()
    return lines


def _trustworthy(cam: CameraModel, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """In front of the camera and within 3 frame sizes (distortion stays sane there)."""
    return (
        (depth > 0)
        & np.isfinite(uv).all(axis=1)
        & (np.abs(uv[:, 0] - cam.width / 2) < 3 * cam.width)
        & (np.abs(uv[:, 1] - cam.height / 2) < 3 * cam.height)
    )


def polygon_overlay(
    site: Site, cam: CameraModel, rings: list[np.ndarray], step_m: float | None = None
) -> list[dict[str, Any]]:
    """Polylines in pixels of lon/lat rings: densified, clipped to the frame and the
    camera's front, each vertex flagged visible (not hidden by terrain)."""
    step = step_m or max(site.terrain.cell_m, 5.0)
    lines: list[dict[str, Any]] = []
    for ring in rings:
        pts = densify_ring(np.asarray(ring, float), step)
        pr = project(site, cam, pts[:, 0], pts[:, 1])
        ok = _trustworthy(cam, pr.uv, pr.depth)
        lines.extend(clip_polyline(pr.uv, ok, pr.visible, cam.width, cam.height))
    return lines


def horizon(cam: CameraModel, samples: int = 181) -> list[dict[str, Any]]:
    """The level line through the camera (elevation 0°) in pixels, where it is in frame."""
    az = np.radians(cam.view_angles()[0]) + np.linspace(-np.pi / 2, np.pi / 2, samples)
    dirs = np.column_stack([np.sin(az), np.cos(az), np.zeros(samples)])
    uv, depth = cam.project_enu(dirs)
    ok = _trustworthy(cam, uv, depth)
    return clip_polyline(uv, ok, np.ones(samples, bool), cam.width, cam.height)


def skyline(site: Site, cam: CameraModel, columns: int = 64, steps: int = 11) -> list[list[float]]:
    """Per image column, the lowest row that sees sky (no terrain within range), found by
    bisection; columns whose top row already hits terrain, or whose bottom row sees sky,
    are left out. Pixels [u, v] left to right."""
    us = np.linspace(-0.5, cam.width - 0.5, columns)
    top, bottom = np.full(columns, -0.5), np.full(columns, cam.height - 0.5)

    def sky(v: np.ndarray) -> np.ndarray:
        return site.cast(cam.pixels_to_rays(np.column_stack([us, v]))).status != LOCATED

    keep = sky(top) & ~sky(bottom)
    lo, hi = top.copy(), bottom.copy()  # lo sees sky, hi sees ground
    for _ in range(steps):
        mid = (lo + hi) / 2
        s = sky(mid)
        lo = np.where(s, mid, lo)
        hi = np.where(s, hi, mid)
    return [
        [round(float(u), 1), round(float(v), 1)] for u, v, k in zip(us, lo, keep, strict=True) if k
    ]
