"""Mount fitting from reference points: synthetic recovery, refusals, the real Aletsch photo."""

from __future__ import annotations

import csv
import math
from dataclasses import replace

import numpy as np
import pytest
from pyproj import Transformer

from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.dem import prepare_dem
from app.geo.errors import GeoError
from app.geo.georef import Site, locate
from app.geo.mount_fit import GROUND_CLEARANCE_M, Problem, RefPoints, fit
from tests.conftest import DEMS, SHARED
from tests.geo.helpers import site_for, synthetic_grid

LON, LAT = 114.9, 27.8
W, H = 1920, 1080
TRUE = Mount(azimuth_offset_deg=37.3, tilt_offset_deg=-1.2, roll_deg=0.4)
INTR = Intrinsics.linear(1400.0, 1400.0, 959.5, 539.5, (-0.05, 0.01, 0, 0, 0))
PTZ = [(0.0, -6.0, 1.0), (40.0, -9.0, 2.0), (-35.0, -4.0, 1.5)]


def _hills(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Rolling hills with a peak under the camera."""
    x0, y0 = x.mean(), y.mean()
    r = np.hypot(x - x0, y - y0)
    return 200 + 120 * np.exp(-((r / 900) ** 2)) + 40 * np.sin(x / 700) * np.cos(y / 900)


@pytest.fixture(scope="module")
def site() -> Site:
    """A camera on a hill over synthetic terrain."""
    grid = synthetic_grid(LON, LAT, 16_000, 20.0, _hills)
    return site_for(grid, LON, LAT, 360.0)


THREE = np.array([[300.0, 700.0], [960.0, 900.0], [1650.0, 650.0]])


def _reference_points(
    site: Site, rng: np.random.Generator, noise_px: float, uv: np.ndarray = THREE
) -> RefPoints:
    """Points (3 per PTZ position by default): true pixels cast to the ground, then noised."""
    cols = {k: [] for k in ("pan", "tilt", "zoom", "u", "v", "lon", "lat", "height")}
    for pan, tilt, zoom in PTZ:
        cam = CameraModel.at_ptz(INTR, TRUE, pan, tilt, zoom, W, H)
        loc = locate(site, cam, uv, with_uncertainty=False)
        assert all(s == "located" for s in loc.status)
        noisy = uv + rng.normal(0, noise_px, uv.shape)
        for i in range(len(uv)):
            for k, val in (("pan", pan), ("tilt", tilt), ("zoom", zoom)):
                cols[k].append(val)
            cols["u"].append(noisy[i, 0])
            cols["v"].append(noisy[i, 1])
            cols["lon"].append(loc.lon[i])
            cols["lat"].append(loc.lat[i])
            cols["height"].append(loc.height[i])
    return RefPoints(**{k: np.array(v, float) for k, v in cols.items()})


def test_offsets_recovered_within_005_deg_from_9_points_with_1px_noise(site: Site) -> None:
    """Azimuth and tilt offsets come back within 0.05° from a start 5° away."""
    rng = np.random.default_rng(7)
    pts = _reference_points(site, rng, 1.0)
    start = Mount(azimuth_offset_deg=32.0, tilt_offset_deg=2.0)
    prob = Problem(site, INTR, start, W, H, ("azimuth_offset", "tilt_offset", "roll"))
    res = fit(prob, pts)
    assert abs(res.mount.azimuth_offset_deg - TRUE.azimuth_offset_deg) < 0.05
    assert abs(res.mount.tilt_offset_deg - TRUE.tilt_offset_deg) < 0.05
    assert abs(res.mount.roll_deg - TRUE.roll_deg) < 0.1
    assert 0.5 < res.rms_px < 1.6  # the noise level, not zero and not a bad fit
    assert res.loo_median_px is not None and res.loo_median_px < 3.0
    assert not any(p["outlier"] for p in res.points)
    by = {p["name"]: p for p in res.parameters}
    assert 0 < by["azimuth_offset_deg"]["std_error"] < 0.05
    assert all(p["ground_error_m"] is not None for p in res.points)


def test_many_points_get_cross_validated_check_errors(site: Site) -> None:
    """45 points (above the leave-one-out limit) are checked by 10 folds: every point gets a
    check error near the noise level, and a gross error is still flagged."""
    uu, vv = np.meshgrid(np.linspace(200, 1700, 5), np.linspace(640, 1000, 3))
    pts = _reference_points(
        site, np.random.default_rng(5), 1.0, np.column_stack([uu.ravel(), vv.ravel()])
    )
    assert len(pts) == 45
    v = pts.v.copy()
    v[20] += 30.0
    prob = Problem(site, INTR, TRUE, W, H, ("azimuth_offset", "tilt_offset", "roll"))
    res = fit(prob, replace(pts, v=v))
    assert all(p["loo_px"] is not None for p in res.points)
    assert res.loo_median_px is not None and res.loo_median_px < 3.0
    assert [p["index"] for p in res.points if p["outlier"]] == [20]


def test_gross_error_is_flagged_as_outlier(site: Site) -> None:
    """One point 40 px off is flagged; the others are not, and the offsets stay close."""
    pts = _reference_points(site, np.random.default_rng(3), 0.5)
    u = pts.u.copy()
    u[4] += 40.0
    pts = replace(pts, u=u)
    prob = Problem(site, INTR, TRUE, W, H, ("azimuth_offset", "tilt_offset", "roll"))
    res = fit(prob, pts)
    flags = [p["outlier"] for p in res.points]
    assert flags[4] and sum(flags) == 1
    assert abs(res.mount.azimuth_offset_deg - TRUE.azimuth_offset_deg) < 0.2


def test_position_height_and_focal_recovered(site: Site) -> None:
    """With exact points, a camera 30 m off, 10 m low and a 10 % wrong focal is recovered."""
    pts = _reference_points(site, np.random.default_rng(1), 0.0)
    shifted = site_for(site.frame.grid, LON + 0.0003, LAT - 0.0002, 350.0)
    prob = Problem(
        shifted,
        INTR.scaled(1.1),
        TRUE,
        W,
        H,
        tuple(
            [
                "azimuth_offset",
                "tilt_offset",
                "roll",
                "camera_position",
                "camera_height",
                "focal_scale",
            ]
        ),
    )
    res = fit(prob, pts, leave_one_out=False)
    assert res.position is not None
    assert abs(res.position["height_m"] - 360.0) < 0.5
    assert (
        abs(res.position["longitude"] - LON) < 2e-6 and abs(res.position["latitude"] - LAT) < 2e-6
    )
    assert abs(res.intr.stops[0].fx - 1400.0) < 0.5
    assert res.rms_px < 0.05


def test_free_height_is_kept_above_the_ground(site: Site) -> None:
    """Points 90 m too low (a datum error) pull a free camera height 25 m under the hill
    it stands on, where every ray would start inside the terrain; the soft floor keeps the
    fitted camera at the DEM + GROUND_CLEARANCE_M, and its rays still find the ground."""
    pts = _reference_points(site, np.random.default_rng(2), 0.0)
    e0, n0 = site.frame.lonlat_to_enu(np.array([LON]), np.array([LAT]))
    ground = float(site.frame.ground_height(e0, n0)[0])
    assert 60 < site.camera_h - ground < 70  # the camera stands ~65 m above the hilltop
    low = replace(pts, height=pts.height - 90.0)
    prob = Problem(
        site, INTR, TRUE, W, H, ("azimuth_offset", "tilt_offset", "roll", "camera_height")
    )
    res = fit(prob, low, leave_one_out=False)
    assert res.position is not None and res.camera_above_ground_m is not None
    assert res.position["height_m"] - ground == pytest.approx(res.camera_above_ground_m, abs=0.01)
    assert GROUND_CLEARANCE_M - 0.5 < res.camera_above_ground_m < GROUND_CLEARANCE_M + 2.0
    assert res.summary()["camera_above_ground_m"] == res.camera_above_ground_m
    assert all(p["ray_status"] != "below_terrain" for p in res.points)
    assert sum(p["ray_status"] == "located" for p in res.points) >= 7
    # the same points 90 m too high: the camera goes up, the floor does not act
    high = fit(prob, replace(pts, height=pts.height + 90.0), leave_one_out=False)
    assert high.position is not None and abs(high.position["height_m"] - 450.0) < 1.0
    assert high.rms_px < 0.1


def test_refuses_too_few_points(site: Site) -> None:
    """2 points cannot fix 7 parameters."""
    pts = _reference_points(site, np.random.default_rng(0), 0.0).subset(np.arange(9) < 2)
    prob = Problem(
        site,
        INTR,
        TRUE,
        W,
        H,
        (
            "azimuth_offset",
            "tilt_offset",
            "roll",
            "camera_position",
            "camera_height",
            "focal_scale",
        ),
    )
    with pytest.raises(GeoError, match="needs at least 4 points") as e:
        fit(prob, pts)
    assert e.value.field == "points"


def test_refuses_points_on_one_line(site: Site) -> None:
    """Ground points on one line cannot fix roll and position."""
    pts = _reference_points(site, np.random.default_rng(0), 0.0)
    t = np.linspace(0, 1, len(pts))
    line = replace(pts, lon=pts.lon[0] + t * 0.01, lat=pts.lat[0] + t * 0.005, height=200 + 10 * t)
    prob = Problem(site, INTR, TRUE, W, H, ("azimuth_offset", "tilt_offset", "roll"))
    with pytest.raises(GeoError, match="one line"):
        fit(prob, line)


def test_refuses_points_behind_the_camera(site: Site) -> None:
    """A point seen at pan 0 but lying behind the camera cannot be fitted."""
    pts = _reference_points(site, np.random.default_rng(0), 0.0)
    e, n = site.frame.lonlat_to_enu(pts.lon, pts.lat)
    lon, lat = site.frame.enu_to_lonlat(-e, -n)  # mirror every point through the camera
    lon, lat = np.where(np.arange(9) < 5, lon, pts.lon), np.where(np.arange(9) < 5, lat, pts.lat)
    prob = Problem(site, INTR, TRUE, W, H, ("azimuth_offset", "tilt_offset"))
    with pytest.raises(GeoError, match="behind the camera"):
        fit(prob, replace(pts, lon=lon, lat=lat))


def test_refuses_parameters_that_trade_off(site: Site) -> None:
    """At one PTZ state the pan axis' lean cannot be told from the offsets and roll."""
    pts = _reference_points(site, np.random.default_rng(0), 0.5).subset(np.arange(9) < 3)
    prob = Problem(site, INTR, TRUE, W, H, ("azimuth_offset", "tilt_offset", "roll", "mount_tilt"))
    with pytest.raises(GeoError, match="cannot tell") as e:
        fit(prob, pts)
    assert "mount_tilt" in e.value.message and e.value.field == "fit"


def test_mount_tilt_recovered_from_many_pan_positions(site: Site) -> None:
    """Points at three pans fix a 1.5° lean of the pan axis."""
    leaning = replace(TRUE, mount_tilt_deg=1.5, mount_tilt_azimuth_deg=120.0)
    cols: dict[str, list[float]] = {
        k: [] for k in ("pan", "tilt", "zoom", "u", "v", "lon", "lat", "height")
    }
    for pan in (-120.0, -40.0, 40.0, 120.0):
        cam = CameraModel.at_ptz(INTR, leaning, pan, -6.0, 1.0, W, H)
        uv = np.array([[300.0, 700.0], [960.0, 900.0], [1650.0, 650.0]])
        loc = locate(site, cam, uv, with_uncertainty=False)
        for i in range(3):
            for k, val in (
                ("pan", pan),
                ("tilt", -6.0),
                ("zoom", 1.0),
                ("u", uv[i, 0]),
                ("v", uv[i, 1]),
                ("lon", loc.lon[i]),
                ("lat", loc.lat[i]),
                ("height", loc.height[i]),
            ):
                cols[k].append(val)
    pts = RefPoints(**{k: np.array(v, float) for k, v in cols.items()})
    prob = Problem(site, INTR, TRUE, W, H, ("azimuth_offset", "tilt_offset", "roll", "mount_tilt"))
    res = fit(prob, pts, leave_one_out=False)
    assert abs(res.mount.mount_tilt_deg - 1.5) < 0.01
    assert abs(res.mount.mount_tilt_azimuth_deg - 120.0) < 0.5
    assert res.rms_px < 0.05


def _aletsch() -> tuple[Problem, RefPoints]:
    """The real photo, its 11 surveyed points and the start pose of pose.kml."""
    grid = prepare_dem((DEMS / "aletsch_aster_25m_epsg21781.tif").read_bytes(), 0).grid
    with (SHARED / "photo-aletsch" / "gcps_lv03.csv").open() as f:
        rows = list(csv.DictReader(f))
    col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    lon, lat = Transformer.from_crs(21781, 4326, always_xy=True).transform(
        col["x_lv03_m"], col["y_lv03_m"]
    )
    w, h = 1024, 763
    site = site_for(grid, 8.0932998841, 46.4314217451, 2929.03, max_range=30_000)
    f = (w / 2) / math.tan(math.radians(31.5386631717))  # pose.kml half field of view
    intr = Intrinsics.linear(f, f, (w - 1) / 2, (h - 1) / 2)
    # pose.kml: heading -63.37°, tilt 78.72° from nadir, rotation -2.4°
    start = Mount(azimuth_offset_deg=-63.37, tilt_offset_deg=78.72 - 90.0, roll_deg=-2.4)
    free = (
        "azimuth_offset",
        "tilt_offset",
        "roll",
        "focal_scale",
        "camera_position",
        "camera_height",
    )
    zero = np.zeros(len(rows))
    pts = RefPoints(
        zero,
        zero,
        zero + 1.0,
        col["u_px"],
        col["v_px"],
        np.asarray(lon),
        np.asarray(lat),
        col["z_m"],
    )
    return Problem(site, intr, start, w, h, free), pts


def test_real_aletsch_photo_orientation_focal_and_position() -> None:
    """7 free parameters on 11 real points: per-axis RMS ≤ 5.5 px (7.7 px per point), the
    check rays of leave-one-out pass their surveyed points at a median ≤ 100 m."""
    prob, pts = _aletsch()
    res = fit(prob, pts)
    assert res.converged
    assert res.rms_per_axis_px <= 5.5
    assert res.rms_px == pytest.approx(res.rms_per_axis_px * math.sqrt(2), rel=0.2)
    assert res.loo_median_miss_m is not None and res.loo_median_miss_m <= 100.0
    by = {p["name"]: p for p in res.parameters}
    assert -66 < by["azimuth_offset_deg"]["value"] < -60
    assert 0.9 < by["focal_scale"]["value"] < 1.3
    # the fitted camera stays within a few hundred metres of the pose.kml start
    e, n = prob.site.frame.lonlat_to_enu(
        np.array([res.position["longitude"]]), np.array([res.position["latitude"]])
    )
    assert math.hypot(e[0], n[0]) < 500
