"""A frame draped on the terrain: the Web Mercator sampling map of a camera view, with
occlusion, and the frame remapped through it into a map image with transparency.

Each map pixel centre (EPSG:3857, spherical Mercator in closed form) is a lon/lat whose
ground point (DEM height) is projected into the camera. The lon/lat -> local offsets and
DEM coordinates transforms (pyproj, the site's own datum link) run on a node grid every
`NODE_PX` map pixels and are interpolated bilinearly in between: these maps are smooth to
well under a millimetre over such a step, and pyproj on every pixel would cost a second.

Occlusion: a coarse depth image (the existing caster on a grid of image pixels, about
`DEPTH_RAYS` rays, inverse slant range, 0 where a node sees sky or leaves the DEM) settles
most points: visible when nearer than the nearest first hit of the four nodes around its
pixel, hidden when farther than the farthest (tolerance max(1.5 DEM cells, 0.3 % of
range)). Neither rule reads across a silhouette, so a valley behind a ridge never borrows
the ridge's colour and no far ground bleeds over it. A point between the two (at a
silhouette, on grazing or broken ground: a third or so of them on the demo) has its own
ray cast up to just short of it, as `georef.project` does. On the demo's four views this
answers as a ray per point would for every one of 27 500 sampled pixels (only an occluder
narrower than a depth cell could be missed), with about half the rays (Tower A, 1024²:
51 k depth rays + 102 k own rays for 272 k pixels in the frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from app.geo.camera import CameraModel
from app.geo.errors import GeoError
from app.geo.georef import Site, straight_enu
from app.geo.raycast import BELOW_TERRAIN, LOCATED

R_MERCATOR = 6_378_137.0  # EPSG:3857 sphere radius, metres
MAX_SIDE = 2048  # pixels per side of a map image, at most
NODE_PX = 16  # map pixels between exact pyproj nodes
DEPTH_RAYS = 50_000  # about this many rays in the depth image
OUT = -16.0  # map coordinate of a pixel left transparent (outside any frame)
# map pixels built at once: a 2048² map of the demo peaks at 97 MB (its own 24 MB
# included) against 612 MB in one piece, in no more time (benchmarks/ortho.py --side 2048)
BAND_PX = 2**18


def ground_resolution(zoom: float) -> float:
    """Web Mercator metres per pixel at a Leaflet / slippy-map zoom level (2πR / 256·2^z)."""
    return 2 * math.pi * R_MERCATOR / (256.0 * 2.0**zoom)


def lonlat_to_mercator(lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """EPSG:3857 metres of WGS84 degrees (spherical Mercator, closed form)."""
    lon, lat = np.asarray(lon, float), np.asarray(lat, float)
    x = R_MERCATOR * np.radians(lon)
    y = R_MERCATOR * np.log(np.tan(np.pi / 4 + np.radians(lat) / 2))
    return x, y


def mercator_to_lonlat(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """WGS84 degrees of EPSG:3857 metres (the inverse of `lonlat_to_mercator`)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    lon = np.degrees(x / R_MERCATOR)
    lat = np.degrees(2 * np.arctan(np.exp(y / R_MERCATOR)) - np.pi / 2)
    return lon, lat


@dataclass(frozen=True)
class Extent:
    """A north-up Web Mercator image: west/south/east/north in EPSG:3857 metres, pixels."""

    west: float
    south: float
    east: float
    north: float
    width: int
    height: int

    def x_at(self, col: np.ndarray) -> np.ndarray:
        """EPSG:3857 x at fractional columns (pixel centres at integers)."""
        return self.west + (np.asarray(col, float) + 0.5) * (self.east - self.west) / self.width

    def y_at(self, row: np.ndarray) -> np.ndarray:
        """EPSG:3857 y at fractional rows (rows run south)."""
        return self.north - (np.asarray(row, float) + 0.5) * (self.north - self.south) / self.height

    def bounds(self) -> tuple[float, float, float, float]:
        """(south, west, north, east) degrees: the corners for Leaflet's L.imageOverlay."""
        lon, lat = mercator_to_lonlat(
            np.array([self.west, self.east]), np.array([self.south, self.north])
        )
        return float(lat[0]), float(lon[0]), float(lat[1]), float(lon[1])

    def key(self) -> tuple[float | int, ...]:
        """A hashable identity (millimetres) for caches."""
        edges = (self.west, self.south, self.east, self.north)
        return (*(round(v, 3) for v in edges), self.width, self.height)


