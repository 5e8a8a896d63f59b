"""The floor contour (app/geo/contours.py) against analytic terrain: a cone and a
paraboloid whose contour at a level is a known circle, clipped to licence polygons."""

from __future__ import annotations

import numpy as np
import pytest
from affine import Affine
from pyproj import CRS, Transformer

from app.geo.contours import contour_in_polygon, floor_contour_lonlat, segments
from app.geo.dem import DemGrid

CELL = 10.0
X0, Y0 = 600_000.0, 5_200_000.0
N = 301
CX, CY = X0 + N * CELL / 2, Y0 + N * CELL / 2


def _grid(f) -> DemGrid:  # type: ignore[no-untyped-def]
    """A UTM 32N grid of N x N cells, heights f(x, y) at the cell centres."""
    cols, rows = np.meshgrid(np.arange(N), np.arange(N))
    x, y = X0 + (cols + 0.5) * CELL, Y0 + N * CELL - (rows + 0.5) * CELL
    return DemGrid(
        f(x, y).astype(np.float32), Affine(CELL, 0, X0, 0, -CELL, Y0 + N * CELL), CRS(32632)
    )


def _box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]], float)


BIG = _box(CX - 1400, CY - 1400, CX + 1400, CY + 1400)


@pytest.mark.parametrize(
    ("f", "level", "radius"),
    [
        # a pit (inverted cone): 200 m deep at the centre, 10 % slope; level 250 -> r 500 m
        (lambda x, y: 200 + 0.1 * np.hypot(x - CX, y - CY), 250.0, 500.0),
        # a paraboloid bowl: h = 500 + r²/1000; level 500 + 640 -> r 800 m
        (lambda x, y: 500 + ((x - CX) ** 2 + (y - CY) ** 2) / 1000, 1140.0, 800.0),
        # a hill (cone up): 900 m at the top, r = 10 × (900 − level)
        (lambda x, y: 900 - 0.1 * np.hypot(x - CX, y - CY), 880.0, 200.0),
    ],
)
def test_circle_within_half_a_cell(f, level: float, radius: float) -> None:  # type: ignore[no-untyped-def]
    lines = contour_in_polygon(_grid(f), level, [BIG])
    assert len(lines) == 1  # one closed line, merged
    line = lines[0]
    assert np.allclose(line[0], line[-1])  # closed
    r = np.hypot(line[:, 0] - CX, line[:, 1] - CY)
    assert np.abs(r - radius).max() < CELL / 2
    # it goes all the way round: vertex spacing about a cell
    ang = np.sort(np.arctan2(line[:, 1] - CY, line[:, 0] - CX))
    assert np.diff(ang).max() < 2 * CELL / radius


def test_clipped_to_the_polygon_and_its_hole() -> None:
    grid = _grid(lambda x, y: 500 + ((x - CX) ** 2 + (y - CY) ** 2) / 1000)
    east = _box(CX, CY - 1400, CX + 1400, CY + 1400)
    lines = contour_in_polygon(grid, 1140.0, [east])
    pts = np.concatenate(lines)
    assert pts[:, 0].min() >= CX - 1e-6
    assert len(lines) == 1 and np.hypot(*(pts - [CX, CY]).T).max() < 800 + CELL / 2
    hole = _box(CX + 700, CY - 100, CX + 900, CY + 100)
    holed = contour_in_polygon(grid, 1140.0, [BIG, hole])
    pts = np.concatenate(holed)
    inside_hole = (pts[:, 0] > CX + 701) & (pts[:, 0] < CX + 899) & (np.abs(pts[:, 1] - CY) < 99)
    assert not inside_hole.any() and len(holed) == 1  # cut once: one open line
    assert contour_in_polygon(grid, 100.0, [BIG]) == []  # the level is below the ground


def test_no_data_and_saddle() -> None:
    z = np.array([[0.0, 1.0], [1.0, 0.0]])  # a saddle: two segments
    seg = segments(z, 0.5)
    assert seg.shape == (2, 2, 2)
    z2 = np.array([[0.0, np.nan], [1.0, 0.0]])
    assert segments(z2, 0.5).shape == (0, 2, 2)
    # every segment end lies on a cell edge where interpolation gives the level
    rng = np.random.default_rng(3)
    z3 = rng.normal(size=(20, 30))
    for p in segments(z3, 0.2).reshape(-1, 2):
        c, r = p
        if float(c).is_integer():
            a, b = z3[int(np.floor(r)), int(c)], z3[int(np.floor(r)) + 1, int(c)]
            t = r - np.floor(r)
        else:
            a, b = z3[int(r), int(np.floor(c))], z3[int(r), int(np.floor(c)) + 1]
            t = c - np.floor(c)
        assert a + t * (b - a) == pytest.approx(0.2, abs=1e-9)


def test_lonlat_round_trip_is_the_circle() -> None:
    grid = _grid(lambda x, y: 200 + 0.1 * np.hypot(x - CX, y - CY))
    ll = Transformer.from_crs(32632, 4326, always_xy=True)
    lon, lat = ll.transform(BIG[:, 0], BIG[:, 1])
    lines = floor_contour_lonlat(grid, 250.0, [np.column_stack([lon, lat])])
    back = Transformer.from_crs(4326, 32632, always_xy=True)
    x, y = back.transform(lines[0][:, 0], lines[0][:, 1])
    assert np.abs(np.hypot(np.asarray(x) - CX, np.asarray(y) - CY) - 500).max() < CELL / 2
