"""Camera health from the picture alone: sharpness, brightness, contrast, and how far the
view has changed against a reference view of the same PTZ (a knocked, re-pointed or
covered camera), each judged against thresholds into one verdict with reasons in words.

- sharpness: variance of the Laplacian of the grey image resized to WORK_WIDTH px wide
  (so the figure does not depend on the camera's resolution) after a Gaussian of
  NOISE_SIGMA px: without it sensor noise, not detail, dominates the figure on a soft
  view (noise of 2 grey levels made a blurred demo frame read 0.4-0.7 of normal).
- brightness: mean grey 0-255; contrast: standard deviation of grey (0-255 levels);
  `rms_contrast` = contrast / brightness, which a change of light (dusk) leaves alone.
- scene change (0..1): 1 - normalised cross-correlation of the gradient-magnitude images
  SCENE_WIDTH px wide, allowing a preset recall's small misalignment; plus a search for
  a displacement of the whole picture (a pan or tilt knock in a view that looks alike
  along the move raises the correlation little, but a shifted match stands out).
- with a reference (or a stored Baseline), sharpness and contrast are judged relative to
  the camera's own normal: sharpness at equal brightness, and RMS contrast."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

WORK_WIDTH = 640  # px: sharpness, brightness and contrast are measured at this width
NOISE_SIGMA = 1.0  # px at WORK_WIDTH: the Gaussian before the Laplacian
SCENE_WIDTH = 160  # px: scene change is measured at this width
VERDICTS = ("ok", "dark", "blurred", "low_contrast", "scene_changed")
_PRIORITY = ("dark", "low_contrast", "blurred", "scene_changed")  # fog blurs too: say fog


@dataclass(frozen=True)
class Thresholds:
    """Limits of a healthy picture (figures measured in tests/geo/test_image_health.py)."""

    dark_brightness: float = 20.0  # mean grey below: dark (covered lens, no light)
    min_sharpness: float = 0.4  # absolute, used without a baseline: at a mean grey of 128
    min_rms_contrast: float = 0.05  # absolute std/mean, used without a baseline
    min_relative_sharpness: float = 0.5  # against the baseline, at equal brightness
    min_relative_contrast: float = 0.45  # RMS contrast against the baseline's
    max_scene_change: float = 0.5  # 1 - NCC of gradient magnitudes
    scene_tolerance: float = 0.0125  # fraction of the width a preset recall may be off
    max_shift: float = 0.02  # a whole-picture shift beyond this fraction of the width ...
    min_shift_gain: float = 0.1  # ... that raises the NCC by this much: the view moved
    shift_search: float = 0.12  # fraction of the width searched for that shift


@dataclass(frozen=True)
class Baseline:
    """A camera's normal figures at one view (from its reference frame or a history)."""

    sharpness: float
    brightness: float
    contrast: float

    @property
    def rms_contrast(self) -> float:
        """Contrast over brightness: unchanged when the light dims or brightens."""
        return self.contrast / max(self.brightness, 1.0)

    @staticmethod
    def of(img: np.ndarray) -> Baseline:
        """The figures of a (healthy) frame."""
        g = working_grey(img)
        return Baseline(_laplacian_var(g), float(g.mean()), float(g.std()))


@dataclass(frozen=True)
class SceneChange:
    """How a frame differs from the reference view."""

    score: float  # 0 same view .. 1 unrelated
    shift_px: tuple[float, float]  # best whole-picture displacement, full-resolution px
    gain: float  # how much that shift raises the correlation over no shift


@dataclass(frozen=True)
class ImageHealth:
    """The picture's figures and what they mean."""

    sharpness: float
    brightness: float
    contrast: float
    saturated: float  # fraction of pixels >= 250
    black: float  # fraction of pixels <= 5
    scene_change: float | None
    verdict: str
    reasons: tuple[str, ...]
    scene_shift_px: tuple[float, float] | None = None
    relative_sharpness: float | None = None
    relative_contrast: float | None = None

    @property
    def rms_contrast(self) -> float:
        """Contrast over brightness."""
        return self.contrast / max(self.brightness, 1.0)

    @property
    def obscured(self) -> bool:
        """The lens is covered, out of focus or fogged: detections can't be trusted."""
        return self.verdict in ("dark", "blurred", "low_contrast")

    @property
    def tampered(self) -> bool:
        """The view is not the reference view any more (knocked, re-pointed)."""
        return self.verdict == "scene_changed"

    def baseline(self) -> Baseline:
        """These figures as a baseline for later frames."""
        return Baseline(self.sharpness, self.brightness, self.contrast)


