"""The reference-free signal: the image's sky/terrain edge against the DEM's skyline
(app/geo/skyline_match.py).

Truth comes from outside the code under test: a skyline drawn with known sub-pixel rows
(area-sampled), the renderer's own true camera for the demo frames, and a level-camera
turn of the real photo built here with cv2.Rodrigues. Measured (demo scale-2 frames, the
injected 0.3° / −0.2°): Tower B presets 1 and 3 azimuth error 0.008° / 0.007°, tilt
0.0003° / 0.0016°; over random errors on the three presets the azimuth error reached
0.04° / 0.09° / 0.04° (gentle hills: the renderer point-samples the skyline at half
resolution, ±1 px per column), the tilt ≤ 0.006°. Real photo: ≤ 0.02° on both.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.demo.render import World, background, view, world_for
from app.demo.scenario import CAMERAS
from app.geo.overlay import skyline
from app.geo.skyline_match import match_skyline, sky_edge

ROOT = Path(__file__).resolve().parents[2]
PHOTO = ROOT.parent / "shared" / "data" / "photo-aletsch" / "07861v.jpg"
SKY, GROUND = np.array([230.0, 200.0, 170.0]), np.array([60.0, 110.0, 90.0])  # BGR


@pytest.fixture(scope="module")
def world() -> World:
    """The demo world (a few seconds)."""
    return world_for()


def drawn(rows: np.ndarray, h: int, noise: float = 2.0) -> np.ndarray:
    """Sky above `rows` (one per column), terrain below, each pixel the area-weighted mix
    (8 sub-rows), plus noise."""
    sub = (np.arange(h * 8) + 0.5) / 8 - 0.5  # sub-row centres in pixel coordinates
    cover = (sub[:, None] < rows[None, :]).reshape(h, 8, len(rows)).mean(axis=1)
    img = cover[..., None] * SKY + (1 - cover[..., None]) * GROUND
    img += np.random.default_rng(0).normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_sky_edge_finds_a_drawn_skyline_to_a_tenth_of_a_pixel() -> None:
    """A wavy skyline at known sub-pixel rows: found in every column, RMS < 0.1 px; no sky
    (terrain up to the top, or a black frame): all NaN."""
    u = np.arange(640)
    rows = 200 + 30 * np.sin(u / 50) + 0.1 * u
    e = sky_edge(drawn(rows, 480))
    assert np.isfinite(e).mean() > 0.98
    d = e - rows
    assert np.sqrt(np.nanmean(d**2)) < 0.1 and np.nanmax(np.abs(d)) < 0.7
    assert np.isnan(sky_edge(drawn(np.full(640, -5.0), 480))).all()
    assert np.isnan(sky_edge(np.zeros((480, 640, 3), np.uint8))).all()


def test_flat_or_straight_skylines_are_ambiguous() -> None:
    """A level or straight sloping skyline fixes no horizontal shift: None, not a guess."""
    k = np.array([[800.0, 0, 319.5], [0, 800.0, 239.5], [0, 0, 1]])
    u = np.arange(640.0)
    for rows in (np.full(640, 200.3), 150 + 0.2 * u):
        e = sky_edge(drawn(rows, 480))
        assert np.isfinite(e).mean() > 0.98
        pred = np.column_stack([u[::4], rows[::4] - 3.0])
        assert match_skyline(e, pred, k) is None
    # and too few columns with an edge
    e = sky_edge(drawn(200 + 30 * np.sin(u / 50), 480))
    e[: int(0.75 * len(e))] = np.nan
    pred = np.column_stack([u[::4], 200 + 30 * np.sin(u[::4] / 50)])
    assert match_skyline(e, pred, k) is None


@pytest.mark.parametrize("preset", [0, 2])
def test_demo_skyline_gives_the_injected_azimuth_and_tilt(world: World, preset: int) -> None:
    """A demo frame drawn with the true mount 0.3° / −0.2° (azimuth / tilt) off the believed
    one: the DEM skyline of the believed pose, matched to the frame's edge, gives the error
    back within 0.05° azimuth, 0.01° tilt."""
    spec = CAMERAS[1]
    p = spec.presets[preset]
    believed = view(world, spec, p)
    true = view(world, spec, p, pose_error=(0.3, -0.2, 0.0))
    edge = sky_edge(background(world, true))
    assert np.isfinite(edge).mean() > 0.9
    # the edge is where the true camera's skyline is (half-resolution frames: ±1 px)
    sky_true = np.array(skyline(true.site, true.model, columns=128, steps=14))
    d = np.interp(sky_true[:, 0], np.arange(len(edge)), edge) - sky_true[:, 1]
    assert abs(np.nanmean(d)) < 0.2 and np.nanmax(np.abs(d)) < 1.6
    pred = np.array(skyline(believed.site, believed.model, columns=spec.width // 4, steps=14))
    m = match_skyline(edge, pred, believed.model.k, r_world=believed.model.r)
    assert m is not None
    assert abs(m.azimuth_deg - 0.3) < 0.05, m
    assert abs(m.tilt_deg + 0.2) < 0.01, m
    assert m.columns > 0.8 * len(pred) and m.rms_px < 1.0
    # a camera with no sky in view (Tower A) gives no edge and no match
    a = view(world, CAMERAS[0], CAMERAS[0].presets[0])
    assert np.isfinite(sky_edge(background(world, a))).mean() < 0.05


@pytest.mark.parametrize(("az", "tilt"), [(0.4, -0.25), (-1.0, 0.5), (0.05, -0.05)])
def test_real_photo_skyline_turn_recovered(az: float, tilt: float) -> None:
    """The real photo's Alpine skyline (inside its white margin), the photo turned by a
    known azimuth and tilt (a level camera: about the image's vertical, then its horizontal
    axis), JPEG q 80 plus noise: the edge of the original as the prediction gives the turn
    back within 0.03°."""
    if not PHOTO.is_file():
        pytest.skip("the Aletsch photo is not available")
    img = cv2.imread(str(PHOTO))
    h, w = img.shape[:2]
    f = (w / 2) / math.tan(math.radians(31.5386631717))
    k = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    top = left = 60  # inside the print's margin, and the warp's borders
    kc = k.copy()
    kc[0, 2] -= left
    kc[1, 2] -= top
    e0 = sky_edge(img[top:, left:-left])
    ok = np.isfinite(e0)
    assert ok.mean() > 0.9
    pred = np.column_stack([np.flatnonzero(ok), e0[ok]])[::3]
    a, t = math.radians(az), math.radians(tilt)
    # turned right by a, up by t: bearings rotate by −a about y, then −t about x
    q = cv2.Rodrigues(np.array([-t, 0.0, 0.0]))[0] @ cv2.Rodrigues(np.array([0.0, -a, 0.0]))[0]
    turned = cv2.warpPerspective(img, k @ q @ np.linalg.inv(k), (w, h), flags=cv2.INTER_LINEAR)
    ok, buf = cv2.imencode(".jpg", turned[top:, left:-left], [cv2.IMWRITE_JPEG_QUALITY, 80])
    turned = cv2.imdecode(buf, cv2.IMREAD_COLOR).astype(np.float64)
    turned += np.random.default_rng(1).normal(0, 3.0, turned.shape)
    m = match_skyline(sky_edge(np.clip(turned, 0, 255).astype(np.uint8)), pred, kc)
    assert m is not None
    assert abs(m.azimuth_deg - az) < 0.03 and abs(m.tilt_deg - tilt) < 0.03, m
