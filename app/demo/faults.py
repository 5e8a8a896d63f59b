"""Camera faults drawn onto a frame, for the demo and the camera-health tests: fog, a
covered lens, a knocked (shifted / rotated) camera, a blurred lens; and the harmless
changes a healthy camera sees: dusk, sensor noise, JPEG loss.

Every function takes a BGR or grey uint8 frame and returns a new uint8 frame of the same
shape; none changes its input."""

from __future__ import annotations

import cv2
import numpy as np

FOG_GREY = 215.0  # the veil's brightness (airlight), about the demo's low sky


def _u8(a: np.ndarray) -> np.ndarray:
    """Round and clip to uint8."""
    return np.clip(np.rint(a), 0, 255).astype(np.uint8)


def fog(img: np.ndarray, strength: float = 0.8) -> np.ndarray:
    """Fog: the scene seen through a veil, I = J*(1-s) + A*s, softened by scattering."""
    if not 0.0 <= strength <= 1.0:
        raise ValueError("fog strength must be within 0..1")
    veiled = img.astype(np.float32) * (1.0 - strength) + FOG_GREY * strength
    sigma = 3.0 * strength * img.shape[1] / 1280.0  # the scattering blur grows with density
    if sigma > 0.3:
        veiled = cv2.GaussianBlur(veiled, (0, 0), sigma)
    return _u8(veiled)


def covered(img: np.ndarray, level: float = 6.0, noise: float = 2.0, seed: int = 0) -> np.ndarray:
    """A covered lens: nearly black, a faint diffuse glow of the scene and sensor noise."""
    rng = np.random.default_rng(seed)
    h, w = img.shape[:2]
    small = cv2.resize(img, (max(1, w // 16), max(1, h // 16)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small.astype(np.float32), (0, 0), max(w / 320.0, 0.5))
    glow = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)  # blur of w/20 px
    dark = glow * (level / 255.0) + level / 2
    return _u8(dark + rng.normal(0.0, noise, img.shape))


def shaken(img: np.ndarray, dx_px: float, dy_px: float, angle_deg: float) -> np.ndarray:
    """A knocked camera: the picture rotated by `angle_deg` about its centre (positive
    anticlockwise, as cv2.getRotationMatrix2D) and shifted by (dx_px, dy_px); the part that
    comes into view is filled by mirroring the edge, so no black band gives it away."""
    h, w = img.shape[:2]
    m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle_deg, 1.0)
    m[:, 2] += (dx_px, dy_px)
    return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)


def blurred(img: np.ndarray, sigma: float) -> np.ndarray:
    """An out-of-focus or smeared lens: a Gaussian blur of `sigma` pixels."""
    if sigma <= 0:
        return img.copy()
    return cv2.GaussianBlur(img, (0, 0), sigma)


def dusk(img: np.ndarray, factor: float = 0.7) -> np.ndarray:
    """Dimmer light (dusk, a cloud): every pixel scaled by `factor`; the view is still fine."""
    if factor <= 0:
        raise ValueError("dusk factor must be positive")
    return _u8(img.astype(np.float32) * factor)


def noise(img: np.ndarray, sigma: float = 2.0, seed: int = 0) -> np.ndarray:
    """Sensor noise: Gaussian, `sigma` grey levels, independent per pixel and channel."""
    rng = np.random.default_rng(seed)
    return _u8(img.astype(np.float32) + rng.normal(0.0, sigma, img.shape))


def jpeg(img: np.ndarray, quality: int = 60) -> np.ndarray:
    """The frame after a JPEG encode and decode at `quality` (what an uplink does)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("the frame could not be JPEG-encoded")
    flag = cv2.IMREAD_GRAYSCALE if img.ndim == 2 else cv2.IMREAD_COLOR
    return cv2.imdecode(buf, flag)
