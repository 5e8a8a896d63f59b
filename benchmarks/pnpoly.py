"""Containment speed of PitWatch against GEOS (shapely), same points, same run.

Run: python3 benchmarks/pnpoly.py [--points 1000000] [--runs 3]

1. One licence-like multipolygon (74 vertices, two holes): PNPoly `contains` against
   `shapely.contains_xy` on the prepared geometry, points/s.
2. Province scale: 10, 100 and 1000 licences of 1000 vertices (holes, multipolygons),
   random points over their extent; which licences contain each point. PitWatch's
   `AreaIndex` (grid of boxes + edge bands) against the strongest GEOS baseline: an
   STRtree of prepared geometries, the faster of `query(points, predicate="within")` and
   `query(points)` + `contains_xy` on the candidate pairs (shapely points made outside the
   timing). ns per point.

Every figure is the median (min-max) of `--runs` runs; each run takes the best of 3 timings.
Answers are compared pair by pair.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.geo.pnpoly import contains
from app.geo.pnpoly_index import AreaIndex
from tests.geo.test_pnpoly import licence_like, rings_of
from tests.geo.test_pnpoly_index import province


def best_of(fn: Callable[[], Any], repeats: int = 3) -> float:
    """Fastest wall time of several calls."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def _fmt(xs: list[float], spec: str) -> str:
    """Median (min-max)."""
    return f"{statistics.median(xs):{spec}} ({min(xs):{spec}}-{max(xs):{spec}})"


def single(n: int, runs: int) -> None:
    """One multipolygon: points/s of both."""
    geom = licence_like()
    rings = rings_of(geom)
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = geom.bounds
    x = rng.uniform(x0 - 0.005, x1 + 0.005, n)
    y = rng.uniform(y0 - 0.005, y1 + 0.005, n)
    contains(rings, x[:100], y[:100])  # compile
    shapely.prepare(geom)
    ours, geos = [], []
    for _ in range(runs):
        ours.append(n / best_of(lambda: contains(rings, x, y)))
        geos.append(n / best_of(lambda: shapely.contains_xy(geom, x, y)))
    same = np.array_equal(contains(rings, x, y), shapely.contains_xy(geom, x, y))
    ratio = [a / b for a, b in zip(ours, geos, strict=True)]
    print(f"one multipolygon (74 vertices, 2 holes), {n} points; points/s, median (min-max)")
    print(f"  PitWatch PNPoly (numba)          : {_fmt(ours, ',.0f')}")
    print(f"  shapely.contains_xy (prepared)   : {_fmt(geos, ',.0f')}")
    print(f"  ratio PitWatch / shapely         : {_fmt(ratio, '.2f')}x; identical: {same}")


def _geos(tree: shapely.STRtree, geoms: np.ndarray, pts: np.ndarray, x: Any, y: Any) -> Any:
    """Candidate pairs by box, then contains_xy on each pair."""
    p, g = tree.query(pts)
    keep = shapely.contains_xy(geoms[g], x[p], y[p])
    return p[keep], g[keep]


def _at_scale(mines: int, n: int, runs: int) -> None:
    """ns per point at one number of licences."""
    geoms = province(mines)
    idx = AreaIndex.of([rings_of(g) for g in geoms])
    garr = np.array(geoms, dtype=object)
    for g in geoms:
        shapely.prepare(g)
    tree = shapely.STRtree(geoms)
    rng = np.random.default_rng(1)
    x0, y0, x1, y1 = shapely.total_bounds(geoms)
    x, y = rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)
    pts = shapely.points(x, y)
    idx.containing(x[:10], y[:10])  # compile
    ours, within, pairs = [], [], []
    for _ in range(runs):
        ours.append(1e9 * best_of(lambda: idx.containing(x, y)) / n)
        within.append(1e9 * best_of(lambda: tree.query(pts, predicate="within")) / n)
        pairs.append(1e9 * best_of(lambda: _geos(tree, garr, pts, x, y)) / n)
    p, k = idx.containing(x, y)
    r = tree.query(pts, predicate="within")
    r = r[:, np.lexsort((r[1], r[0]))]
    same = np.array_equal(np.stack([p, k]), r)
    geos = [min(a, b) for a, b in zip(within, pairs, strict=True)]
    ratio = [g / o for g, o in zip(geos, ours, strict=True)]
    print(
        f"  {mines:>4} licences: PitWatch AreaIndex {_fmt(ours, '.0f')}; GEOS STRtree "
        f"within {_fmt(within, '.0f')}, query+contains_xy {_fmt(pairs, '.0f')}; "
        f"GEOS best / PitWatch {_fmt(ratio, '.1f')}x; {len(p)} hits, identical: {same}"
    )


def province_scale(n: int, runs: int) -> None:
    """ns per point at 10, 100 and 1000 licences."""
    print(f"\nprovince scale: licences of 1000 vertices, {n} random points; ns/point")
    for mines in (10, 100, 1000):
        _at_scale(mines, n, runs)


def main() -> None:
    """Print both comparisons."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    single(2 * args.points, args.runs)
    province_scale(args.points, args.runs)


if __name__ == "__main__":
    main()