def extent_for(
    polygon: dict[str, Any],
    zoom: float | None = None,
    size: int | None = None,
    max_side: int = MAX_SIDE,
) -> Extent:
    """The Web Mercator box of a footprint polygon (GeoJSON, as `overlay.footprint` gives
    it) at a zoom's resolution, snapped to that zoom's pixel grid so it lines up with
    tiles, or with `size` pixels on its longer side (1024 when neither is given); never
    over `max_side` pixels a side (coarser, square pixels then)."""
    rings = polygon.get("coordinates") or []
    pts = np.asarray([p[:2] for ring in rings for p in ring], float).reshape(-1, 2)
    if len(pts) < 3 or not np.isfinite(pts).all():
        raise GeoError("the frame sees no ground", "footprint")
    x, y = lonlat_to_mercator(pts[:, 0], pts[:, 1])
    x0, x1, y0, y1 = float(x.min()), float(x.max()), float(y.min()), float(y.max())
    span = max(x1 - x0, y1 - y0, 1e-3)
    if zoom is not None and size is None:
        res = ground_resolution(float(zoom))
        sx0, sx1 = math.floor(x0 / res) * res, math.ceil(x1 / res) * res
        sy0, sy1 = math.floor(y0 / res) * res, math.ceil(y1 / res) * res
        w, h = max(1, round((sx1 - sx0) / res)), max(1, round((sy1 - sy0) / res))
        if max(w, h) <= max_side:
            return Extent(sx0, sy0, sx0 + w * res, sy0 + h * res, w, h)
        res = span / max_side
    else:
        res = span / max(1, min(1024 if size is None else int(size), max_side))
    w = max(1, min(max_side, math.ceil((x1 - x0) / res - 1e-9)))
    h = max(1, min(max_side, math.ceil((y1 - y0) / res - 1e-9)))
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return Extent(cx - w * res / 2, cy - h * res / 2, cx + w * res / 2, cy + h * res / 2, w, h)


@dataclass(frozen=True)
class SamplingMap:
    """Where each map pixel samples the frame: OpenCV fixed-point maps (`cv2.convertMaps`),
    and how the pixels were judged."""

    extent: Extent
    map1: np.ndarray  # (h, w, 2) int16
    map2: np.ndarray  # (h, w) uint16
    frame_size: tuple[int, int]  # (width, height) of the frames it samples
    counts: dict[str, int]

    @property
    def nbytes(self) -> int:
        """Memory held by the maps."""
        return int(self.map1.nbytes + self.map2.nbytes)


def _nodes(n: int, step: int) -> np.ndarray:
    """Fractional pixel positions 0 .. n-1 at about `step` apart (both ends included)."""
    return np.linspace(0.0, n - 1.0, max(2, math.ceil((n - 1) / step) + 1))


