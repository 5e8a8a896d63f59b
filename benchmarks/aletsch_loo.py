"""Leave-one-out ground accuracy on the real Aletsch photograph, through the HTTP API.

Run: python3 benchmarks/aletsch_loo.py

On a fresh SQLite database (temporary data directory): the Aletsch DEM (EPSG:21781,
nodata 0), a camera at the pose.kml position (height 2929.03 m), a manual calibration
from pose.kml (version 1). Then for each of the 11 surveyed points i: version 1 is
re-activated (every fit starts from the same pose, whatever the order), the 7
parameters (azimuth, tilt, roll, focal scale, east/north position, height) are fitted to
the other 10 points with POST /calibrations/reference-points (save=true: the fit becomes
the active version), and POST /locate casts point i's pixel.

Figures, per point and summarised:
- ground: geodesic (WGS84) horizontal distance from the located lat/lon to the surveyed
  point (LV03 -> WGS84 by a direct pyproj transform); a ray with no ground is a miss. The
  median is given over the located points and over all points with a miss counted as
  infinitely far (the second does not improve when a bad hit turns into a miss);
- ray miss: how far the held-out pixel's ray passes the surveyed 3-D point, unaffected by
  DEM errors: the app's own leave-one-out figure (`loo_miss_m` of one fit to all 11) and
  an independent check (the line camera -> located point, in ECEF);
- LOO px: /project of the surveyed point with the held-out fit, minus its pixel;
- DEM - z: the DEM's bilinear height (rasterio, pixel-is-area as the file declares) at
  the surveyed LV03 x/y minus the surveyed z;
- cam AGL: the fitted camera height minus the DEM under the fitted camera position; below
  zero the camera is inside the terrain: /locate used to answer "located" at the minimum
  range; it now answers "below_terrain", and the fit keeps the camera above the DEM.
Also the fit to all 11 points: its RMS and the app's leave-one-out medians.
"""

from __future__ import annotations

import csv
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rasterio
from fastapi.testclient import TestClient
from pyproj import Geod, Transformer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.db.migrate import upgrade
from app.main import create_app
from tests.conftest import ADMIN, DEMS, SHARED, make_settings, upload_dem

DEM_FILE = "aletsch_aster_25m_epsg21781.tif"
PHOTO = SHARED / "photo-aletsch"
CAMERA = {"latitude": 46.4314217451, "longitude": 8.0932998841, "height_m": 2929.03}
HFOV_DEG = 2 * 31.5386631717  # pose.kml leftFov/rightFov
MOUNT = {
    "azimuth_offset_deg": -63.3746430701,
    "tilt_offset_deg": 78.7204365914 - 90,
    "roll_deg": -2.4,
}  # pose.kml heading, tilt - 90, rotation
SEVEN = ["azimuth_offset", "tilt_offset", "roll", "focal_scale", "camera_position", "camera_height"]
PTZ = {"pan": 0, "tilt": 0, "zoom": 1}
GEOD = Geod(ellps="WGS84")
TO_WGS84 = Transformer.from_crs(21781, 4326, always_xy=True)
TO_ECEF = Transformer.from_crs(4979, 4978, always_xy=True)


def gcps() -> list[dict]:
    """The surveyed points: pixel, LV03 x/y/z, and WGS84 lon/lat."""
    with (PHOTO / "gcps_lv03.csv").open() as f:
        rows = list(csv.DictReader(f))
    out = []
    for i, r in enumerate(rows):
        x, y, z = float(r["x_lv03_m"]), float(r["y_lv03_m"]), float(r["z_m"])
        lon, lat = TO_WGS84.transform(x, y)
        out.append(
            {
                "label": f"P{i}",
                "u": float(r["u_px"]),
                "v": float(r["v_px"]),
                "x": x,
                "y": y,
                "z": z,
                "lon": lon,
                "lat": lat,
            }
        )
    return out


class DemSampler:
    """Bilinear heights of the DEM file read with rasterio (cell centres at col + 0.5,
    row + 0.5: pixel-is-area, as the file declares), independent of the app."""

    def __init__(self) -> None:
        with rasterio.open(DEMS / DEM_FILE) as src:
            self.h = src.read(1).astype(float)
            self.inv = ~src.transform
        self.h[self.h == 0] = np.nan

    def at(self, x: float, y: float) -> float:
        """Height at LV03 (x, y)."""
        col, row = self.inv * (x, y)
        c, r = col - 0.5, row - 0.5
        i, j = math.floor(c), math.floor(r)
        a, b = c - i, r - j
        h = self.h
        return float(
            (1 - b) * ((1 - a) * h[j, i] + a * h[j, i + 1])
            + b * ((1 - a) * h[j + 1, i] + a * h[j + 1, i + 1])
        )


