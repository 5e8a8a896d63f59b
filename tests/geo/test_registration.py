"""Drift caught from the picture: the rotation between a reference frame and a new one
(app/geo/registration.py) and the pose error it means (app/geo/pose_error.py).

The truth is always computed here, apart from the code under test: warps are built with
cv2.Rodrigues and K·R·K⁻¹, errors read from the skew part of R_est·R_trueᵀ and its trace
angle, and the demo's true camera is the renderer's own CameraModel of the true mount.
Measured (OpenCV 5.1, ORB): real photo ≤ 0.0015° per axis for 0.1-3°; demo frames with
the issue's (0.3, −0.2, 0.1): pan/tilt ≤ 0.002°, roll 0.0004° (Tower A), 0.013-0.014°
(Tower B: its skyline, point-sampled at half resolution by the renderer, is a staircase
pinned to the pixel grid that the tracked corners follow; it is the roll that suffers).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.demo.render import World, background, intrinsics, view, world_for
from app.demo.scenario import CAMERAS, Preset
from app.geo.camera import CameraModel, Mount, rotation
from app.geo.georef import project
from app.geo.pose_error import PoseError, corrected, metres_at, pose_error
from app.geo.raycast import LOCATED
from app.geo.registration import estimate_rotation

ROOT = Path(__file__).resolve().parents[2]
PHOTO = ROOT.parent / "shared" / "data" / "photo-aletsch" / "07861v.jpg"
HALF_HFOV_DEG = 31.5386631717  # pose.kml leftFov / rightFov
ERR = (0.3, -0.2, 0.1)
REASONS = {
    "low texture",
    "too few features",
    "too few matches",
    "too few inliers",
    "inliers too clustered",
    "fit too poor",
}


def skew_deg(e: np.ndarray) -> np.ndarray:
    """Small-angle axis components (degrees) of a near-identity rotation matrix."""
    return np.degrees([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]]) / 2


def trace_angle_deg(e: np.ndarray) -> float:
    """Rotation angle of a rotation matrix from its trace."""
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(e) - 1) / 2))))


def fog(img: np.ndarray, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """A foggy frame: Gaussian blur σ = 15, contrast x0.1 about the mean, optional noise."""
    b = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 15)
    m = b.mean(axis=(0, 1))
    out = m + (b - m) * 0.1
    if noise:
        out = out + np.random.default_rng(seed).normal(0, noise, out.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def photo() -> tuple[np.ndarray, np.ndarray]:
    """The real photo and its K (pose.kml's field of view, centre principal point)."""
    if not PHOTO.is_file():
        pytest.skip("the Aletsch photo is not available")
    img = cv2.imread(str(PHOTO))
    h, w = img.shape[:2]
    f = (w / 2) / math.tan(math.radians(HALF_HFOV_DEG))
    return img, np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])


@pytest.fixture(scope="module")
def world() -> World:
    """The demo world (a few seconds)."""
    return world_for()


