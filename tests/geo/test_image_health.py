"""Camera health from the picture, on real frames: the demo renderer's four preset views
and the real Aletsch photo, healthy and with faults drawn by app.demo.faults.

Figures these tests hold (normal -> faulted; thresholds in app.geo.image_health):
- relative contrast (RMS, against the reference): healthy (JPEG 60, dusk x0.7, noise,
  machines, another sun) 0.99-3.1; fog 0.5 0.33-0.40; fog 0.8 0.11-0.14 (limit 0.45);
- relative sharpness (at equal brightness): healthy 0.80-2.1 against a clean or a noisy
  reference; Gaussian blur sigma 2 px 0.30-0.51; sigma 4 0.03-0.19, with noise of 3 grey
  levels 0.03-0.32 (limit 0.5);
- scene change: healthy 0.00-0.05, another sun (morning vs evening) up to 0.34 on tower A
  (a view of shaded slopes only); knocked (60, 30 px, 3 deg) 0.45-0.79, another preset
  0.87-1.0, covered 0.79-1.0 (limit 0.5); a whole-picture shift over 2 % of the width with
  a match gain of 0.1 catches the knocks that score lower (a pure 2 deg pan: gain
  0.12-0.78; lighting and fog: 0.00);
- covered lens: brightness 6-7 (limit 20)."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from app.demo import faults, render
from app.demo.render import World, background, draw, view, world_for
from app.demo.scenario import CAMERAS, machines
from app.geo import image_health as ih
from tests.conftest import SHARED

PHOTO = SHARED / "photo-aletsch" / "07861v.jpg"
PRESETS = [(ci, pi) for ci, c in enumerate(CAMERAS) for pi in range(len(c.presets))]
IDS = [f"cam{ci}-preset{pi}" for ci, pi in PRESETS]


@pytest.fixture(scope="module")
def world() -> World:
    return world_for()


@pytest.fixture(scope="module")
def frames(world: World) -> dict[tuple[int, int], np.ndarray]:
    """Each preset's frame (terrain and sky), as the demo camera draws it."""
    out = {}
    for ci, pi in PRESETS:
        spec = CAMERAS[ci]
        out[ci, pi] = background(world, view(world, spec, spec.presets[pi]))
    return out


@pytest.fixture(scope="module")
def photo() -> np.ndarray:
    img = cv2.imread(str(PHOTO))
    if img is None:
        pytest.skip("the Aletsch photo is not available")
    return img


def px_per_deg(ci: int, pi: int) -> float:
    """Pixels per degree at the centre of a preset's frame."""
    return CAMERAS[ci].fx1 * CAMERAS[ci].presets[pi].zoom * math.pi / 180


def _laplacian_var_numpy(grey: np.ndarray) -> float:
    """Variance of the 4-neighbour Laplacian after a sigma-1 Gaussian, by scipy and numpy
    slicing (mirror edges, as OpenCV's default border)."""
    s = gaussian_filter(grey.astype(np.float64), 1.0, mode="mirror", truncate=4.0)
    p = np.pad(s, 1, mode="reflect")
    lap = p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4 * p[1:-1, 1:-1]
    return float(lap.var())


# --- the figures -------------------------------------------------------------------------


