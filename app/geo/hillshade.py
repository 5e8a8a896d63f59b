"""Shaded-relief pictures of a DEM for an offline map background."""

from __future__ import annotations

import cv2
import numpy as np
from pyproj import CRS, Transformer
from scipy.ndimage import map_coordinates

from app.geo.crs import WGS84
from app.geo.dem import DemGrid

WEB_MERCATOR = CRS.from_epsg(3857)
_TINT = np.array(  # height fraction -> BGR colour (green lowlands, brown, grey, white)
    [[0.0, 95, 150, 85], [0.35, 90, 170, 190], [0.7, 120, 135, 160], [1.0, 245, 245, 245]]
)


def shade(grid: DemGrid, azimuth_deg: float = 315.0, altitude_deg: float = 45.0) -> np.ndarray:
    """Lambertian hillshade in [0, 1] (NaN where there is no data)."""
    h = grid.heights.astype(np.float64)
    dx, dy = abs(grid.transform.a), abs(grid.transform.e)
    gy, gx = np.gradient(h, dy, dx)  # rows go south, so north slope is -gy
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, gy)
    az, alt = np.radians(360.0 - azimuth_deg + 90.0), np.radians(altitude_deg)
    s = np.sin(alt) * np.cos(slope) + np.cos(alt) * np.sin(slope) * np.cos(az - aspect)
    return np.clip(s, 0.0, 1.0)


def hillshade_png(grid: DemGrid, max_px: int = 2048) -> tuple[bytes, list[float]]:
    """A tinted shaded-relief RGBA PNG on a Web Mercator grid and its [W, S, E, N] bounds.

    The picture is warped to EPSG:3857 so that a web map's image overlay, which stretches
    linearly in Web Mercator between the WGS84 corner bounds, lines up with the terrain.
    """
    w, so, e, n = grid.bounds_wgs84()
    to_merc = Transformer.from_crs(WGS84, WEB_MERCATOR, always_xy=True)
    (x0, x1), (y0, y1) = to_merc.transform([w, e], [so, n])
    # about one picture pixel per DEM cell (Web Mercator metres grow as 1/cos(latitude))
    cell = min(abs(grid.transform.a), abs(grid.transform.e)) / np.cos(np.radians((so + n) / 2))
    dw = max(2, int(np.ceil((x1 - x0) / cell)))
    dh = max(2, int(np.ceil((y1 - y0) / cell)))
    scale = max(1.0, max(dw, dh) / max_px)
    dw, dh = max(2, int(dw / scale)), max(2, int(dh / scale))
    # each picture pixel's centre, back through WGS84 and the DEM's datum link to the grid
    mx = x0 + (x1 - x0) * (np.arange(dw) + 0.5) / dw
    my = y1 - (y1 - y0) * (np.arange(dh) + 0.5) / dh
    gx, gy = np.meshgrid(mx, my)
    lon, lat = to_merc.transform(gx.ravel(), gy.ravel(), direction="INVERSE")
    col, row = grid.to_colrow(*grid.link.from_wgs84(lon, lat))
    s = shade(grid)
    h = grid.heights.astype(np.float64)
    out = np.stack(
        [
            map_coordinates(band, [row, col], order=1, mode="constant", cval=np.nan).reshape(dh, dw)
            for band in (s, h)
        ]
    )
    sh, hh = out
    valid = np.isfinite(sh) & np.isfinite(hh)
    lo, hi = (np.nanmin(h), np.nanmax(h)) if np.isfinite(h).any() else (0.0, 1.0)
    frac = np.clip((np.nan_to_num(hh, nan=lo) - lo) / max(hi - lo, 1e-6), 0, 1)
    tint = np.stack([np.interp(frac, _TINT[:, 0], _TINT[:, k]) for k in (1, 2, 3)], axis=-1)
    light = (0.35 + 0.75 * np.nan_to_num(sh, nan=0.0))[..., None]
    bgr = np.clip(tint * light, 0, 255).astype(np.uint8)
    alpha = np.where(valid, 255, 0).astype(np.uint8)[..., None]
    ok, png = cv2.imencode(".png", np.concatenate([bgr, alpha], axis=-1))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return png.tobytes(), [float(w), float(so), float(e), float(n)]
