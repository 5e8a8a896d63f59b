"""The licence index answers as shapely on random points among many mines (holes and
multipolygons included), and as PNPoly on edges and vertices."""

from __future__ import annotations

import numpy as np
import shapely

from app.geo.pnpoly import Rings, contains
from app.geo.pnpoly_index import AreaIndex
from tests.geo.test_pnpoly import rings_of


def province(n: int, vertices: int = 1000, seed: int = 0) -> list[shapely.Geometry]:
    """n irregular licences of about `vertices` vertices on a 5 km grid, each with a hole;
    every third one a multipolygon with a second part; some touch or overlap."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    out: list[shapely.Geometry] = []
    for k in range(n):
        cx = 114.0 + (k % side) * 0.05 + rng.uniform(-0.01, 0.01)
        cy = 26.0 + (k // side) * 0.05 + rng.uniform(-0.01, 0.01)
        ang = np.sort(rng.uniform(0, 2 * np.pi, vertices))
        rad = 0.012 * (1 + 0.35 * np.sin(3 * ang) + 0.005 * rng.uniform(-1, 1, vertices))
        shell = np.column_stack([cx + rad * np.cos(ang), cy + 0.8 * rad * np.sin(ang)])
        hole = [(cx - 0.002, cy - 0.001), (cx + 0.001, cy - 0.0015), (cx + 0.0005, cy + 0.002)]
        p: shapely.Geometry = shapely.Polygon(shell, [hole])
        if k % 3 == 0:
            side_part = shapely.Polygon(
                [(cx + 0.015, cy), (cx + 0.02, cy + 0.002), (cx + 0.018, cy + 0.008)]
            )
            p = shapely.MultiPolygon([p, side_part])
        assert p.is_valid
        out.append(p)
    return out


def _shapely_pairs(geoms: list[shapely.Geometry], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(point, geometry) pairs of containment by GEOS, sorted."""
    for g in geoms:
        shapely.prepare(g)
    r = shapely.STRtree(geoms).query(shapely.points(x, y), predicate="within")
    return r[:, np.lexsort((r[1], r[0]))]


def test_same_answers_as_shapely_among_many_mines() -> None:
    """300 mines of 400 vertices, 400 000 random points (one in seven in a licence)."""
    geoms = province(300, 400, seed=3)
    idx = AreaIndex.of([rings_of(g) for g in geoms])
    rng = np.random.default_rng(7)
    x0, y0, x1, y1 = shapely.total_bounds(geoms)
    x, y = rng.uniform(x0 - 0.01, x1 + 0.01, 400_000), rng.uniform(y0 - 0.01, y1 + 0.01, 400_000)
    pts, ids = idx.containing(x, y)
    ref = _shapely_pairs(geoms, x, y)
    assert len(pts) > 40_000
    assert np.array_equal(np.stack([pts, ids]), ref)
    own = idx.owner(x, y)
    assert (own >= 0).sum() == len(np.unique(pts))
    # the middle of a hole is in no licence, though inside the shell
    hx, hy = geoms[5].interiors[0].centroid.coords[0]
    assert idx.owner(np.array([hx]), np.array([hy]))[0] == -1
    assert shapely.Polygon(geoms[5].exterior).contains(shapely.Point(hx, hy))


def test_overlaps_edges_and_vertices_answer_as_pnpoly() -> None:
    """A 3x3 grid of unit squares sharing edges and an overlapping square: on every shared
    edge and vertex each point has exactly PNPoly's owners."""
    squares = [
        Rings.of([np.array([(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)], float)])
        for j in range(3)
        for i in range(3)
    ]
    squares.append(Rings.of([np.array([(0.5, 0.5), (2.5, 0.5), (2.5, 2.5), (0.5, 2.5)], float)]))
    idx = AreaIndex.of(squares)
    g = np.linspace(0, 3, 25)
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    pts, ids = idx.containing(x, y)
    got = np.zeros((len(x), len(squares)), bool)
    got[pts, ids] = True
    want = np.column_stack([contains(r, x, y) for r in squares])
    assert np.array_equal(got, want)
    assert got.sum() > len(x)  # the overlap gives some points two owners