def warped(img: np.ndarray, k: np.ndarray, r: np.ndarray, seed: int) -> np.ndarray:
    """The photo as a camera turned by r sees it, JPEG-recompressed (q 80) plus noise σ 3."""
    h, w = img.shape[:2]
    out = cv2.warpPerspective(img, k @ r @ np.linalg.inv(k), (w, h), flags=cv2.INTER_LINEAR)
    ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    out = cv2.imdecode(buf, cv2.IMREAD_COLOR).astype(np.float64)
    out += np.random.default_rng(seed).normal(0, 3.0, out.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("mag_deg", [0.1, 0.5, 1.0, 2.0, 3.0])
def test_real_photo_rotation_recovered(
    photo: tuple[np.ndarray, np.ndarray], mag_deg: float
) -> None:
    """A known rotation of the real photo comes back within 0.03° on every axis (the issue's
    figure; asserted at 0.01°, measured ≤ 0.0023°)."""
    img, k = photo
    rng = np.random.default_rng(int(mag_deg * 10))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    r_true, _ = cv2.Rodrigues(axis * math.radians(mag_deg))
    est = estimate_rotation(img, warped(img, k, r_true, int(mag_deg * 10)), k, k)
    assert est.ok, est.reason
    e = est.r @ r_true.T
    assert np.abs(skew_deg(e)).max() < 0.01, skew_deg(e)
    assert trace_angle_deg(e) < 0.01
    # the reported angles are the rotation vector of r on the camera axes
    assert np.allclose(est.angles_deg, np.degrees(axis * math.radians(mag_deg)), atol=0.01)
    assert est.inliers >= 500 and est.spread > 0.5
    assert 0 < est.sigma_deg < 0.01


@pytest.mark.parametrize(("gain", "offset", "gamma"), [(0.6, 10.0, 1.0), (1.0, 0.0, 0.7)])
def test_real_photo_with_a_change_of_exposure(
    photo: tuple[np.ndarray, np.ndarray], gain: float, offset: float, gamma: float
) -> None:
    """The new frame darker, or with another tone curve (auto exposure): still within 0.01°."""
    img, k = photo
    r_true, _ = cv2.Rodrigues(np.radians([0.4, -0.8, 0.3]))
    new = warped(img, k, r_true, 7).astype(np.float64)
    new = np.clip(255 * (new / 255) ** gamma * gain + offset, 0, 255).astype(np.uint8)
    est = estimate_rotation(img, new, k, k)
    assert est.ok, est.reason
    assert np.abs(skew_deg(est.r @ r_true.T)).max() < 0.01


def test_angles_follow_the_camera_axes(photo: tuple[np.ndarray, np.ndarray]) -> None:
    """Turning the camera right by 0.5° moves the scene left by f·tan(0.5°) px: the angle
    about y is −0.5° (the bearings turn against the camera)."""
    img, k = photo
    h, w = img.shape[:2]
    c, s = math.cos(math.radians(0.5)), math.sin(math.radians(0.5))
    # a bearing (x, y, 1) seen by the camera turned right: (x c − s, y, x s + c)
    turn = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    hom = k @ turn @ np.linalg.inv(k)
    centre = hom @ np.array([k[0, 2], k[1, 2], 1.0])
    assert centre[0] / centre[2] == pytest.approx(k[0, 2] - k[0, 0] * math.tan(math.radians(0.5)))
    est = estimate_rotation(img, cv2.warpPerspective(img, hom, (w, h)), k, k)
    assert est.ok
    assert est.angles_deg[1] == pytest.approx(-0.5, abs=0.005)
    assert abs(est.angles_deg[0]) < 0.005 and abs(est.angles_deg[2]) < 0.005


@pytest.mark.parametrize(
    ("cam", "moved"), [(0, (0.0, 0.0)), (1, (0.0, 0.0)), (1, (1.0, -0.6))], ids=str
)
def test_demo_pose_error_recovered(world: World, cam: int, moved: tuple[float, float]) -> None:
    """Frames drawn with the true mount Mount(0.3, −0.2, 0.1) against a reference drawn with
    no error (the new frame at the preset, or 1° / −0.6° away from it): the pose error comes
    back within 0.02° per axis, and the corrected mount projects ground points within 1 px of
    where the true camera (the renderer's own model) sees them."""
    spec = CAMERAS[cam]
    p = spec.presets[0]
    q = Preset(p.pan + moved[0], p.tilt + moved[1], p.zoom)
    v_ref, v_new = view(world, spec, p), view(world, spec, q, pose_error=ERR)
    est = estimate_rotation(
        background(world, v_ref), background(world, v_new), v_ref.model.k, v_new.model.k
    )
    assert est.ok, est.reason
    pe = pose_error(Mount(), (p.pan, p.tilt), (q.pan, q.tilt), est.r)
    got = np.array([pe.pan_deg, pe.tilt_deg, pe.roll_deg])
    assert np.abs(got - ERR).max() < 0.02, got
    assert pe.residual_deg < 1e-6
    # the corrected camera against the true one (the renderer's model of the true mount), on
    # DEM ground points the true camera sees across the frame
    fixed = CameraModel.at_ptz(
        intrinsics(spec), corrected(Mount(), pe), q.pan, q.tilt, q.zoom, spec.width, spec.height
    )
    believed = CameraModel.at_ptz(
        intrinsics(spec), Mount(), q.pan, q.tilt, q.zoom, spec.width, spec.height
    )
    uu, vv = np.meshgrid(np.linspace(50, spec.width - 50, 9), np.linspace(300, 700, 5))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    hit = v_new.site.cast(v_new.model.pixels_to_rays(uv))
    ok = hit.status == LOCATED
    assert ok.sum() > 20
    e, n = hit.ground_offsets()
    lon, lat = v_new.site.frame.enu_to_lonlat(e[ok], n[ok])
    seen = project(v_new.site, v_new.model, lon, lat, hit.height[ok]).uv
    assert np.abs(seen - uv[ok]).max() < 0.05  # the points are where the true camera sees them
    err_fixed = np.linalg.norm(
        project(v_new.site, fixed, lon, lat, hit.height[ok]).uv - seen, axis=1
    )
    err_before = np.linalg.norm(
        project(v_new.site, believed, lon, lat, hit.height[ok]).uv - seen, axis=1
    )
    assert err_fixed.max() < 1.0, err_fixed.max()
    assert err_before.min() > 5.0  # the uncorrected mount misses by several pixels


def test_pose_error_inverts_a_known_mount_change() -> None:
    """A leaned, rolled, sign-flipped mount: the rotation between two PTZ readings with a
    known mount change gives that change back exactly."""
    m = Mount(12.0, -1, -3.0, 1, 1.5, mount_tilt_deg=2.0, mount_tilt_azimuth_deg=70.0)
    delta = (0.37, -0.21, 0.15)
    true = Mount(
        m.azimuth_offset_deg + delta[0],
        -1,
        m.tilt_offset_deg + delta[1],
        1,
        m.roll_deg + delta[2],
        mount_tilt_deg=2.0,
        mount_tilt_azimuth_deg=70.0,
    )
    ref, new = (40.0, -8.0), (55.0, -4.0)
    # the reference is true as calibrated; the new frame is seen by the true mount
    r = rotation(true, *new) @ rotation(m, *ref).T
    pe = pose_error(m, ref, new, r)
    assert (pe.pan_deg, pe.tilt_deg, pe.roll_deg) == pytest.approx(delta, abs=1e-7)
    assert corrected(m, pe).roll_deg == pytest.approx(true.roll_deg, abs=1e-7)


def test_metres_at_matches_a_ray_plane_intersection() -> None:
    """Ground displacement against rays intersected with flat ground: 2 km from a 50 m mast,
    a 0.05° tilt error (camera truly higher) moves the point 72 m (the issue's "about 70");
    a pan error moves it d·Δθ across."""
    h, d = 50.0, 2000.0
    dep = math.degrees(math.atan2(h, d))
    s = math.hypot(h, d)

    def ground(az_deg: float, dep_deg: float) -> np.ndarray:
        a, e = math.radians(az_deg), math.radians(dep_deg)
        ray = np.array([math.sin(a) * math.cos(e), math.cos(a) * math.cos(e), -math.sin(e)])
        return np.array([0, 0, h]) + ray * (h / -ray[2])

    base = ground(0, dep)
    for dpan, dtilt in ((0.0, 0.05), (0.05, 0.0), (0.1, -0.03)):
        want = float(np.linalg.norm(ground(dpan, dep - dtilt) - base))
        got = metres_at(pose_error_of(dpan, dtilt), s, dep)
        assert got == pytest.approx(want, rel=2e-3), (dpan, dtilt)
    # 72.4 m exactly (the linearised s·Δφ/sin δ: 69.8 m)
    assert metres_at(pose_error_of(0.0, 0.05), s, dep) == pytest.approx(72.4, abs=0.1)
    assert metres_at(pose_error_of(0.0, 2.0), s, dep) == math.inf


def pose_error_of(dpan: float, dtilt: float) -> PoseError:
    """A PoseError with only pan and tilt."""
    return PoseError(dpan, dtilt, 0.0, 0.0)


def test_fog_and_black_frames_give_no_estimate(
    world: World, photo: tuple[np.ndarray, np.ndarray]
) -> None:
    """Fog (blur σ 15, contrast x0.1, with and without sensor noise) and a covered lens give
    ok=False and no rotation, never a wrong one, on the demo and on the real photo."""
    spec = CAMERAS[1]
    v = view(world, spec, spec.presets[0])
    demo = background(world, v)
    img, k = photo
    for ref, kk in ((demo, v.model.k), (img, k)):
        for new in (
            fog(ref),
            fog(ref, noise=3.0),
            np.zeros_like(ref),
            cv2.GaussianBlur(ref, (0, 0), 15),
        ):
            for a, b in ((ref, new), (new, ref), (new, fog(ref, 3.0, seed=1))):
                est = estimate_rotation(a, b, kk, kk)
                assert not est.ok
                assert est.reason in REASONS
                assert np.isnan(est.r).all()
    assert estimate_rotation(img, np.zeros_like(img), k, k).reason == "low texture"


def test_texture_in_one_corner_only_is_refused(photo: tuple[np.ndarray, np.ndarray]) -> None:
    """Texture left only in a patch of 13 % of the frame (the rest flat grey): refused as
    clustered, although the patch alone matches well."""
    img, k = photo
    r, _ = cv2.Rodrigues(np.radians([0.2, -0.3, 0.1]))
    new = warped(img, k, r, 3)
    flat = np.full_like(new, 128)
    flat[250:500, 350:750] = new[250:500, 350:750]
    est = estimate_rotation(img, flat, k, k)
    assert not est.ok and est.reason == "inliers too clustered", est.reason