def working_grey(img: np.ndarray, width: int = WORK_WIDTH) -> np.ndarray:
    """The grey image (float64) resized to `width` px wide (area-averaged when shrunk)."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    h, w = img.shape[:2]
    size = (width, max(1, round(h * width / w)))
    interp = cv2.INTER_AREA if w > width else cv2.INTER_LINEAR
    return cv2.resize(img, size, interpolation=interp).astype(np.float64)


def _laplacian_var(grey: np.ndarray) -> float:
    """Variance of the 3x3 Laplacian of the image smoothed by NOISE_SIGMA."""
    smooth = cv2.GaussianBlur(grey, (0, 0), NOISE_SIGMA)
    return float(cv2.Laplacian(smooth, cv2.CV_64F).var())


def mid_grey_sharpness(h: ImageHealth | Baseline) -> float:
    """Sharpness as if the picture's mean grey were 128 (a gain g scales it by g^2)."""
    return h.sharpness * (128.0 / max(h.brightness, 1.0)) ** 2


def relative_sharpness(h: ImageHealth | Baseline, base: Baseline) -> float | None:
    """Sharpness per unit brightness squared, over the baseline's: ~1 for the same view
    when the light dims (a gain g scales the Laplacian variance by g^2 and the brightness
    by g), far below 1 when blurred; None if undefined."""
    if base.sharpness <= 0 or base.brightness <= 0 or h.brightness <= 0:
        return None
    return (h.sharpness / h.brightness**2) / (base.sharpness / base.brightness**2)


def relative_contrast(h: ImageHealth | Baseline, base: Baseline) -> float | None:
    """RMS contrast over the baseline's: ~1 at dusk, far below 1 in fog; None if undefined."""
    if base.rms_contrast <= 0:
        return None
    return h.rms_contrast / base.rms_contrast


