"""PNPoly against GEOS on a million points, the edge rule, and signed distances."""

from __future__ import annotations

import numpy as np
import shapely

from app.geo.pnpoly import Rings, contains, signed_distance


def licence_like(lon0: float = 114.9, lat0: float = 27.8, seed: int = 0) -> shapely.MultiPolygon:
    """An irregular 60-vertex licence area with two holes, and a second part beside it."""
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, 60))
    rad = 0.01 * (1 + 0.35 * np.sin(3 * ang) + 0.1 * rng.uniform(-1, 1, 60))
    shell = np.column_stack([lon0 + rad * np.cos(ang), lat0 + 0.8 * rad * np.sin(ang)])
    holes = [
        [
            (lon0 - 0.002, lat0 - 0.001),
            (lon0 + 0.001, lat0 - 0.0015),
            (lon0 + 0.0005, lat0 + 0.002),
        ],
        [
            (lon0 + 0.004, lat0),
            (lon0 + 0.006, lat0),
            (lon0 + 0.006, lat0 + 0.001),
            (lon0 + 0.004, lat0 + 0.001),
        ],
    ]
    main = shapely.Polygon(shell, holes)
    side = shapely.Polygon(
        [(lon0 + 0.02, lat0), (lon0 + 0.03, lat0 + 0.002), (lon0 + 0.025, lat0 + 0.01)]
    )
    mp = shapely.MultiPolygon([main, side])
    assert mp.is_valid
    return mp


def rings_of(geom: shapely.Polygon | shapely.MultiPolygon) -> Rings:
    """PitWatch rings of a shapely geometry."""
    polys = geom.geoms if isinstance(geom, shapely.MultiPolygon) else [geom]
    return Rings.of([np.array(r.coords) for p in polys for r in [p.exterior, *p.interiors]])


def test_million_points_agree_with_geos_away_from_edges() -> None:
    """1e6 points, half within a metre of an edge: same answer as shapely beyond 1e-9°."""
    geom = licence_like()
    rng = np.random.default_rng(42)
    x0, y0, x1, y1 = geom.bounds
    n = 500_000
    ux, uy = rng.uniform(x0 - 0.002, x1 + 0.002, n), rng.uniform(y0 - 0.002, y1 + 0.002, n)
    # near-edge points: a random spot on a random edge, pushed up to 1 m (9e-6°) off it
    segs = []
    for p in geom.geoms:
        for r in [p.exterior, *p.interiors]:
            c = np.array(r.coords)
            segs.append(np.column_stack([c[:-1], c[1:]]))
    segs = np.concatenate(segs)
    pick = segs[rng.integers(0, len(segs), n)]
    t = rng.uniform(0, 1, n)[:, None]
    on = pick[:, :2] + t * (pick[:, 2:] - pick[:, :2])
    off = rng.uniform(-9e-6, 9e-6, (n, 2))
    ex, ey = on[:, 0] + off[:, 0], on[:, 1] + off[:, 1]
    x, y = np.concatenate([ux, ex]), np.concatenate([uy, ey])
    ours = contains(rings_of(geom), x, y)
    shapely.prepare(geom)
    geos = shapely.contains_xy(geom, x, y)
    far = shapely.distance(geom.boundary, shapely.points(x, y)) > 1e-9
    assert far.sum() > 990_000  # nearly every point is decided, including the near ones
    assert np.array_equal(ours[far], geos[far])
    assert ours[n:].any() and (~ours[n:]).any()


def test_edge_rule_gives_every_point_of_a_shared_edge_one_owner() -> None:
    """Two squares sharing an edge: points on it belong to exactly one of them."""
    a = Rings.of([np.array([(0, 0), (1, 0), (1, 1), (0, 1)], float)])
    b = Rings.of([np.array([(1, 0), (2, 0), (2, 1), (1, 1)], float)])
    y = np.linspace(0.01, 0.99, 99)
    x = np.ones_like(y)
    owners = contains(a, x, y).astype(int) + contains(b, x, y).astype(int)
    assert (owners == 1).all()
    # a vertex shared by the four squares of a 2x2 grid has exactly one owner too
    quads = [
        Rings.of([np.array([(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)], float)])
        for i in (0, 1)
        for j in (0, 1)
    ]
    assert sum(bool(contains(q, np.array([1.0]), np.array([1.0]))[0]) for q in quads) == 1


def test_signed_distance_in_metres_and_holes() -> None:
    """Positive outside, negative inside, holes count as outside; nearest points on edges."""
    sq = np.array([(0, 0), (100, 0), (100, 100), (0, 100)], float)
    hole = np.array([(40, 40), (60, 40), (60, 60), (40, 60)], float)
    r = Rings.of([sq, hole])
    d, near = signed_distance(
        r, np.array([50.0, 10.0, 130.0, 50.0]), np.array([50.0, 50.0, 50.0, 45.0])
    )
    assert np.allclose(d, [10.0, -10.0, 30.0, 5.0])
    assert np.allclose(near[2], [100.0, 50.0])
    poly = shapely.Polygon(sq, [hole])
    rng = np.random.default_rng(1)
    px, py = rng.uniform(-20, 120, 2000), rng.uniform(-20, 120, 2000)
    d, _ = signed_distance(r, px, py)
    ref = shapely.distance(poly.boundary, shapely.points(px, py))
    ref = np.where(shapely.contains_xy(poly, px, py), -ref, ref)
    assert np.allclose(d, ref, atol=1e-9)
