"""PNPoly containment and signed boundary distance, vectorised over points (numba).

W. R. Franklin's crossing test: a point is inside when a ray towards +x crosses the
polygon's edges an odd number of times. Rings of one polygon (its shell and holes) and the
parts of a multipolygon are all tested together with the even-odd rule, so holes need no
special case. Edge rule (half-open, as PNPoly): an edge counts when exactly one end is
strictly above the point (`(yi > y) != (yj > y)`), and the point is left of the crossing;
so a point on a bottom or left edge is inside, on a top or right edge outside, and a grid
of polygons that share edges gives every point exactly one owner.

Rings are flattened: `xs`, `ys` hold every ring's vertices (closed or not), `starts` the
offset of each ring, with a final sentinel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


@dataclass(frozen=True)
class Rings:
    """The rings of one (multi)polygon, flattened, with their bounding box."""

    xs: np.ndarray
    ys: np.ndarray
    starts: np.ndarray
    bbox: tuple[float, float, float, float]

    @staticmethod
    def of(rings: list[np.ndarray]) -> Rings:
        """From a list of (k, 2) vertex arrays (the closing vertex may be repeated)."""
        parts = []
        for r in rings:
            r = np.asarray(r, np.float64)[:, :2]
            if len(r) > 1 and np.array_equal(r[0], r[-1]):
                r = r[:-1]
            parts.append(r)
        starts = np.cumsum([0] + [len(p) for p in parts]).astype(np.int64)
        allv = np.concatenate(parts) if parts else np.zeros((0, 2))
        bbox = (
            (
                float(allv[:, 0].min()),
                float(allv[:, 1].min()),
                float(allv[:, 0].max()),
                float(allv[:, 1].max()),
            )
            if len(allv)
            else (0.0, 0.0, -1.0, -1.0)
        )
        return Rings(
            np.ascontiguousarray(allv[:, 0]), np.ascontiguousarray(allv[:, 1]), starts, bbox
        )


@numba.njit(cache=True, fastmath=False)
def _inside_one(x: float, y: float, xs: np.ndarray, ys: np.ndarray, starts: np.ndarray) -> bool:
    """Even-odd crossing test of one point against every ring."""
    c = False
    for r in range(len(starts) - 1):
        a, b = starts[r], starts[r + 1]
        j = b - 1
        for i in range(a, b):
            yi, yj = ys[i], ys[j]
            if (yi > y) != (yj > y):
                xi, xj = xs[i], xs[j]
                if x < (xj - xi) * (y - yi) / (yj - yi) + xi:
                    c = not c
            j = i
    return c


@numba.njit(parallel=True, cache=True)
def _inside_many(
    px: np.ndarray,
    py: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    starts: np.ndarray,
    x0: float,
    y0: float,
    x1: float,
    y1: float,
) -> np.ndarray:
    """Containment of many points, skipping those outside the bounding box."""
    out = np.zeros(len(px), np.bool_)
    for k in numba.prange(len(px)):
        x, y = px[k], py[k]
        if x0 <= x <= x1 and y0 <= y <= y1:
            out[k] = _inside_one(x, y, xs, ys, starts)
    return out


# small point sets run faster without the thread pool's start-up
PARALLEL_MIN = 5000
_inside_serial = numba.njit(cache=True)(_inside_many.py_func)


def contains(rings: Rings, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Boolean mask of the points inside the (multi)polygon."""
    x = np.ascontiguousarray(x, np.float64)
    y = np.ascontiguousarray(y, np.float64)
    kernel = _inside_many if len(x) >= PARALLEL_MIN else _inside_serial
    return kernel(x, y, rings.xs, rings.ys, rings.starts, *rings.bbox)


@numba.njit(parallel=True, cache=True)
def _nearest_many(
    px: np.ndarray, py: np.ndarray, xs: np.ndarray, ys: np.ndarray, starts: np.ndarray
) -> np.ndarray:
    """(n, 3): distance to the nearest edge and that nearest boundary point (x, y)."""
    out = np.empty((len(px), 3))
    for k in numba.prange(len(px)):
        x, y = px[k], py[k]
        best, bx, by = np.inf, np.nan, np.nan
        for r in range(len(starts) - 1):
            a, b = starts[r], starts[r + 1]
            j = b - 1
            for i in range(a, b):
                ax, ay, ex, ey = xs[j], ys[j], xs[i] - xs[j], ys[i] - ys[j]
                ll = ex * ex + ey * ey
                t = 0.0 if ll == 0 else ((x - ax) * ex + (y - ay) * ey) / ll
                t = min(1.0, max(0.0, t))
                qx, qy = ax + t * ex, ay + t * ey
                d = (x - qx) ** 2 + (y - qy) ** 2
                if d < best:
                    best, bx, by = d, qx, qy
                j = i
        out[k, 0] = np.sqrt(best)
        out[k, 1] = bx
        out[k, 2] = by
    return out


_nearest_serial = numba.njit(cache=True)(_nearest_many.py_func)


def nearest_boundary(rings: Rings, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unsigned distance to the nearest edge and the nearest boundary points (n, 2)."""
    x = np.ascontiguousarray(x, np.float64)
    y = np.ascontiguousarray(y, np.float64)
    nearest = _nearest_many if len(x) >= PARALLEL_MIN else _nearest_serial
    near = nearest(x, y, rings.xs, rings.ys, rings.starts)
    return near[:, 0], near[:, 1:]


def signed_distance(rings: Rings, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance to the boundary (positive outside) and the nearest boundary points
    (n, 2), in the rings' own units (use a metric frame for metres)."""
    dist, near = nearest_boundary(rings, x, y)
    return np.where(contains(rings, x, y), -dist, dist), near
