"""Odd input is a 4xx naming the field, never a 500: times near year 1 or 9999, a CRS of
the Moon, subnormal and non-finite floats, numbers past the API's bounds in an import."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from pyproj import CRS
from rasterio.transform import from_origin

from app.geo.camera import Mount
from app.geo.errors import GeoError
from app.geo.mount_fit import Problem, fit
from tests.conftest import ADMIN
from tests.geo.helpers import site_for, synthetic_grid
from tests.geo.test_mount_fit import INTR, LAT, LON, H, W, _hills, _reference_points
from tests.ingest_helpers import jpeg
from tests.test_calibration_api import POSE_F, _aletsch_points
from tests.test_calibration_api import _camera as _aletsch_camera

# each overflows datetime arithmetic once shifted to UTC, or is outside any plausible capture
ODD_TIMES = [
    "0001-01-01T00:00:00Z",
    "0001-01-01T00:00:00+14:00",
    "9999-12-31T23:59:59-14:00",
    "9999-12-31T23:59:59.999999Z",
    "1969-12-31T23:59:59Z",
]
MOON = "IAU_2015:30100"
SUBNORMAL_ETC = [5e-324, 2.2e-308, 1e-300, 1e-3]


def _one_error(r, loc: list) -> str:  # type: ignore[no-untyped-def]
    """The message of a 422 whose first error is at `loc`."""
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["loc"] == loc, r.text
    return d["msg"]


@pytest.fixture
def camera_id(client: TestClient) -> int:
    """A camera over the real Aletsch DEM (uncalibrated: its detections are unlocated)."""
    return _aletsch_camera(
        client, 1024, 763, 46.4314217451, 8.0932998841, mast_height_m=None, height_m=2929.03
    )


@pytest.mark.parametrize("when", ODD_TIMES)
def test_capture_times_out_of_range(client: TestClient, camera_id: int, when: str) -> None:
    batch = {
        "camera_id": camera_id,
        "captured_at": when,
        "ptz": {"pan": 0, "tilt": 0, "zoom": 1},
        "objects": [{"class": "excavator", "bbox": [1, 1, 20, 20]}],
    }
    r = client.post("/api/v1/detections", headers=ADMIN, json=batch)
    assert "1970-01-01 and 2200-01-01" in _one_error(r, ["body", "captured_at"])
    r = client.post(
        f"/api/v1/cameras/{camera_id}/frames",
        headers=ADMIN,
        data={"captured_at": when, "pan": "0", "tilt": "0", "zoom": "1"},
        files={"file": ("f.jpg", jpeg(1024, 763), "image/jpeg")},
    )
    assert "1970-01-01 and 2200-01-01" in _one_error(r, ["body", "captured_at"])
    assert client.get("/api/v1/detections", headers=ADMIN).json()["items"] == []


@pytest.mark.parametrize("when", [t for t in ODD_TIMES if not t.startswith("1969")])
def test_since_and_until_out_of_range(client: TestClient, when: str) -> None:
    """Filter bounds near year 1 or 9999 are a 422; a far-future `since` is a valid filter."""
    for path, names in (
        ("/api/v1/alarms", ("since", "until")),
        ("/api/v1/alarms/export.csv", ("since", "until")),
        ("/api/v1/alarms/export.geojson", ("since", "until")),
        ("/api/v1/detections", ("since",)),
    ):
        for name in names:
            r = client.get(path, headers=ADMIN, params={name: when})
            assert "1900-01-01 and 9000-01-01" in _one_error(r, ["query", name]), path
    for fine in ("1970-01-01T00:00:00Z", "2999-01-01T00:00:00Z"):
        ok = client.get("/api/v1/alarms", headers=ADMIN, params={"since": fine})
        assert ok.status_code == 200 and ok.json()["items"] == []


def test_a_naive_frame_time_is_refused(client: TestClient, camera_id: int) -> None:
    r = client.post(
        f"/api/v1/cameras/{camera_id}/frames",
        headers=ADMIN,
        data={"captured_at": "2024-01-01T00:00:00", "pan": "0", "tilt": "0", "zoom": "1"},
        files={"file": ("f.jpg", jpeg(1024, 763), "image/jpeg")},
    )
    assert "zone" in _one_error(r, ["body", "captured_at"])


def _square(lon: float = 8.09, lat: float = 46.43) -> dict:
    """A small GeoJSON square."""
    ring = [[lon, lat], [lon + 0.01, lat], [lon + 0.01, lat + 0.01], [lon, lat + 0.01]]
    return {"type": "Polygon", "coordinates": [[*ring, ring[0]]]}


def _moon_dem(path: Path) -> Path:
    """A small flat GeoTIFF georeferenced on the Moon."""
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=40,
        height=40,
        count=1,
        dtype="float32",
        crs=rasterio.crs.CRS.from_wkt(CRS.from_user_input(MOON).to_wkt()),
        transform=from_origin(10.0, 20.0, 0.001, 0.001),
    ) as ds:
        ds.write(np.full((1, 40, 40), 100.0, np.float32))
    return path


def test_a_moon_crs_is_refused_everywhere(client: TestClient, tmp_path: Path) -> None:
    mine = {"name": "m", "licence_no": "L", "licensed_area": _square()}
    cases = [
        ("/api/v1/mines", mine),
        # a site transformation does not bring it to the Earth
        ("/api/v1/mines", {**mine, "towgs84": [1.0, 2.0, 3.0]}),
        ("/api/v1/restricted-zones", {"name": "z", "area": _square()}),
        ("/api/v1/datums/check", {"points": [[10.0, 20.0]]}),
    ]
    for path, body in cases:
        r = client.post(path, headers=ADMIN, json={**body, "crs": MOON})
        msg = _one_error(r, ["body", "crs"])
        assert "Moon" in msg and "WGS 84" in msg, msg
    with _moon_dem(tmp_path / "moon.tif").open("rb") as f:
        r = client.post(
            "/api/v1/dems", headers=ADMIN, data={"name": "moon"}, files={"file": ("m.tif", f)}
        )
    assert "Moon" in _one_error(r, ["body", "file"])
    csv = "mine,ring,point,x,y\nM,0,0,1,1\nM,0,1,2,1\nM,0,2,2,2\n"
    r = client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        data={"crs": MOON},
        files={"file": ("m.csv", io.BytesIO(csv.encode()), "text/csv")},
    )
    assert "Moon" in _one_error(r, ["body", "crs"])


def test_reference_fit_odd_floats_and_moon_crs(client: TestClient, camera_id: int) -> None:
    url = f"/api/v1/cameras/{camera_id}/calibrations/reference-points"
    pts = _aletsch_points()
    intr = {"model": "linear_zoom", "fx1": POSE_F, "fy1": POSE_F, "cx": 511.5, "cy": 381}
    base = {"points": pts, "intrinsics": intr, "save": False}
    for value in SUBNORMAL_ETC:
        r = client.post(url, headers=ADMIN, json={**base, "f_scale_px": value})
        _one_error(r, ["body", "f_scale_px"])
    ok = client.post(url, headers=ADMIN, json={**base, "f_scale_px": 0.01})
    assert ok.status_code == 201 and ok.json()["fit"]["f_scale_px"] == 0.01, ok.text
    tiny_zoom = [{**pts[0], "zoom": 5e-324}, *pts[1:]]
    r = client.post(url, headers=ADMIN, json={**base, "points": tiny_zoom})
    _one_error(r, ["body", "points", 0, "zoom"])
    xy = [
        {**{k: v for k, v in p.items() if k not in ("latitude", "longitude")}, "x": 1.0, "y": 1.0}
        for p in pts
    ]
    r = client.post(url, headers=ADMIN, json={**base, "points": xy, "crs": MOON})
    assert "Moon" in _one_error(r, ["body", "crs"])


def test_subnormal_and_non_finite_neighbours(client: TestClient, camera_id: int) -> None:
    """Zoom and pixel sigma given as a subnormal float, or as nan / inf in a query."""
    intr = {"model": "linear_zoom", "fx1": POSE_F, "fy1": POSE_F, "cx": 511.5, "cy": 381}
    cal = f"/api/v1/cameras/{camera_id}/calibrations"
    r = client.post(cal, headers=ADMIN, json={"intrinsics": intr, "pixel_sigma_px": 5e-324})
    _one_error(r, ["body", "pixel_sigma_px"])
    table = {"model": "fov_table", "entries": [{"zoom": 5e-324, "hfov_deg": 60}]}
    r = client.post(cal, headers=ADMIN, json={"intrinsics": table})
    _one_error(r, ["body", "intrinsics", "fov_table", "entries", 0, "zoom"])
    assert client.post(cal, headers=ADMIN, json={"intrinsics": intr}).status_code == 201
    ptz = {"pan": 0, "tilt": 0, "zoom": 5e-324}
    r = client.post(
        f"/api/v1/cameras/{camera_id}/locate", headers=ADMIN, json={"ptz": ptz, "points": [[1, 1]]}
    )
    _one_error(r, ["body", "ptz", "zoom"])
    for value in ("nan", "inf", "-inf", "5e-324", "1e309"):
        r = client.get(
            f"/api/v1/cameras/{camera_id}/footprint",
            headers=ADMIN,
            params={"pan": 0, "tilt": 0, "zoom": value},
        )
        _one_error(r, ["query", "zoom"])


def test_import_numbers_past_the_api_bounds(client: TestClient) -> None:
    """An import may not store a cross-border radius the API itself would refuse."""
    for col, value in (("cross_border_radius_m", "1e308"), ("warning_band_m", "10001")):
        csv = (
            f"mine,ring,point,x,y,{col}\nM,0,0,8.09,46.43,{value}\n"
            f"M,0,1,8.1,46.43,{value}\nM,0,2,8.1,46.44,{value}\n"
        )
        r = client.post(
            "/api/v1/mines/import",
            headers=ADMIN,
            files={"file": ("m.csv", io.BytesIO(csv.encode()), "text/csv")},
        )
        assert "<=" in _one_error(r, ["body", "file", "row 2", col])


def test_mount_fit_refuses_an_unusable_loss_scale() -> None:
    """The fit itself (not only the API) refuses a scale its robust loss would overflow on."""
    site = site_for(synthetic_grid(LON, LAT, 16_000, 20.0, _hills), LON, LAT, 360.0)
    pts = _reference_points(site, np.random.default_rng(1), 0.5)
    prob = Problem(site, INTR, Mount(azimuth_offset_deg=36.0), W, H, ("azimuth_offset",))
    for value in (5e-324, 1e-300, math.nan, math.inf, 2000.0):
        with pytest.raises(GeoError) as err:
            fit(prob, pts, f_scale_px=value)
        assert err.value.field == "f_scale_px"
    assert fit(prob, pts, f_scale_px=0.01, leave_one_out=False).f_scale_px == 0.01
