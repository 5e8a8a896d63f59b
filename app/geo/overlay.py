"""What a frame sees: its ground footprint, and polygons drawn into the picture."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
from pyproj import Geod

from app.geo.camera import CameraModel
from app.geo.raycast import LOCATED
from app.geo.spatial import Site, project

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
    dist = np.where(ok, res.distance, site.max_range_m)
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
        front = (pr.depth > 0) & np.isfinite(pr.uv).all(axis=1)
        # keep only points whose projection is trustworthy: in front, within 3 frame sizes
        near = (
            front
            & (np.abs(pr.uv[:, 0] - cam.width / 2) < 3 * cam.width)
            & (np.abs(pr.uv[:, 1] - cam.height / 2) < 3 * cam.height)
        )
        cur: list[list[float]] = []
        vis: list[bool] = []
        for i in range(len(pts) - 1):
            if not (near[i] and near[i + 1]):
                if cur:
                    lines.append({"points": cur, "visible": vis})
                cur, vis = [], []
                continue
            a, b = pr.uv[i], pr.uv[i + 1]
            span = _clip(a, b, cam.width, cam.height)
            if span is None:
                if cur:
                    lines.append({"points": cur, "visible": vis})
                cur, vis = [], []
                continue
            t0, t1 = span
            pa, pb = a + t0 * (b - a), a + t1 * (b - a)
            if not cur:
                cur.append([round(float(pa[0]), 2), round(float(pa[1]), 2)])
                vis.append(bool(pr.visible[i]))
            cur.append([round(float(pb[0]), 2), round(float(pb[1]), 2)])
            vis.append(bool(pr.visible[i + 1]))
            if t1 < 1.0:
                lines.append({"points": cur, "visible": vis})
                cur, vis = [], []
        if len(cur) > 1:
            lines.append({"points": cur, "visible": vis})
    return [ln for ln in lines if len(ln["points"]) > 1]
