"""Camera model: axes per DESIGN.md §4, roll and mount tilt, distortion round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.geo.camera import CameraModel, Intrinsics, LinearZoom, Mount, ZoomStop, ZoomTable, rotation
from app.geo.errors import GeoError


def test_level_axes_match_design() -> None:
    r = rotation(Mount(azimuth_offset_deg=30.0), pan=20.0, tilt=-10.0)
    th, ph = math.radians(50.0), math.radians(-10.0)
    z = [math.sin(th) * math.cos(ph), math.cos(th) * math.cos(ph), math.sin(ph)]
    x = [math.cos(th), -math.sin(th), 0.0]
    assert np.allclose(r[2], z) and np.allclose(r[0], x)
    assert np.allclose(r[1], np.cross(z, x))
    assert r[1][2] < 0  # image "down" points down in the world when level
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)


def test_pan_sign_and_roll() -> None:
    a = rotation(Mount(pan_sign=-1), pan=-40.0, tilt=0.0)
    b = rotation(Mount(), pan=40.0, tilt=0.0)
    assert np.allclose(a, b)
    rolled = rotation(Mount(roll_deg=90.0), pan=0.0, tilt=0.0)
    plain = rotation(Mount(), pan=0.0, tilt=0.0)
    assert np.allclose(rolled[0], plain[1]) and np.allclose(rolled[2], plain[2])


def test_mount_tilt_leans_the_pan_axis() -> None:
    # pan axis leans 3 degrees towards the east: looking east at tilt 0 points 3 degrees down
    m = Mount(mount_tilt_deg=3.0, mount_tilt_azimuth_deg=90.0)
    z_east = rotation(m, pan=90.0, tilt=0.0)[2]
    assert math.degrees(math.asin(z_east[2])) == pytest.approx(-3.0, abs=1e-9)
    z_west = rotation(m, pan=270.0, tilt=0.0)[2]
    assert math.degrees(math.asin(z_west[2])) == pytest.approx(3.0, abs=1e-9)
    z_north = rotation(m, pan=0.0, tilt=0.0)[2]
    assert abs(z_north[2]) < 1e-12


def test_zoom_table_interpolates_focal_length_in_log_space() -> None:
    t = ZoomTable((ZoomStop(1, 1000, 1000, 960, 540), ZoomStop(4, 4000, 4000, 964, 540)))
    k, _ = t.at(2.0)
    assert k[0, 0] == pytest.approx(2000.0)  # f ∝ zoom is exact in log-log space
    assert k[0, 2] == pytest.approx(961.3333333)
    with pytest.raises(GeoError):
        t.at(5.0)
    lin = Intrinsics.linear(1800, 1800, 959.5, 539.5)
    assert lin.at(3.0)[0][0, 0] == pytest.approx(5400.0)


@pytest.mark.parametrize("zoom", [1.0, 2.5, 9.0])
def test_pixel_ray_pixel_round_trip_with_distortion(zoom: float) -> None:
    intr = ZoomTable(
        (
            ZoomStop(1, 1500, 1495, 959.5, 539.5, (-0.32, 0.12, 0.0008, -0.0005, -0.02)),
            ZoomStop(10, 15000, 14950, 961.0, 541.0, (-0.05, 0.01, 0.0, 0.0, 0.0)),
        ),
    )
    m = Mount(azimuth_offset_deg=12.0, roll_deg=1.2, mount_tilt_deg=1.5, mount_tilt_azimuth_deg=200)
    cam = CameraModel.at_ptz(intr, m, 123.0, -21.0, zoom, 1920, 1080)
    uv = np.stack(
        np.meshgrid(np.linspace(-0.5, 1919.5, 41), np.linspace(-0.5, 1079.5, 23)), -1
    ).reshape(-1, 2)
    rays = cam.pixels_to_rays(uv)
    back, depth = cam.project_enu(rays * 1234.5)
    assert (depth > 0).all()
    assert np.abs(back - uv).max() < 0.01


def test_intrinsics_models_keep_their_invariants() -> None:
    """Zooms increase, at most 5 distortion coefficients (fewer are padded with zeros); both
    models scale their focal lengths and describe themselves as stops."""
    stop = ZoomStop(1, 1000, 1000, 960, 540, (-0.1, 0.01))
    assert stop.dist == (-0.1, 0.01, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        ZoomTable((ZoomStop(2, 100, 100, 1, 1), ZoomStop(1, 100, 100, 1, 1)))
    with pytest.raises(ValueError, match="at least one"):
        ZoomTable(())
    with pytest.raises(ValueError, match="at most 5"):
        Intrinsics.linear(1800, 1800, 959.5, 539.5, (0, 0, 0, 0, 0, 0))
    lin = Intrinsics.linear(1800, 1790, 959.5, 539.5, (0.1,))
    assert isinstance(lin, LinearZoom) and lin.model == "linear_zoom"
    assert lin.stops == (ZoomStop(1.0, 1800, 1790, 959.5, 539.5, (0.1, 0, 0, 0, 0)),)
    assert lin.scaled(2.0).at(3.0)[0][1, 1] == pytest.approx(3 * 2 * 1790)
    table = ZoomTable((stop, ZoomStop(4, 4000, 4000, 964, 540)))
    assert table.scaled(0.5).at(4.0)[0][0, 0] == pytest.approx(2000.0)
    assert table.zoom_range() == (1, 4) and lin.zoom_range() == (1e-3, 1e4)