def test_sharpness_is_the_laplacian_variance_at_640_px(
    frames: dict[tuple[int, int], np.ndarray], photo: np.ndarray
) -> None:
    for img in [*frames.values(), photo]:
        h = ih.measure(img)
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        size = (640, round(img.shape[0] * 640 / img.shape[1]))
        small = cv2.resize(grey, size, interpolation=cv2.INTER_AREA).astype(np.float64)
        direct = cv2.Laplacian(cv2.GaussianBlur(small, (0, 0), 1.0), cv2.CV_64F).var()
        assert h.sharpness == pytest.approx(direct, rel=1e-9)
        assert h.brightness == pytest.approx(small.mean(), rel=1e-9)
        assert h.contrast == pytest.approx(small.std(), rel=1e-9)
    # the demo's 1280 px frames halve exactly: a 2x2 mean, then by scipy and numpy alone
    grey = cv2.cvtColor(frames[0, 0], cv2.COLOR_BGR2GRAY)
    quads = grey.astype(np.int64).reshape(360, 2, 640, 2).sum(axis=(1, 3))
    half = ((quads + 2) // 4).astype(np.float64)  # OpenCV rounds the uint8 mean half up
    assert ih.measure(grey).sharpness == pytest.approx(_laplacian_var_numpy(half), rel=1e-6)


def test_sharpness_does_not_depend_on_resolution(world: World, photo: np.ndarray) -> None:
    spec = CAMERAS[1]
    big = dataclasses.replace(spec, width=1920, height=1080, fx1=1650.0)
    normal = ih.measure(background(world, view(world, spec, spec.presets[0]))).sharpness
    large = ih.measure(background(world, view(world, big, big.presets[0]), scale=3)).sharpness
    assert large == pytest.approx(normal, rel=0.1)
    twice = cv2.resize(photo, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    assert ih.measure(twice).sharpness == pytest.approx(ih.measure(photo).sharpness, rel=0.1)


def test_dimmer_light_scales_sharpness_by_the_square_and_the_ratio_undoes_it(
    frames: dict[tuple[int, int], np.ndarray], photo: np.ndarray
) -> None:
    for img in [frames[1, 0], photo]:
        h, d = ih.measure(img), ih.measure(faults.dusk(img, 0.7), reference=img)
        assert d.sharpness / h.sharpness == pytest.approx(0.7**2, rel=0.1)
        assert d.brightness / h.brightness == pytest.approx(0.7, rel=0.02)
        assert d.relative_sharpness == pytest.approx(1.0, abs=0.1)
        assert d.relative_contrast == pytest.approx(1.0, abs=0.02)


# --- no false faults ---------------------------------------------------------------------


@pytest.mark.parametrize("key", PRESETS, ids=IDS)
def test_healthy_frames_are_ok(
    world: World, frames: dict[tuple[int, int], np.ndarray], key: tuple[int, int]
) -> None:
    img = frames[key]
    spec = CAMERAS[key[0]]
    busy = img.copy()
    draw(
        world,
        view(world, spec, spec.presets[key[1]]),
        busy,
        [(m, *m.at(300.0)) for m in machines()],
    )
    noisy_ref = faults.jpeg(faults.noise(img, 3.0, seed=9), 82)
    cases = {
        "itself": img,
        "jpeg 60": faults.jpeg(img, 60),
        "dusk 0.7": faults.dusk(img, 0.7),
        "jpeg 60 at dusk": faults.jpeg(faults.dusk(img, 0.7), 60),
        "sensor noise": faults.noise(img, 3.0, seed=1),
        "machines drawn": busy,
        "0.3 deg pan (preset recall)": faults.shaken(img, 0.3 * px_per_deg(*key), 0, 0),
        "0.3 deg tilt (preset recall)": faults.shaken(img, 0, 0.3 * px_per_deg(*key), 0),
    }
    assert ih.measure(img).verdict == "ok", ih.measure(img).reasons
    for name, x in cases.items():
        for ref in (img, noisy_ref):
            h = ih.measure(x, reference=ref)
            assert h.verdict == "ok", (name, h.reasons)
            assert not h.obscured and not h.tampered and h.reasons == ()
            assert h.scene_change is not None and h.scene_change < 0.15, name


def test_another_time_of_day_is_not_a_fault(
    world: World, frames: dict[tuple[int, int], np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    # the same terrain lit by an evening sun (west, 20 deg up) instead of the reference's
    az, el = math.radians(270.0), math.radians(20.0)
    sun = np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])
    monkeypatch.setattr(render, "SUN", sun)
    evening = World.build(world.heights)
    for ci, pi in PRESETS:
        spec = CAMERAS[ci]
        img = background(evening, view(evening, spec, spec.presets[pi]))
        assert not np.array_equal(img, frames[ci, pi])
        h = ih.measure(img, reference=frames[ci, pi])
        assert h.verdict == "ok", ((ci, pi), h.reasons)
        assert h.scene_change is not None and h.scene_change < 0.4


# --- faults ------------------------------------------------------------------------------


@pytest.mark.parametrize("key", PRESETS, ids=IDS)
def test_fog_is_obscured(frames: dict[tuple[int, int], np.ndarray], key: tuple[int, int]) -> None:
    img = frames[key]
    for strength in (0.5, 0.8):
        h = ih.measure(faults.fog(img, strength), reference=img)
        assert h.verdict == "low_contrast" and h.obscured and not h.tampered, h.reasons
        assert h.relative_contrast is not None and h.relative_contrast < 0.45
        assert any("contrast" in r and "0.45" in r for r in h.reasons), h.reasons
        assert h.scene_change is not None and h.scene_change < 0.15  # fog is not a knock
    # with no reference at all, thick fog still is
    assert ih.measure(faults.fog(img, 0.8)).obscured
    assert ih.measure(faults.fog(img, 0.8)).relative_contrast is None


@pytest.mark.parametrize("key", PRESETS, ids=IDS)
def test_covered_lens_is_dark(
    frames: dict[tuple[int, int], np.ndarray], key: tuple[int, int]
) -> None:
    img = frames[key]
    for ref in (None, img):
        h = ih.measure(faults.covered(img), reference=ref)
        assert h.verdict == "dark" and h.obscured, h.reasons
        assert h.brightness < 10
        assert f"brightness {h.brightness:.1f} is below 20" in h.reasons[0]
    assert ih.measure(faults.covered(img), reference=img).scene_change > 0.7


@pytest.mark.parametrize("key", PRESETS, ids=IDS)
def test_knocked_camera_is_scene_changed(
    frames: dict[tuple[int, int], np.ndarray], key: tuple[int, int]
) -> None:
    img = frames[key]
    for dx, dy, angle in ((60, 30, 3.0), (-40, 25, -2.0)):
        h = ih.measure(faults.shaken(img, dx, dy, angle), reference=img)
        assert h.verdict == "scene_changed" and h.tampered and not h.obscured, h.reasons
        assert h.scene_change is not None and h.scene_change > 0.4
    # a pure 2 deg pan, in views that look much alike along the horizon: the shift is found
    dx = 2 * px_per_deg(*key)
    h = ih.measure(faults.shaken(img, dx, 0, 0), reference=img)
    assert h.tampered, h.reasons
    assert h.scene_shift_px is not None
    sx, sy = h.scene_shift_px
    assert abs(sx - dx) <= 8 + 0.1 * dx and abs(sy) <= 8  # 8 px = one step at 160 px wide
    assert any("moved" in r for r in h.reasons)
    # a camera re-pointed at another preset's view
    for other, frame in frames.items():
        if other[0] == key[0] and other != key:
            h = ih.measure(frame, reference=img)
            assert h.tampered and h.scene_change is not None and h.scene_change > 0.8


@pytest.mark.parametrize("key", PRESETS, ids=IDS)
def test_blurred_lens_is_judged_against_the_cameras_own_sharpness(
    frames: dict[tuple[int, int], np.ndarray], key: tuple[int, int]
) -> None:
    img = frames[key]
    noisy = faults.noise(img, 3.0, seed=4)
    for blur, ref in (
        (faults.blurred(img, 4), img),
        (faults.noise(faults.blurred(img, 4), 3.0), noisy),
    ):
        h = ih.measure(blur, reference=ref)
        assert h.verdict == "blurred" and h.obscured, h.reasons
        assert h.relative_sharpness is not None and h.relative_sharpness < 0.35
    # a stored baseline does what the reference frame does
    base = ih.measure(img).baseline()
    assert base == ih.Baseline.of(img)
    assert ih.measure(faults.blurred(img, 4), baseline=base).verdict == "blurred"
    assert ih.measure(faults.dusk(img, 0.7), baseline=base).verdict == "ok"


# --- the real photo ----------------------------------------------------------------------


def test_real_photo(photo: np.ndarray) -> None:
    assert ih.measure(photo).verdict == "ok"
    same = ih.measure(photo, reference=photo)
    assert same.verdict == "ok" and same.scene_change == pytest.approx(0.0, abs=1e-3)
    for name, x in {
        "jpeg 60": faults.jpeg(photo, 60),
        "dusk 0.7": faults.dusk(photo, 0.7),
        "noise": faults.noise(photo, 3.0),
    }.items():
        assert ih.measure(x, reference=photo).verdict == "ok", name
    blur = ih.measure(faults.blurred(photo, 4), reference=photo)
    assert blur.verdict == "blurred", blur.reasons
    # a detailed photo loses almost all its Laplacian energy: far below the 0.5 limit
    assert blur.relative_sharpness is not None and blur.relative_sharpness < 0.1
    assert blur.sharpness < 0.1 * same.sharpness
    assert any("sharpness" in r and "0.5" in r for r in blur.reasons)
    assert ih.measure(faults.fog(photo, 0.8), reference=photo).verdict == "low_contrast"
    assert ih.measure(faults.covered(photo)).verdict == "dark"
    assert ih.measure(faults.shaken(photo, 48, 24, 3.0), reference=photo).tampered


# --- the faults themselves ---------------------------------------------------------------


def test_faults_draw_what_they_say(frames: dict[tuple[int, int], np.ndarray]) -> None:
    img = frames[1, 0]
    moved = faults.shaken(img, 10, 5, 0.0)
    assert np.array_equal(moved[5:, 10:], img[:-5, :-10])  # content moved right and down
    turned = faults.shaken(img, 0, 0, 90.0)  # rotated anticlockwise about the centre
    h, w = img.shape[:2]
    cy, cx = (h - 1) / 2, (w - 1) / 2
    y, x = 200, 700  # a pixel of the source lands at (cx + (y - cy), cy - (x - cx))
    assert (
        np.abs(turned[round(cy - (x - cx)), round(cx + (y - cy))].astype(int) - img[y, x]).max()
        <= 1
    )
    assert np.array_equal(faults.dusk(img, 0.5), np.rint(img * 0.5).astype(np.uint8))
    foggy = faults.fog(img, 0.8).astype(float)
    assert foggy.std() < 0.3 * img.astype(float).std()
    assert abs(foggy.mean() - (0.2 * img.mean() + 0.8 * faults.FOG_GREY)) < 1.0
    assert faults.covered(img).mean() < 10
    assert np.array_equal(faults.blurred(img, 0), img)
    assert faults.jpeg(img, 60).shape == img.shape
    assert (faults.noise(img, 2.0).astype(float) - img).std() == pytest.approx(2.0, rel=0.1)
    with pytest.raises(ValueError):
        faults.fog(img, 1.5)
    with pytest.raises(ValueError):
        ih.scene_change(img, img[:, :640])  # another shape is another view
