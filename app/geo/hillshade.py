"""Shaded-relief pictures of a DEM for an offline map background."""

from __future__ import annotations

import cv2
import numpy as np
from affine import Affine
from pyproj import CRS
from rasterio.enums import Resampling
from rasterio.warp import calculate_default_transform, reproject, transform_bounds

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
    rows, cols = grid.shape
    t = grid.transform
    left, top = t.c, t.f
    right, bottom = left + t.a * cols, top + t.e * rows
    dst_t, dw, dh = calculate_default_transform(
        grid.crs, WEB_MERCATOR, cols, rows, left, bottom, right, top
    )
    assert dw is not None and dh is not None
    scale = max(1.0, max(dw, dh) / max_px)
    if scale > 1.0:
        dw, dh = int(dw / scale), int(dh / scale)
        dst_t = dst_t @ Affine.scale(scale, scale)
    s = shade(grid)
    h = grid.heights.astype(np.float64)
    bands = np.stack([s, h])
    out = np.full((2, dh, dw), np.nan)
    reproject(
        bands,
        out,
        src_transform=t,
        src_crs=grid.crs,
        dst_transform=dst_t,
        dst_crs=WEB_MERCATOR,
        src_nodata=np.nan,
        dst_nodata=np.nan,
        resampling=Resampling.bilinear,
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
    b = transform_bounds(
        WEB_MERCATOR, WGS84, dst_t.c, dst_t.f + dst_t.e * dh, dst_t.c + dst_t.a * dw, dst_t.f
    )
    return png.tobytes(), [float(v) for v in b]
