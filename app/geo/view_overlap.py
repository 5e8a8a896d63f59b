"""How much of one camera view another shows: the share of a frame's pixels that the other
view sees (used to pick the reference view a frame can be registered against)."""

from __future__ import annotations

import numpy as np

from app.geo.camera import CameraModel


def overlap(a: CameraModel, b: CameraModel, grid: int = 12) -> float:
    """How much two views of one camera show the same: the smaller of the fractions of each
    picture (sampled on a grid x grid lattice) that the other sees (a zoomed view inside a
    wide one overlaps it by the zoomed view's share of the wide one)."""
    return min(_seen(a, b, grid), _seen(b, a, grid))


def _seen(a: CameraModel, b: CameraModel, grid: int) -> float:
    """The fraction of `b`'s picture whose rays fall inside `a`'s picture."""
    us = (np.arange(grid) + 0.5) * b.width / grid - 0.5
    vs = (np.arange(grid) + 0.5) * b.height / grid - 0.5
    uu, vv = np.meshgrid(us, vs)
    rays = b.pixels_to_rays(np.column_stack([uu.ravel(), vv.ravel()]))
    uv, depth = a.project_enu(rays * 1000.0)
    inside = (depth > 0) & np.isfinite(uv).all(axis=1)
    inside[inside] = a.in_frame(uv[inside])
    return float(inside.mean())
