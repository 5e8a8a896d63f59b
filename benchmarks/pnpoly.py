"""Points per second of PitWatch's PNPoly and of shapely.contains_xy on the same data.

Run: python3 benchmarks/pnpoly.py [--points 2000000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import shapely

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.geo.pnpoly import contains
from tests.geo.test_pnpoly import licence_like, rings_of


def best_of(fn, repeats: int = 5) -> float:  # type: ignore[no-untyped-def]
    """Fastest wall time of several runs."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    """Print points/s for both and their ratio."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=2_000_000)
    args = ap.parse_args()
    geom = licence_like()
    rings = rings_of(geom)
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = geom.bounds
    x = rng.uniform(x0 - 0.005, x1 + 0.005, args.points)
    y = rng.uniform(y0 - 0.005, y1 + 0.005, args.points)
    contains(rings, x[:100], y[:100])  # compile
    shapely.prepare(geom)
    ours = best_of(lambda: contains(rings, x, y))
    geos = best_of(lambda: shapely.contains_xy(geom, x, y))
    same = np.array_equal(contains(rings, x, y), shapely.contains_xy(geom, x, y))
    nv = sum(len(r.coords) for p in geom.geoms for r in [p.exterior, *p.interiors])
    print(f"{args.points} points, multipolygon with {nv} vertices and 2 holes")
    print(f"PitWatch PNPoly (numba, parallel): {args.points / ours:,.0f} points/s")
    print(f"shapely.contains_xy (prepared GEOS): {args.points / geos:,.0f} points/s")
    print(f"ratio PitWatch / shapely: {geos / ours:.2f}x; identical answers: {same}")


if __name__ == "__main__":
    main()
