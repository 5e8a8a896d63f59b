"""Ray-casting speed and exactness on the real Aletsch DEM.

Run: python benchmarks/raycast.py [--rays 200000]

Prints rays/s of PitWatch's caster (numba, exact per-cell quadratic, max-height pyramid),
of a numpy baseline (half-cell steps + bisection) and of a fine reference march (0.05-cell
steps + bisection, compiled), all on the same rays in one run, and how many hits disagree
with the reference (a disagreement is re-checked with a 0.002-cell march, which tells
whether the reference or PitWatch missed the first hit).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.geo.dem import prepare_dem
from app.geo.local import LocalFrame
from app.geo.raycast import LOCATED, Terrain, cast_rays
from app.geo.raymarch import march_numpy, march_reference, surface_gap

DEM = (
    Path(__file__).resolve().parents[2]
    / "shared"
    / "data"
    / "dem"
    / "aletsch_aster_25m_epsg21781.tif"
)


def main() -> None:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--rays", type=int, default=200_000)
    ap.add_argument("--baseline-rays", type=int, default=20_000)
    ap.add_argument("--debug", action="store_true")
    args = ap.parse_args()

    grid = prepare_dem(DEM.read_bytes(), 0).grid
    lon, lat = 8.0937, 46.4285  # Eggishorn ridge, 30 m mast
    x, y = grid.link.from_wgs84(lon, lat)  # the DEM's own datum transformation
    hc = float(grid.sample(np.array([x]), np.array([y]))[0]) + 30.0
    terrain = Terrain.from_grid(grid)
    frame = LocalFrame.build(grid, lat, lon, 20_000)
    cell = terrain.cell_m

    # rays whose first hit lies 1-15 km away
    rng = np.random.default_rng(2026)
    chosen = []
    warm = cast_rays(terrain, frame, hc, np.array([[0.0, 1.0, -0.1]]))
    del warm
    while sum(len(c) for c in chosen) < args.rays:
        az = rng.uniform(0, 2 * np.pi, 400_000)
        el = np.radians(rng.uniform(-12, 0.5, 400_000))
        d = np.column_stack([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])
        r = cast_rays(terrain, frame, hc, d)
        keep = (r.status == LOCATED) & (r.distance > 1000) & (r.distance < 15000)
        chosen.append(d[keep])
    dirs = np.concatenate(chosen)[: args.rays]

    def timed(fn, *a, repeat: int = 1):  # type: ignore[no-untyped-def]
        best, out = np.inf, None
        for _ in range(repeat):
            t0 = time.perf_counter()
            out = fn(*a)
            best = min(best, time.perf_counter() - t0)
        return best, out

    march_reference(terrain, frame, hc, dirs[:10])  # compile outside the timing
    t_fast, res = timed(lambda: cast_rays(terrain, frame, hc, dirs), repeat=3)
    sub = dirs[: args.baseline_rays]
    t_base, (st_b, d_b) = timed(lambda: march_numpy(terrain, frame, hc, sub))
    t_ref, (st_r, d_r) = timed(lambda: march_reference(terrain, frame, hc, dirs))

    n = len(dirs)
    fast_rate, base_rate, ref_rate = n / t_fast, len(sub) / t_base, n / t_ref
    both = (res.status == LOCATED) & (st_r == LOCATED)
    differ = (res.status != st_r) | (both & (np.abs(res.distance - d_r) > 0.1 * cell))
    idx = np.nonzero(differ)[0]
    pit_wrong = earlier_than_ref = fine_agrees = 0
    if len(idx):
        # adjudicate each disagreement: a 0.002-cell march, and whether PitWatch's hit is
        # really on the surface (|terrain - ray| < 1 cm) where it claims the first contact
        st_f, d_f = march_reference(terrain, frame, hc, dirs[idx], step_cells=0.002)
        gap = surface_gap(terrain, frame, hc, dirs[idx], res.distance[idx])
        on_surface = (res.status[idx] == LOCATED) & (np.abs(gap) < 0.01)
        agrees = (st_f == res.status[idx]) & (
            (st_f != LOCATED) | (np.abs(d_f - res.distance[idx]) <= 0.1 * cell)
        )
        pw_first = on_surface & ((st_f != LOCATED) | (res.distance[idx] < d_f))
        earlier_than_ref = int((pw_first & ~agrees).sum())
        fine_agrees = int(agrees.sum())
        pit_wrong = int((~agrees & ~pw_first).sum())
        if pit_wrong and args.debug:
            w = idx[~agrees & ~pw_first]
            print("status", res.status[w], st_r[w], "D", res.distance[w], d_r[w])
    base_both = (res.status[: len(sub)] == LOCATED) & (st_b == LOCATED)
    base_err = np.abs(res.distance[: len(sub)] - d_b)[base_both]
    dist = res.distance[res.status == LOCATED]

    print(f"DEM: Aletsch ASTER 25 m, {grid.shape[1]}x{grid.shape[0]} cells; camera {hc:.0f} m")
    print(
        f"rays: {n} with first hits at {dist.min() / 1000:.1f}-{dist.max() / 1000:.1f} km "
        f"(median {np.median(dist) / 1000:.1f} km)"
    )
    print(f"PitWatch caster  : {fast_rate:12,.0f} rays/s")
    print(
        f"numpy baseline   : {base_rate:12,.0f} rays/s  (half-cell march + bisection, "
        f"{len(sub)} rays; median |dD| vs PitWatch {np.median(base_err):.3f} m)"
    )
    print(f"fine reference   : {ref_rate:12,.0f} rays/s  (0.05-cell march + bisection)")
    print(f"speed-up vs baseline: {fast_rate / base_rate:,.0f}x")
    print(
        f"disagreements with the 0.05-cell reference: {len(idx)}; "
        f"{fine_agrees} agree with PitWatch at 0.002-cell steps, {earlier_than_ref} are "
        "first contacts (ridge crests touched at a cell edge) that "
        f"PitWatch finds on the surface and the march steps over; PitWatch wrong: {pit_wrong}"
    )


if __name__ == "__main__":
    main()
