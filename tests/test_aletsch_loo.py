"""Leave-one-out ground accuracy on the real Aletsch photo, through the HTTP API.

Runs benchmarks/aletsch_loo.py's folds (11 GCPs; 7 parameters fitted to 10, the 11th
located with /locate) and holds the figures measured there, with a small margin:

- median ground distance over the located points 81.7 m, over all 11 with a miss counted
  as infinitely far 93.3 m, 2 misses (P0 and P8: sky); the held-out rays pass the surveyed
  points by a median 49.1 m. A return of the datum bug (a 160 m frame offset) or of the
  buried camera (located at the 2 m minimum range, thousands of metres off) fails these;
- no fold is "located" with the fitted camera below the DEM, and the soft floor of the
  fit keeps every fitted camera above it.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _bench():  # type: ignore[no-untyped-def]
    """The benchmark module (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location("aletsch_loo", ROOT / "benchmarks/aletsch_loo.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_aletsch_leave_one_out_through_the_api() -> None:
    bench = _bench()
    if not (bench.PHOTO / "gcps_lv03.csv").is_file():
        pytest.skip("the Aletsch photo data is not available")
    rows, all11 = bench.run(bench.gcps())
    f = bench.figures(rows, all11)
    assert len(rows) == 11 and f["converged"] == 11
    # never a silent hit from a camera inside the terrain
    assert f["located_below_dem"] == 0
    assert min(f["camera_agl_m"]) >= 0.0, f["camera_agl_m"]
    assert all(
        s in ("located", "sky", "out_of_dem", "no_data", "below_terrain") for s in f["status"]
    )
    # measured: 81.7 m over 9 located, 93.3 m over all 11 (misses infinite), 2 misses
    assert f["misses"] <= 2, f["status"]
    assert f["median_located_m"] <= 90.0, f["lines"]
    assert math.isfinite(f["median_all_m"]) and f["median_all_m"] <= 100.0, f["lines"]
    assert f["max_located_m"] <= 200.0, f["lines"]  # a buried-camera hit was 2.5-6.6 km off
    # measured 49.1 m (independent of the DEM); the fit to all 11: 7.73 px
    assert f["ray_miss_median_m"] <= 55.0
    assert all11["rms_px"] <= 8.5 and all11["converged"]
    assert all11["camera_above_ground_m"] is not None and all11["camera_above_ground_m"] > 0
