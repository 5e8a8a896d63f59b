"""The difference map of two surveys as an RGBA PNG for a web map's image overlay.

Same conventions as the hillshade (`app.geo.hillshade`): the picture is on a Web Mercator
grid spanning the common grid's WGS84 bounds [west, south, east, north], so a Leaflet
image overlay, which stretches linearly in Web Mercator between those corners, lines up.
Red is cut (after below before), blue is fill, stronger with the change up to `scale_m`;
a change within the noise threshold is a faint grey, no data is transparent. The licence
outline is drawn in black.
"""

from __future__ import annotations

import cv2
import numpy as np
from pyproj import Transformer
from scipy.ndimage import map_coordinates
from shapely.geometry import MultiPolygon, Polygon

from app.geo.crs import WGS84
from app.geo.hillshade import WEB_MERCATOR
from app.geo.volumes import VolumeResult


def picture_size(bounds: list[float], cell_m: float, max_px: int) -> tuple[int, int]:
    """(width, height) in pixels: about one pixel per cell, the longer side at most max_px."""
    w, s, e, n = bounds
    to_merc = Transformer.from_crs(WGS84, WEB_MERCATOR, always_xy=True)
    (x0, x1), (y0, y1) = to_merc.transform([w, e], [s, n])
    cell = cell_m / np.cos(np.radians((s + n) / 2))
    dw, dh = max(2, int(np.ceil((x1 - x0) / cell))), max(2, int(np.ceil((y1 - y0) / cell)))
    scale = max(1.0, max(dw, dh) / max_px)
    return max(2, int(dw / scale)), max(2, int(dh / scale))


def colour_scale(result: VolumeResult) -> float:
    """The |change| drawn at full colour: the 98th percentile of the changed cells, >= 1 m."""
    d = np.abs(result.dz[np.isfinite(result.dz)])
    d = d[d > result.noise_threshold_m]
    return float(max(1.0, np.percentile(d, 98))) if d.size else 1.0


def difference_png(
    result: VolumeResult, licence_wgs84: Polygon | MultiPolygon, max_px: int = 2048
) -> tuple[bytes, list[float], float]:
    """The RGBA PNG, its [W, S, E, N] bounds and the colour scale in metres."""
    bounds = result.grid.bounds_wgs84()
    w, s, e, n = bounds
    dw, dh = picture_size(bounds, result.grid.resolution_m, max_px)
    to_merc = Transformer.from_crs(WGS84, WEB_MERCATOR, always_xy=True)
    (x0, x1), (y0, y1) = to_merc.transform([w, e], [s, n])
    mx = x0 + (x1 - x0) * (np.arange(dw) + 0.5) / dw
    my = y1 - (y1 - y0) * (np.arange(dh) + 0.5) / dh
    gx, gy = np.meshgrid(mx, my)
    lon, lat = to_merc.transform(gx.ravel(), gy.ravel(), direction="INVERSE")
    inv = ~result.grid.transform
    x, y = result.grid.link.from_wgs84(lon, lat)
    col, row = inv.a * x + inv.c - 0.5, inv.e * y + inv.f - 0.5
    dz = map_coordinates(
        result.dz.astype(np.float64), [row, col], order=0, mode="constant", cval=np.nan
    ).reshape(dh, dw)
    scale = colour_scale(result)
    valid = np.isfinite(dz)
    d = np.nan_to_num(dz, nan=0.0)
    moved = valid & (np.abs(d) > result.noise_threshold_m)
    t = np.where(moved, 0.25 + 0.75 * np.clip(np.abs(d) / scale, 0, 1), 0.0)
    fade = (255 * (1 - t)).astype(np.uint8)
    full = np.full_like(fade, 255)
    cut, fill = moved & (d < 0), moved & (d > 0)
    bgr = np.full((dh, dw, 3), 200, np.uint8)
    bgr[cut] = np.stack([fade, fade, full], axis=-1)[cut]
    bgr[fill] = np.stack([full, fade, fade], axis=-1)[fill]
    alpha = np.where(moved, 210, np.where(valid, 40, 0)).astype(np.uint8)
    rgba = np.ascontiguousarray(np.concatenate([bgr, alpha[..., None]], axis=-1))
    parts = (
        list(licence_wgs84.geoms) if isinstance(licence_wgs84, MultiPolygon) else [licence_wgs84]
    )
    for part in parts:
        for ring in [part.exterior, *part.interiors]:
            rx, ry = to_merc.transform(*np.asarray(ring.coords).T)
            px = (np.asarray(rx) - x0) / (x1 - x0) * dw - 0.5
            py = (y1 - np.asarray(ry)) / (y1 - y0) * dh - 0.5
            pts = np.round(np.column_stack([px, py]) * 4).astype(np.int32)
            cv2.polylines(rgba, [pts], True, (0, 0, 0, 255), 1, cv2.LINE_8, shift=2)
    ok, png = cv2.imencode(".png", rgba)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return png.tobytes(), [float(v) for v in bounds], scale
