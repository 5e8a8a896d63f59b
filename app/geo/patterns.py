"""Calibration patterns: their object points and finding them in an image (OpenCV).

Sizes follow OpenCV's `patternSize` (points per row, rows):

- `chessboard`: inner corners, e.g. 9x6; `spacing_mm` is the square side.
- `circles`: a symmetric circle grid; `spacing_mm` is the centre distance.
- `acircles`: an asymmetric circle grid, e.g. 4x11; circle (i, j) (row i, column j) sits at
  ((2j + i mod 2)·s, i·s, 0), as in OpenCV's calibration sample.
- `charuco`: a ChArUco board of `cols x rows` squares, square side `spacing_mm`, marker side
  `marker_mm`, ArUco dictionary `dictionary` (e.g. DICT_5X5_100). Its views may show only part
  of the board.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from app.geo.errors import GeoError

KINDS = ("chessboard", "circles", "acircles", "charuco")
_SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-4)
MIN_CHARUCO_CORNERS = 8


@dataclass(frozen=True)
class PatternSpec:
    """What is printed on the board."""

    kind: str
    cols: int
    rows: int
    spacing_mm: float
    marker_mm: float | None = None
    dictionary: str = "DICT_5X5_100"

    def validate(self) -> PatternSpec:
        """Check the spec, raising GeoError naming the bad field."""
        if self.kind not in KINDS:
            raise GeoError(f"pattern must be one of {', '.join(KINDS)}", "pattern")
        least = 3 if self.kind == "charuco" else 2
        if not (least <= self.cols <= 100 and least <= self.rows <= 100):
            raise GeoError(f"size must be between {least}x{least} and 100x100", "size")
        if not (0 < self.spacing_mm <= 10_000):
            raise GeoError("spacing_mm must be in (0, 10000]", "spacing_mm")
        if self.kind == "charuco":
            if self.marker_mm is None or not (0 < self.marker_mm < self.spacing_mm):
                raise GeoError("marker_mm must be given and smaller than spacing_mm", "marker_mm")
            if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
                raise GeoError(f"unknown ArUco dictionary {self.dictionary!r}", "dictionary")
        return self

    def object_points(self) -> np.ndarray:
        """(n, 3) float32 board coordinates in millimetres, in OpenCV's detection order."""
        s = self.spacing_mm
        if self.kind == "charuco":
            return self.charuco_board().getChessboardCorners().astype(np.float32)
        if self.kind == "acircles":
            pts = [
                ((2 * j + i % 2) * s, i * s, 0.0)
                for i in range(self.rows)
                for j in range(self.cols)
            ]
        else:
            pts = [(j * s, i * s, 0.0) for i in range(self.rows) for j in range(self.cols)]
        return np.array(pts, np.float32)

    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV ChArUco board of this spec."""
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.spacing_mm, self.marker_mm, d)


@dataclass(frozen=True)
class Found:
    """The pattern points found in one image (None with a reason when not found)."""

    image_points: np.ndarray | None  # (n, 1, 2) float32
    object_points: np.ndarray | None  # (n, 1, 3) float32
    reason: str | None = None


def _gray(image: np.ndarray) -> np.ndarray:
    """8-bit single-channel view of an image."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return image


def find_pattern(image: np.ndarray, spec: PatternSpec) -> Found:
    """Find the pattern with sub-pixel accuracy, or say why it was not found."""
    gray = _gray(image)
    if spec.kind == "charuco":
        return _find_charuco(gray, spec)
    size = (spec.cols, spec.rows)
    obj = spec.object_points().reshape(-1, 1, 3)
    if spec.kind == "chessboard":
        ok, pts = cv2.findChessboardCorners(
            gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not ok:
            return Found(None, None, f"no {size[0]}x{size[1]} chessboard found")
        # refine within a window smaller than half the smallest corner spacing
        spacing = _min_spacing(pts.reshape(-1, 2), size)
        win = int(np.clip(spacing * 0.4, 2, 11))
        pts = cv2.cornerSubPix(gray, pts, (win, win), (-1, -1), _SUBPIX)
        return Found(pts.reshape(-1, 1, 2).astype(np.float32), obj)
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if spec.kind == "acircles" else cv2.CALIB_CB_SYMMETRIC_GRID
    # blob centres are sub-pixel (moments of the thresholded blobs)
    ok, pts = cv2.findCirclesGrid(gray, size, flags=flags)
    if not ok:
        ok, pts = cv2.findCirclesGrid(255 - gray, size, flags=flags)
    if not ok:
        return Found(None, None, f"no {size[0]}x{size[1]} {spec.kind} grid found")
    return Found(pts.reshape(-1, 1, 2).astype(np.float32), obj)


def _min_spacing(pts: np.ndarray, size: tuple[int, int]) -> float:
    """Smallest distance between neighbouring corners of a detected grid."""
    grid = pts.reshape(size[1], size[0], 2)
    dx = np.linalg.norm(np.diff(grid, axis=1), axis=2).min()
    dy = np.linalg.norm(np.diff(grid, axis=0), axis=2).min()
    return float(min(dx, dy))


def _find_charuco(gray: np.ndarray, spec: PatternSpec) -> Found:
    """ChArUco corners (sub-pixel, interpolated from the markers) and their board points."""
    board = spec.charuco_board()
    detector = cv2.aruco.CharucoDetector(board)
    corners, ids, markers, _ = detector.detectBoard(gray)
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        n = 0 if ids is None else len(ids)
        nm = 0 if markers is None else len(markers)
        return Found(
            None,
            None,
            f"only {n} ChArUco corners found ({nm} markers); at least {MIN_CHARUCO_CORNERS} needed",
        )
    obj, img = board.matchImagePoints(corners, ids)
    obj = obj.reshape(-1, 1, 3).astype(np.float32)
    spread = np.linalg.svd(obj.reshape(-1, 3)[:, :2] - obj.reshape(-1, 3)[:, :2].mean(0))[1]
    if spread[1] < 1e-6 * max(spread[0], 1e-12):
        return Found(None, None, "the ChArUco corners found all lie on one line")
    return Found(img.reshape(-1, 1, 2).astype(np.float32), obj)
