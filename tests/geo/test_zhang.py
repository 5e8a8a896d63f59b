"""Zhang intrinsics: the real 25-view circle-grid set and rendered boards of every kind."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from app.geo.calib_report import intrinsics_report
from app.geo.errors import GeoError
from app.geo.patterns import Found, PatternSpec, find_pattern
from app.geo.zhang import ZhangFlags, calibrate, scale_to
from tests.conftest import SHARED

CIRCLES = SHARED / "calibration" / "circles-asym-4x11"
K_TRUE = np.array([[800.0, 0, 331.0], [0, 805.0, 236.0], [0, 0, 1]])
SIZE = (640, 480)


def _real_views(spec: PatternSpec) -> list[tuple[str, Found]]:
    """Every image of the real set, searched for the pattern."""
    files = sorted(CIRCLES.glob("left*.jpg"))
    assert len(files) == 25
    return [(f.name, find_pattern(cv2.imread(str(f)), spec)) for f in files]


@pytest.fixture(scope="module")
def real_views() -> list[tuple[str, Found]]:
    """The real asymmetric circle views."""
    return _real_views(PatternSpec("acircles", 4, 11, 20.0).validate())


def test_real_circle_grid_fixed_aspect_matches_opencv_reference(real_views) -> None:  # type: ignore[no-untyped-def]
    """Fixed aspect, fixed principal point, no tangential: fx within 1 % of 522.78."""
    flags = ZhangFlags(fix_aspect_ratio=True, fix_principal_point=True, zero_tangent_dist=True)
    res = calibrate(real_views, (640, 512), flags)
    assert len(res.views) == 25 and res.rejected == []
    assert res.fx == pytest.approx(522.78, rel=0.01)
    assert res.fx == res.fy
    assert (res.cx, res.cy) == (319.5, 255.5)
    assert res.dist[2] == res.dist[3] == 0.0
    assert res.rms_px < 0.15


def test_real_circle_grid_all_free_matches_opencv(real_views) -> None:  # type: ignore[no-untyped-def]
    """All free: fx within 1 % of 527.5, per-view errors and standard deviations reported."""
    res = calibrate(real_views, (640, 512))
    assert len(res.views) == 25
    assert res.fx == pytest.approx(527.5, rel=0.01)
    assert res.fy == pytest.approx(527.9, rel=0.01)
    assert res.cx == pytest.approx(313.6, abs=3) and res.cy == pytest.approx(255.5, abs=3)
    assert res.rms_px < 0.15
    assert all(0 < v["error_px"] < 0.3 for v in res.views)
    assert all(v["points"] == 44 for v in res.views)
    assert 0 < res.std["fx"] < 5 and 0 < res.std["cx"] < 5
    assert 0.2 < res.coverage < 1.0
    png = intrinsics_report(res)
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[1] > 1000
    # blue bars for 25 views were drawn in the right half
    blue = (img[:, 640:, 0] > 150) & (img[:, 640:, 2] < 80)
    assert blue.sum() > 5000


def test_outlier_view_is_dropped_and_listed(real_views) -> None:  # type: ignore[no-untyped-def]
    """A view with scrambled points is dropped, named, and does not spoil the result."""
    _name, found = real_views[3]
    assert found.image_points is not None
    bad = found.image_points.copy()
    bad[::3, 0, 0] += 6.0
    views = [*real_views[:3], ("broken.jpg", Found(bad, found.object_points)), *real_views[4:]]
    res = calibrate(views, (640, 512))
    assert [r["name"] for r in res.rejected] == ["broken.jpg"]
    assert "dropped" in res.rejected[0]["reason"]
    assert len(res.views) == 24
    assert res.fx == pytest.approx(527.5, rel=0.01)


def test_blank_images_are_listed_with_reason_and_too_few_views_refused() -> None:
    """Views without the pattern say why; fewer than 3 usable views is a GeoError on files."""
    spec = PatternSpec("chessboard", 9, 6, 25.0).validate()
    blank = find_pattern(np.full((480, 640), 128, np.uint8), spec)
    assert blank.image_points is None and "9x6 chessboard" in (blank.reason or "")
    with pytest.raises(GeoError) as e:
        calibrate([("a.png", blank), ("b.png", blank)], SIZE)
    assert e.value.field == "files"


def _rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    """Rotation from Euler angles in degrees."""
    r, _ = cv2.Rodrigues(np.radians([rx, ry, rz]))
    return r


POSES = [
    (0, 0, 0),
    (25, 0, 5),
    (-25, 5, -5),
    (0, 28, 0),
    (5, -28, 10),
    (18, 18, -8),
    (-15, -20, 3),
    (10, -10, 20),
]


def _render(board: np.ndarray, px_to_mm: np.ndarray, rot: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The board seen by K_TRUE at pose (rot, t): a homography warp, blurred, with noise."""
    h = K_TRUE @ np.column_stack([rot[:, 0], rot[:, 1], t]) @ px_to_mm
    img = cv2.warpPerspective(board, h, SIZE, flags=cv2.INTER_LINEAR, borderValue=255)
    img = cv2.GaussianBlur(img, (3, 3), 0.7)
    noise = np.random.default_rng(int(abs(t).sum())).normal(0, 1.5, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def _board(spec: PatternSpec) -> tuple[np.ndarray, np.ndarray, float]:
    """A printable board image, its pixel -> millimetre map, and its centre in mm."""
    px = 40  # pixels per spacing unit
    m = 60  # margin
    s = spec.spacing_mm
    if spec.kind == "charuco":
        w, h = spec.cols * px + 2 * m, spec.rows * px + 2 * m
        img = spec.charuco_board().generateImage((w, h), marginSize=m)
        a = np.array([[s / px, 0, -m * s / px], [0, s / px, -m * s / px], [0, 0, 1]])
        return img, a, spec.cols * s / 2
    if spec.kind == "chessboard":
        w, h = (spec.cols + 1) * px + 2 * m, (spec.rows + 1) * px + 2 * m
        img = np.full((h, w), 255, np.uint8)
        for i in range(spec.rows + 1):
            for j in range(spec.cols + 1):
                if (i + j) % 2 == 0:
                    y, x = m + i * px, m + j * px
                    img[y : y + px, x : x + px] = 0
        off = m + px
        a = np.array([[s / px, 0, -off * s / px], [0, s / px, -off * s / px], [0, 0, 1]])
        return img, a, (spec.cols - 1) * s / 2
    w, h = (spec.cols - 1) * px + 2 * m, (spec.rows - 1) * px + 2 * m
    img = np.full((h, w), 255, np.uint8)
    for i in range(spec.rows):
        for j in range(spec.cols):
            cv2.circle(img, (m + j * px, m + i * px), int(px * 0.3), 0, -1, cv2.LINE_AA)
    a = np.array([[s / px, 0, -m * s / px], [0, s / px, -m * s / px], [0, 0, 1]])
    return img, a, (spec.cols - 1) * s / 2


@pytest.mark.parametrize(
    "spec",
    [
        PatternSpec("chessboard", 9, 6, 25.0),
        PatternSpec("circles", 7, 5, 30.0),
        PatternSpec("charuco", 7, 5, 30.0, 22.0, "DICT_5X5_100"),
    ],
    ids=lambda s: s.kind,
)
def test_rendered_boards_recover_the_true_intrinsics(spec: PatternSpec) -> None:
    """Each pattern kind, rendered at 8 poses by a known camera: fx, fy within 1 %."""
    spec.validate()
    board, a, centre = _board(spec)
    views = []
    for k, (rx, ry, rz) in enumerate(POSES):
        rot = _rotation(rx, ry, rz)
        t = -rot @ np.array([centre, centre * 0.7, 0.0]) + np.array([0, 0, 620.0 + 15 * k])
        views.append((f"v{k}.png", find_pattern(_render(board, a, rot, t), spec)))
    found = [v for v in views if v[1].image_points is not None]
    assert len(found) >= 7, [v[1].reason for v in views]
    res = calibrate(views, SIZE, ZhangFlags(zero_tangent_dist=True, fix_k3=True))
    assert res.fx == pytest.approx(800.0, rel=0.01)
    assert res.fy == pytest.approx(805.0, rel=0.01)
    assert res.cx == pytest.approx(331.0, abs=4) and res.cy == pytest.approx(236.0, abs=4)
    assert res.rms_px < 0.5


def test_scale_to_a_resized_stream() -> None:
    """Intrinsics found at 640x512 carry over to 1280x1024 and refuse another aspect."""
    spec = PatternSpec("acircles", 4, 11, 20.0)
    res = calibrate(_real_views(spec)[:6], (640, 512))
    big = scale_to(res, 1280, 1024)
    assert big["fx"] == pytest.approx(2 * res.fx)
    assert big["cx"] == pytest.approx(2 * res.cx + 0.5)
    with pytest.raises(GeoError, match="aspect"):
        scale_to(res, 1920, 1080)
    assert math.isfinite(big["cy"])