def ray_miss_m(cam: dict, hit: dict, p: dict) -> float:
    """Closest approach of the line camera -> hit to the surveyed point (ECEF; the DEM-datum
    heights are used as ellipsoidal on all three, a common offset that cancels to < 0.1 m)."""
    c, q, s = (
        np.array(TO_ECEF.transform(lon, lat, h))
        for lon, lat, h in (
            (cam["longitude"], cam["latitude"], cam["height_m"]),
            (hit["longitude"], hit["latitude"], hit["height_m"]),
            (p["lon"], p["lat"], p["z"]),
        )
    )
    d = (q - c) / np.linalg.norm(q - c)
    w = s - c
    return float(np.linalg.norm(w - (w @ d) * d))


def ref_points(points: list[dict]) -> list[dict]:
    """Reference points of the API at pan = tilt = 0, zoom 1, with the surveyed height."""
    return [
        {
            **PTZ,
            "u": p["u"],
            "v": p["v"],
            "latitude": p["lat"],
            "longitude": p["lon"],
            "height": p["z"],
            "label": p["label"],
        }
        for p in points
    ]


def setup(c: TestClient) -> tuple[int, str]:
    """DEM, camera and the pose.kml calibration (version 1)."""
    dem = upload_dem(c, DEM_FILE, nodata=0)
    body = {
        "name": "aletsch",
        "image_width": 1024,
        "image_height": 763,
        "dem_id": dem["id"],
        **CAMERA,
    }
    r = c.post("/api/v1/cameras", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    base = f"/api/v1/cameras/{cid}/calibrations"
    manual = {
        "intrinsics": {"model": "fov_table", "entries": [{"zoom": 1, "hfov_deg": HFOV_DEG}]},
        "mount": MOUNT,
    }
    r = c.post(base, headers=ADMIN, json=manual)
    assert r.status_code == 201 and r.json()["version"] == 1, r.text
    return cid, base


def fit(c: TestClient, base: str, pts: list[dict]) -> dict:
    """Re-activate version 1, fit the 7 parameters to `pts`, store and activate the result."""
    r = c.post(f"{base}/1/activate", headers=ADMIN)
    assert r.status_code == 200, r.text
    r = c.post(
        f"{base}/reference-points", headers=ADMIN, json={"points": pts, "fit": SEVEN, "save": True}
    )
    assert r.status_code == 201, r.text
    return r.json()


def run(points: list[dict]) -> tuple[list[dict], dict]:
    """The leave-one-out folds through the API, and one fit to all points."""
    refs = ref_points(points)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        url = f"sqlite:///{tmp / 'pitwatch.db'}"
        upgrade(url)
        with TestClient(create_app(make_settings(url, tmp, run_worker=False))) as c:
            cid, base = setup(c)
            for i, p in enumerate(points):
                out = fit(c, base, refs[:i] + refs[i + 1 :])
                cal = out["calibration"]
                assert cal["is_active"], cal
                loc = c.post(
                    f"/api/v1/cameras/{cid}/locate",
                    headers=ADMIN,
                    json={"ptz": PTZ, "points": [[p["u"], p["v"]]]},
                ).json()["results"][0]
                proj = c.post(
                    f"/api/v1/cameras/{cid}/project",
                    headers=ADMIN,
                    json={"ptz": PTZ, "points": [[p["lon"], p["lat"], p["z"]]]},
                ).json()["results"][0]
                rows.append(
                    {
                        "p": p,
                        "loc": loc,
                        "fit": out["fit"],
                        "cam": cal["position"],
                        "loo_px": math.hypot(proj["u"] - p["u"], proj["v"] - p["v"]),
                    }
                )
            r = c.post(f"{base}/1/activate", headers=ADMIN)
            assert r.status_code == 200, r.text
            r = c.post(
                f"{base}/reference-points",
                headers=ADMIN,
                json={"points": refs, "fit": SEVEN, "save": False},
            )
            assert r.status_code == 201, r.text
    return rows, r.json()["fit"]


def num(v: float | None, w: int, d: int = 1) -> str:
    """A right-aligned number, '-' for none."""
    return f"{v:{w}.{d}f}" if v is not None else f"{'-':>{w}}"


def figures(rows: list[dict], all11: dict, dem: DemSampler | None = None) -> dict:
    """Per-point lines and the summary figures of the folds (see the module docstring)."""
    dem = dem or DemSampler()
    to_lv03 = Transformer.from_crs(4326, 21781, always_xy=True)
    lines, ground, agls, chk, statuses = [], [], [], [], []
    for r, pt in zip(rows, all11["points"], strict=True):
        p, loc, cam = r["p"], r["loc"], r["cam"]
        agl = cam["height_m"] - dem.at(*to_lv03.transform(cam["longitude"], cam["latitude"]))
        g = c = None
        if loc["status"] == "located":
            g = GEOD.inv(p["lon"], p["lat"], loc["longitude"], loc["latitude"])[2]
            if loc["range_m"] > 100:
                c = ray_miss_m(cam, loc, p)
                chk.append(c)
        ground.append(g)
        agls.append(agl)
        statuses.append(loc["status"])
        note = "  camera below the DEM" if agl < 0 else ""
        lines.append(
            f"{p['label']:>3} {p['u']:6.1f} {p['v']:6.1f} {loc['status']:>13} "
            f"{num(loc['range_m'], 7, 0)} {num(loc['incidence_deg'], 7)} {num(g, 8)} "
            f"{num(pt['loo_miss_m'], 9)} {num(c, 8)} {r['loo_px']:6.1f} "
            f"{dem.at(p['x'], p['y']) - p['z']:7.1f} {agl:9.1f}{note}"
        )
    located = [g for g in ground if g is not None]
    rel = [
        g / GEOD.inv(r["cam"]["longitude"], r["cam"]["latitude"], r["p"]["lon"], r["p"]["lat"])[2]
        for g, r in zip(ground, rows, strict=True)
        if g is not None
    ]
    ray = [pt["loo_miss_m"] for pt in all11["points"] if pt["loo_miss_m"] is not None]
    return {
        "lines": lines,
        "status": statuses,
        "ground_m": ground,
        "camera_agl_m": agls,
        "median_located_m": statistics.median(located) if located else math.inf,
        "median_relative": statistics.median(rel) if rel else math.inf,
        "max_located_m": max(located) if located else math.inf,
        "n_located": len(located),
        "misses": len(ground) - len(located),
        # a miss counts as infinitely far: turning a bad hit into a miss does not help
        "median_all_m": statistics.median(math.inf if g is None else g for g in ground),
        "located_below_dem": sum(
            a < 0 and s == "located" for a, s in zip(agls, statuses, strict=True)
        ),
        "ray_miss_median_m": statistics.median(ray),
        "ray_miss_max_m": max(ray),
        "ray_check_median_m": statistics.median(chk) if chk else math.nan,
        "n_check": len(chk),
        "loo_px_median": statistics.median(r["loo_px"] for r in rows),
        "converged": sum(r["fit"]["converged"] for r in rows),
    }


def main() -> None:
    """Run the leave-one-out and print the figures."""
    t0 = time.perf_counter()
    points = gcps()
    rows, all11 = run(points)
    f = figures(rows, all11)
    elapsed = time.perf_counter() - t0
    n = len(rows)

    print("Aletsch photo, 11 GCPs, 7 free parameters, leave-one-out through the HTTP API")
    print(
        f"{'pt':>3} {'u':>6} {'v':>6} {'status':>13} {'range_m':>7} {'inc_deg':>7} "
        f"{'ground_m':>8} {'raymiss_m':>9} {'raychk_m':>8} {'loo_px':>6} {'dem-z_m':>7} "
        f"{'cam_agl_m':>9}"
    )
    print("\n".join(f["lines"]))
    print()
    print(
        f"ground distance (located vs surveyed, geodesic): median {f['median_located_m']:.1f}"
        f" m over the {f['n_located']} located ({100 * f['median_relative']:.2f} % of the "
        f"distance to the point), max {f['max_located_m']:.1f} m; misses (not located): "
        f"{f['misses']} of {n}; median of all {n} with a miss as infinitely far: "
        f"{f['median_all_m']:.1f} m"
    )
    print(
        f"located although the fitted camera is below the DEM (hit at the camera): "
        f"{f['located_below_dem']}; below_terrain answers: {f['status'].count('below_terrain')}"
    )
    print(
        f"ray-miss distance (held-out ray's closest approach to the surveyed point): median "
        f"{f['ray_miss_median_m']:.1f} m, max {f['ray_miss_max_m']:.1f} m (app, "
        f"loo_median_miss_m {all11['loo_median_miss_m']:.1f} m); independent check on "
        f"{f['n_check']} rays: median {f['ray_check_median_m']:.1f} m"
    )
    print(
        f"leave-one-out pixel error (/project): median {f['loo_px_median']:.2f} px; folds "
        f"converged: {f['converged']} of {n}; fitted camera above the DEM: min "
        f"{min(f['camera_agl_m']):.1f} m"
    )
    print(
        f"fit to all 11 points: rms {all11['rms_px']:.2f} px (sqrt mean du²+dv²), "
        f"{all11['rms_per_axis_px']:.2f} px per axis, converged {all11['converged']}; "
        f"app's loo_median_ground_m {all11['loo_median_ground_m']:.1f} m; camera "
        f"{all11['camera_above_ground_m']:.1f} m above the DEM (app)"
    )
    met = f["median_located_m"] <= 100 and not f["misses"]
    print(f"goal (median ground <= 100 m, no miss): {'met' if met else 'NOT met'}")
    print(f"one run: {elapsed:.1f} s")


if __name__ == "__main__":
    main()