def _weights(n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """For n pixels on a `_nodes` grid of k nodes: each pixel's node below and its weight."""
    f = np.arange(n) * ((k - 1) / max(n - 1, 1))
    i0 = np.minimum(f.astype(np.int64), k - 2)
    return i0, f - i0


@dataclass(frozen=True)
class _Ground:
    """The lon/lat -> (e, n, DEM column, DEM row) transforms exact on the node grid and
    interpolated along the rows already; `rows` interpolates a band down the columns."""

    cols: np.ndarray  # (4, node rows, width)
    height: int

    @staticmethod
    def of(site: Site, ext: Extent) -> _Ground:
        """pyproj on the node grid of an extent, then bilinear along each node row."""
        ni, nj = _nodes(ext.width, NODE_PX), _nodes(ext.height, NODE_PX)
        lon, lat = mercator_to_lonlat(*np.meshgrid(ext.x_at(ni), ext.y_at(nj)))
        e, n = site.frame.lonlat_to_enu(lon.ravel(), lat.ravel())
        gx, gy = site.frame.grid.link.from_wgs84(lon.ravel(), lat.ravel())
        vals = np.stack([np.asarray(a, float).reshape(lon.shape) for a in (e, n, gx, gy)])
        i0, wi = _weights(ext.width, len(ni))
        return _Ground(vals[:, :, i0] * (1 - wi) + vals[:, :, i0 + 1] * wi, ext.height)

    def rows(self, site: Site, r0: int, r1: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per map pixel of rows r0..r1-1 (flattened): ground offsets e, n from the camera
        and DEM height (NaN off the DEM)."""
        j0, wj = _weights(self.height, self.cols.shape[1])
        j0, wj = j0[r0:r1], wj[r0:r1, None]
        up = [(c[j0] * (1 - wj) + c[j0 + 1] * wj).ravel() for c in self.cols]
        return up[0], up[1], site.frame.grid.sample(up[2], up[3])


def _lens_limits(model: CameraModel) -> tuple[float, float]:
    """|x/z|, |y/z| bounds a little past the frame's border rays (distortion polynomials
    fold far-off points back into the picture; those are refused)."""
    w, h = model.width, model.height
    t = np.linspace(0, 1, 9)
    border = np.vstack(
        [
            np.column_stack([t * w - 0.5, np.full_like(t, -0.5)]),
            np.column_stack([t * w - 0.5, np.full_like(t, h - 0.5)]),
            np.column_stack([np.full_like(t, -0.5), t * h - 0.5]),
            np.column_stack([np.full_like(t, w - 0.5), t * h - 0.5]),
        ]
    )
    cam = model.pixels_to_rays(border) @ model.r.T
    return (
        float(np.abs(cam[:, 0] / cam[:, 2]).max() * 1.05),
        float(np.abs(cam[:, 1] / cam[:, 2]).max() * 1.05),
    )


@dataclass(frozen=True)
class DepthImage:
    """Inverse slant range (1/m; 0 where nothing is hit within range) at image nodes."""

    inv: np.ndarray  # (nv, nu)
    step_u: float
    step_v: float

    @staticmethod
    def cast(site: Site, model: CameraModel, max_range_m: float, rays: int) -> DepthImage:
        """Cast a node grid spanning the picture's edges (-0.5 .. size - 0.5)."""
        w, h = model.width, model.height
        step = max(2.0, math.sqrt(w * h / rays))
        nu, nv = math.ceil(w / step) + 1, math.ceil(h / step) + 1
        uu, vv = np.meshgrid(np.linspace(-0.5, w - 0.5, nu), np.linspace(-0.5, h - 0.5, nv))
        uv = np.column_stack([uu.ravel(), vv.ravel()])
        res = site.cast(model.pixels_to_rays(uv), max_range_m)
        slant = res.distance * np.sqrt(1.0 + res.rise**2)
        inv = np.where(res.status == LOCATED, 1.0 / np.maximum(slant, 1e-3), 0.0)
        inv = np.where(res.status == BELOW_TERRAIN, 1.0 / max(site.min_range_m, 1e-3), inv)
        return DepthImage(inv.reshape(nv, nu), w / (nu - 1), h / (nv - 1))

    def span_at(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nearest and the farthest first-hit range of the four nodes around each pixel
        (inf: a node that sees nothing within range)."""
        nv, nu = self.inv.shape
        i = np.minimum(np.clip((uv[:, 0] + 0.5) / self.step_u, 0, nu - 1).astype(np.int64), nu - 2)
        j = np.minimum(np.clip((uv[:, 1] + 0.5) / self.step_v, 0, nv - 1).astype(np.int64), nv - 2)
        g = self.inv
        c00, c10, c01, c11 = g[j, i], g[j, i + 1], g[j + 1, i], g[j + 1, i + 1]
        lo = np.minimum(np.minimum(c00, c10), np.minimum(c01, c11))
        hi = np.maximum(np.maximum(c00, c10), np.maximum(c01, c11))
        with np.errstate(divide="ignore"):
            return np.where(hi > 0, 1.0 / hi, np.inf), np.where(lo > 0, 1.0 / lo, np.inf)


def visible(
    site: Site, depth: DepthImage, enu: np.ndarray, uv: np.ndarray, cap: float
) -> np.ndarray:
    """Which ground points (straight-ray ENU, their pixels in frame) the camera sees.

    The depth image settles a point nearer than the nearest terrain seen around its pixel
    (visible) or farther than the farthest (hidden), both within the tolerance; a point in
    between (a silhouette, grazing or broken ground) has its own ray cast up to just short
    of it, as `georef.project` does."""
    if not len(enu):
        return np.zeros(0, bool)
    rng = np.linalg.norm(enu, axis=1)
    tol = np.maximum(1.5 * site.terrain.cell_m, 0.003 * rng)
    near, far = depth.span_at(uv)
    seen = rng <= near + tol
    unsure = np.flatnonzero(~seen & (rng <= far + tol))
    if len(unsure):
        r, p = rng[unsure], enu[unsure]
        res = site.cast(p / r[:, None], np.hypot(p[:, 0], p[:, 1]) * (1 - tol[unsure] / r))
        seen[unsure] = ~np.isin(res.status, (LOCATED, BELOW_TERRAIN))
    return seen


def sampling_map(
    site: Site,
    model: CameraModel,
    ext: Extent,
    max_range_m: float | None = None,
    depth_rays: int = DEPTH_RAYS,
    band_px: int = BAND_PX,
) -> SamplingMap:
    """For each map pixel, the frame pixel that shows its ground point: in front of the
    camera, in the frame, within range (the site's by default) and not hidden. Built in
    bands of whole rows of about `band_px` pixels (the same maps, a bounded peak memory)."""
    cap = site.max_range_m if max_range_m is None else float(max_range_m)
    ground = _Ground.of(site, ext)
    lx, ly = _lens_limits(model)
    depth: DepthImage | None = None  # cast once, when a band first has a point in frame
    m1 = np.empty((ext.height, ext.width, 2), np.int16)
    m2 = np.empty((ext.height, ext.width), np.uint16)
    counts = {"pixels": ext.width * ext.height, "in_frame": 0, "visible": 0}
    step = max(1, band_px // ext.width)
    for r0 in range(0, ext.height, step):
        r1 = min(ext.height, r0 + step)
        e, n, h = ground.rows(site, r0, r1)
        dist = np.hypot(e, n)
        cand = np.flatnonzero(np.isfinite(h) & (dist <= cap) & (dist >= site.min_range_m))
        enu = straight_enu(site, e[cand], n[cand], h[cand])
        cam = enu @ model.r.T
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            front = (z > 1e-6) & (np.abs(cam[:, 0]) <= lx * z) & (np.abs(cam[:, 1]) <= ly * z)
        cand, enu = cand[front], enu[front]
        uv, _ = model.project_enu(enu)
        inside = model.in_frame(uv)
        cand, enu, uv = cand[inside], enu[inside], uv[inside]
        counts["in_frame"] += len(cand)
        if len(cand) and depth is None:
            depth = DepthImage.cast(site, model, cap * 1.02 + 2 * site.terrain.cell_m, depth_rays)
        if depth is not None:
            seen = visible(site, depth, enu, uv, cap)
            cand, uv = cand[seen], uv[seen]
        counts["visible"] += len(cand)
        mx = np.full(e.size, OUT, np.float32)
        my = np.full(e.size, OUT, np.float32)
        # clamped into the pixel centres' span: linear sampling never mixes in the border
        mx[cand] = np.clip(uv[:, 0], 0, model.width - 1)
        my[cand] = np.clip(uv[:, 1], 0, model.height - 1)
        shape = (r1 - r0, ext.width)
        m1[r0:r1], m2[r0:r1] = cv2.convertMaps(mx.reshape(shape), my.reshape(shape), cv2.CV_16SC2)
    return SamplingMap(ext, m1, m2, (model.width, model.height), counts)


def drape(frame_bgr: np.ndarray, smap: SamplingMap) -> np.ndarray:
    """The frame on the map: BGRA uint8, alpha 0 where hidden, off-frame or out of range."""
    h, w = frame_bgr.shape[:2]
    if (w, h) != smap.frame_size:
        raise GeoError(
            f"the frame is {w}x{h} but the map samples {smap.frame_size[0]}x{smap.frame_size[1]}",
            "frame",
        )
    code = cv2.COLOR_GRAY2BGRA if frame_bgr.ndim == 2 else cv2.COLOR_BGR2BGRA
    src = cv2.cvtColor(frame_bgr, code)
    return cv2.remap(
        src,
        smap.map1,
        smap.map2,
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0, 0),
    )