def _gradient(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Gradient magnitude (Sobel) of the grey image resized to `size` (w, h)."""
    g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    interp = cv2.INTER_AREA if g.shape[1] > size[0] else cv2.INTER_LINEAR
    g = cv2.resize(g, size, interpolation=interp).astype(np.float32)
    return cv2.magnitude(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))


def _ncc_map(ref: np.ndarray, img: np.ndarray, mx: int, my: int) -> np.ndarray:
    """NCC of the frame's centre (margins mx, my) at every shift within them."""
    crop = img[my : img.shape[0] - my, mx : img.shape[1] - mx]
    return np.nan_to_num(cv2.matchTemplate(ref, crop, cv2.TM_CCOEFF_NORMED), nan=0.0)


def scene_change(
    img: np.ndarray, reference: np.ndarray, thresholds: Thresholds = Thresholds()
) -> SceneChange | None:
    """How far `img` differs from `reference` (same PTZ); None if the reference is flat."""
    rh, rw = reference.shape[:2]
    h, w = img.shape[:2]
    if abs(h / w - rh / rw) > 0.02 * rh / rw:
        raise ValueError(f"the frame ({w}x{h}) and the reference ({rw}x{rh}) differ in shape")
    size = (SCENE_WIDTH, max(8, round(rh * SCENE_WIDTH / rw)))
    a, b = _gradient(img, size), _gradient(reference, size)
    if float(b.std()) < 1e-3:
        return None
    r = max(1, round(thresholds.scene_tolerance * SCENE_WIDTH))
    near = float(_ncc_map(b, a, r, r).max()) if min(size) > 2 * r + 2 else 0.0
    score = min(max(1.0 - near, 0.0), 1.0)
    mx = max(r, round(thresholds.shift_search * SCENE_WIDTH))
    my = min(mx, size[1] // 4)
    wide = _ncc_map(b, a, mx, my)
    iy, ix = np.unravel_index(int(np.argmax(wide)), wide.shape)
    k = w / SCENE_WIDTH  # back to the frame's pixels
    shift = (float(mx - ix) * k, float(my - iy) * k)
    return SceneChange(score, shift, float(wide[iy, ix] - wide[my, mx]))


def _scene_findings(sc: SceneChange, width: int, t: Thresholds) -> list[str]:
    """Why the view is not the reference view (empty if it is)."""
    out = []
    if sc.score >= t.max_scene_change:
        out.append(
            f"scene change {sc.score:.2f} against the reference view is at or above "
            f"{t.max_scene_change:g}"
        )
    moved = max(abs(sc.shift_px[0]), abs(sc.shift_px[1])) / width
    if moved > t.max_shift and sc.gain >= t.min_shift_gain:
        out.append(
            f"the view moved by ({sc.shift_px[0]:.0f}, {sc.shift_px[1]:.0f}) px ({moved:.1%} "
            f"of the width, over {t.max_shift:.0%}) against the reference view (the match "
            f"there is {sc.gain:.2f} better)"
        )
    return out


def _picture_findings(
    raw: Baseline, rel_s: float | None, rel_c: float | None, base: Baseline | None, t: Thresholds
) -> list[tuple[str, str]]:
    """Dark, low-contrast and blurred findings: relative to `base` when the ratios are
    given, else against the absolute limits."""
    out = []
    if raw.brightness < t.dark_brightness:
        out.append(("dark", f"brightness {raw.brightness:.1f} is below {t.dark_brightness:g}"))
    rms = raw.rms_contrast
    if rel_c is not None and base is not None:
        if rel_c < t.min_relative_contrast:
            out.append(
                (
                    "low_contrast",
                    f"contrast (std/mean) {rms:.3f} is {rel_c:.2f} of the normal "
                    f"{base.rms_contrast:.3f}, below {t.min_relative_contrast:g}",
                )
            )
    elif rms < t.min_rms_contrast:
        out.append(
            ("low_contrast", f"contrast (std/mean) {rms:.3f} is below {t.min_rms_contrast:g}")
        )
    if rel_s is not None and base is not None:
        if rel_s < t.min_relative_sharpness:
            out.append(
                (
                    "blurred",
                    f"sharpness {raw.sharpness:.2f} is {rel_s:.2f} of the normal "
                    f"{base.sharpness:.2f} (at equal brightness), below "
                    f"{t.min_relative_sharpness:g}",
                )
            )
    elif (mid := mid_grey_sharpness(raw)) < t.min_sharpness:
        out.append(
            (
                "blurred",
                f"sharpness {raw.sharpness:.2f} ({mid:.2f} at a mean grey of 128) is below "
                f"{t.min_sharpness:g}",
            )
        )
    return out


def measure(
    img: np.ndarray,
    reference: np.ndarray | None = None,
    thresholds: Thresholds = Thresholds(),
    baseline: Baseline | None = None,
) -> ImageHealth:
    """The health of a frame (BGR or grey), against a reference view of the same PTZ when
    given (whose figures are then the baseline unless one is passed). Sharpness and
    contrast are judged against the baseline, except when the view is not the reference
    view any more (then the absolute limits apply: the baseline is of another scene)."""
    t = thresholds
    g = working_grey(img)
    raw = Baseline(_laplacian_var(g), float(g.mean()), float(g.std()))
    if baseline is None and reference is not None:
        baseline = Baseline.of(reference)
    rel_s = relative_sharpness(raw, baseline) if baseline else None
    rel_c = relative_contrast(raw, baseline) if baseline else None
    sc = scene_change(img, reference, t) if reference is not None else None
    moved = _scene_findings(sc, img.shape[1], t) if sc else []
    found = _picture_findings(raw, None if moved else rel_s, None if moved else rel_c, baseline, t)
    found += [("scene_changed", text) for text in moved]
    kinds = {k for k, _ in found}
    return ImageHealth(
        sharpness=raw.sharpness,
        brightness=raw.brightness,
        contrast=raw.contrast,
        saturated=float((g >= 250).mean()),
        black=float((g <= 5).mean()),
        scene_change=sc.score if sc else None,
        verdict=next((v for v in _PRIORITY if v in kinds), "ok"),
        reasons=tuple(text for _, text in found),
        scene_shift_px=sc.shift_px if sc else None,
        relative_sharpness=rel_s,
        relative_contrast=rel_c,
    )
