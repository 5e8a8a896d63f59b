"""What a moving blob is: colour (construction yellow, truck orange or white, normalised
against the frame's illumination), shape (aspect, solidity, extent, Hu moments), motion
(body lengths per second) and optional grey-silhouette templates. Pure OpenCV/numpy."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from app.detect.templates import Template

UNKNOWN = "unknown"
CLASSES = ("excavator", "truck")

# illumination: grey-world channel gains over the frame's near-grey pixels (rock, haze,
# concrete: a green or blue frame is not a colour cast), clipped; hue and saturation are
# taken after the gains only (brightness scaling would clip channels and shift hues); the
# brightness tests use V scaled so the frame's median V is TARGET_MEDIAN_V (dusk = noon)
GREY_SAT_MAX = 0.3  # (S as 0..1) the pixels the cast is measured on
# half the grey-world correction: a site's "grey" is often tan rock, whose full correction
# would pull yellow paint towards orange; half still takes a strong cast half away
GAIN_STRENGTH = 0.5
GAIN_RANGE = (0.7, 1.4)
TARGET_MEDIAN_V = 150.0
V_SCALE_RANGE = (0.6, 3.0)
SAMPLE_STEP = 16  # the frame statistics are taken on every 16th pixel (fast)

# colour classes of a blob's pixels (OpenCV HSV: H 0-179 is degrees / 2, S and V 0-255)
SAT_MIN = 110  # chromatic paint; the pit's tan rock is S ~80, grass hue is green anyway
VAL_MIN = 60  # (normalised V) darker than this is shadow, not paint
WARM_HUE = (3, 34)  # 6-68°: equipment paint, from red-orange to yellow
# the paint pixels' median hue says which: below the split truck orange (demo trucks 24°),
# above it construction yellow (CAT yellow ~45°, demo excavators 45°); within HUE_SOFT of
# the split the blob counts partly for both
HUE_SPLIT = 15.0  # 30°
HUE_SOFT = 5.0
WHITE_SAT_MAX = 45  # white / light-grey bodies: nearly colourless ...
WHITE_V_MIN = 195  # ... and bright against the frame (normalised V)
CLIPPED_V = 250  # raw V this high is a light source or glare (headlights), not paint
WHITE_WEIGHT = 0.8  # a white body says truck a little less surely than orange paint
MIN_BLOB_PX = 6  # fewer mask pixels than this in the box: the whole box is used

# deciding
# the mask of a slow machine also holds its trail (terrain it uncovered): a share of
# painted pixels this low still decides, if they are enough pixels
MIN_SCORE = 0.12  # the winning class's share of the blob's pixels (plus template evidence)
MIN_PAINT_PX = 5  # and at least this many of its pixels painted (when colour decides)
MIN_RATIO = 1.6  # and this many times the runner-up's score, else unknown
FULL_SCORE = 0.35  # a share this high gives full confidence

# shape gates (a machine is a compact blob; rain streaks, cloud shadows are not)
ASPECT_RANGE = (0.35, 5.0)  # width / height
MIN_SOLIDITY = 0.45  # area / convex hull area
MIN_EXTENT = 0.3  # area / box area
HU_MIN_AREA = 120  # Hu moments (shape against the templates' masks) need this many px
HU_MAX_DISTANCE = 0.6  # cv2.matchShapes I1 distance still counted as the same shape

# motion: body lengths (blob widths) per second
FAST_BODIES_S = 3.5  # faster than any site machine (15 m/s truck ~ 1.7): a bird, a car
EXCAVATOR_BODIES_S = 1.2  # a tracked excavator (<= 3 m/s, >= 2.5 m across) is slower

# templates: normalised cross-correlation of the grey crop, multi-scale to the blob
TEMPLATE_SCALES = (0.85, 1.0, 1.15)
TEMPLATE_MIN = 0.55  # correlation below this is no evidence
TEMPLATE_WEIGHT = 0.6  # a perfect match adds this much to its class's score
TEMPLATE_PAD = 0.25  # the crop is the box grown by this fraction each side


@dataclass(frozen=True)
class Features:
    """What the classifier measured of one blob."""

    pixels: int
    yellow: float  # share of the blob's pixels that are yellow paint (0..1)
    orange: float  # ... orange paint
    white: float  # ... a white body
    aspect: float
    solidity: float
    extent: float
    hu: tuple[float, ...]
    bodies_per_s: float | None
    template: dict[str, float] = field(default_factory=dict)  # class: evidence 0..1


NOTHING = Features(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, (), None)  # a box with no pixel in the frame


@dataclass
class _FrameStats:
    key: tuple[int, tuple[int, ...], int]
    gains: np.ndarray  # per BGR channel
    v_scale: float


class BlobClassifier:
    """Blob → ("excavator" | "truck" | "unknown", confidence in [0, 1])."""

    def __init__(self, templates: list[Template] | None = None) -> None:
        self.templates = list(templates or [])
        self._stats: _FrameStats | None = None
        self._converted: tuple[np.ndarray, np.ndarray] | None = None  # (given, as BGR)

    def add_templates(self, templates: list[Template]) -> None:
        """Extend the silhouette library."""
        self.templates.extend(templates)

    def _bgr(self, frame: np.ndarray) -> np.ndarray:
        """The frame as BGR, converted once for all its blobs (a BGR frame as it is)."""
        if frame.ndim == 3 and frame.shape[2] == 3:
            return as_bgr(frame)
        if self._converted is None or self._converted[0] is not frame:
            self._converted = (frame, as_bgr(frame))
        return self._converted[1]

    def _frame(self, frame: np.ndarray) -> _FrameStats:
        """Grey-world gains and brightness scale of a frame (cached for its blobs)."""
        # the same array again (a new frame may reuse a freed one's memory: a few pixels too)
        key = (frame.__array_interface__["data"][0], frame.shape, hash(frame[::64, ::64].tobytes()))
        if self._stats is not None and self._stats.key == key:
            return self._stats
        s = frame[::SAMPLE_STEP, ::SAMPLE_STEP].reshape(-1, 3).astype(np.float32)
        hi, lo = s.max(axis=1), s.min(axis=1)
        grey = s[(hi - lo) <= GREY_SAT_MAX * hi]
        gains = np.ones(3, np.float32)
        if len(grey) >= 0.02 * len(s):
            means = grey.mean(axis=0) + 1e-3
            gains = np.clip((means.mean() / means) ** GAIN_STRENGTH, *GAIN_RANGE)
        v = (s * gains).max(axis=1)
        v_scale = float(np.clip(TARGET_MEDIAN_V / max(float(np.median(v)), 1.0), *V_SCALE_RANGE))
        self._stats = _FrameStats(key, gains.astype(np.float32), v_scale)
        return self._stats

    def features(
        self,
        frame_bgr: np.ndarray,
        mask: np.ndarray | None,
        box: tuple[float, float, float, float],
        speed_px_s: float | None = None,
    ) -> Features:
        """Measure a blob: `box` [x1, y1, x2, y2] (inclusive pixel centres), `mask` the
        frame's foreground (None: the whole box), `speed_px_s` its track's image speed.
        Grey, one-channel and BGRA frames are taken as BGR; a box reaching past the frame's
        edge is clamped to it, one wholly off it measures nothing (unknown)."""
        frame_bgr = self._bgr(frame_bgr)
        h_img, w_img = frame_bgr.shape[:2]
        if box[2] < 0 or box[3] < 0 or box[0] > w_img - 1 or box[1] > h_img - 1:
            return NOTHING  # wholly off the frame: no pixels to judge
        x1 = min(max(int(np.floor(box[0])), 0), w_img - 1)
        y1 = min(max(int(np.floor(box[1])), 0), h_img - 1)
        x2, y2 = min(int(np.ceil(box[2])), w_img - 1), min(int(np.ceil(box[3])), h_img - 1)
        x2, y2 = max(x2, x1), max(y2, y1)
        crop = frame_bgr[y1 : y2 + 1, x1 : x2 + 1]
        m = None if mask is None else mask[y1 : y2 + 1, x1 : x2 + 1] > 0
        if m is None or int(m.sum()) < MIN_BLOB_PX:
            m = np.ones(crop.shape[:2], bool)
        st = self._frame(frame_bgr)
        raw_v = crop.max(axis=2)
        balanced = np.clip(crop.astype(np.float32) * st.gains, 0, 255).astype(np.uint8)
        hsv = cv2.cvtColor(balanced, cv2.COLOR_BGR2HSV)
        hh, ss = hsv[..., 0][m], hsv[..., 1][m]
        vv = hsv[..., 2][m].astype(np.float32) * st.v_scale
        n = max(int(m.sum()), 1)
        paint = (ss >= SAT_MIN) & (vv >= VAL_MIN)
        warm = paint & (hh >= WARM_HUE[0]) & (hh <= WARM_HUE[1])
        share = float(warm.sum()) / n
        # the median hue of the paint, not each pixel's: dusk, JPEG chroma and glare
        # spread the hues of a small blob's pixels around its paint's
        med = float(np.median(hh[warm])) if warm.any() else HUE_SPLIT
        y = float(np.clip(0.5 + (med - HUE_SPLIT) / (2 * HUE_SOFT), 0.0, 1.0))
        white = (ss <= WHITE_SAT_MAX) & (vv >= WHITE_V_MIN) & (raw_v[m] < CLIPPED_V)
        aspect, solidity, extent, hu = _shape(m)
        width = max(x2 - x1 + 1, 1)
        bodies = None if speed_px_s is None else float(speed_px_s) / width
        tmpl = self._templates(frame_bgr, (x1, y1, x2, y2), m, st) if self.templates else {}
        return Features(
            n,
            share * y,
            share * (1.0 - y),
            float(white.sum()) / n,
            aspect,
            solidity,
            extent,
            hu,
            bodies,
            tmpl,
        )

    def classify(
        self,
        frame_bgr: np.ndarray,
        mask: np.ndarray | None,
        box: tuple[float, float, float, float],
        speed_px_s: float | None = None,
    ) -> tuple[str, float]:
        """The blob's class and a confidence in [0, 1] (for unknown: how sure it is none)."""
        return decide(self.features(frame_bgr, mask, box, speed_px_s))

    def _templates(
        self,
        frame: np.ndarray,
        box: tuple[int, int, int, int],
        m: np.ndarray,
        st: _FrameStats,
    ) -> dict[str, float]:
        """Per class, the best normalised correlation of its silhouettes with the blob
        (0..1 evidence above TEMPLATE_MIN), and agreement of the Hu moments of the mask."""
        x1, y1, x2, y2 = box
        w, h = x2 - x1 + 1, y2 - y1 + 1
        px, py = max(2, int(w * TEMPLATE_PAD)), max(2, int(h * TEMPLATE_PAD))
        fh, fw = frame.shape[:2]
        area = frame[max(y1 - py, 0) : min(y2 + py + 1, fh), max(x1 - px, 0) : min(x2 + px + 1, fw)]
        grey = cv2.cvtColor(area, cv2.COLOR_BGR2GRAY).astype(np.float32)
        out: dict[str, float] = {}
        for t in self.templates:
            best = -1.0
            ow, oh = t.object_size()
            fx, fy = w / ow, h / oh  # the template's object onto the blob's box
            for s in TEMPLATE_SCALES:
                tw = max(int(round(t.grey.shape[1] * fx * s)), 3)
                th = max(int(round(t.grey.shape[0] * fy * s)), 3)
                if tw > grey.shape[1] or th > grey.shape[0]:
                    continue
                small = cv2.resize(t.grey, (tw, th), interpolation=cv2.INTER_AREA)
                if float(small.std()) < 1e-3:
                    continue
                r = cv2.matchTemplate(grey, small.astype(np.float32), cv2.TM_CCOEFF_NORMED)
                best = max(best, float(r.max()))
            ev = max(0.0, (best - TEMPLATE_MIN) / (1.0 - TEMPLATE_MIN))
            if ev > 0 and int(m.sum()) >= HU_MIN_AREA and t.mask is not None:
                blob = m.astype(np.uint8) * 255
                d = cv2.matchShapes(blob, t.mask, cv2.CONTOURS_MATCH_I1, 0.0)
                ev *= 1.0 if d <= HU_MAX_DISTANCE else 0.5
            out[t.cls] = max(out.get(t.cls, 0.0), ev)
        return out


def as_bgr(frame: np.ndarray) -> np.ndarray:
    """The frame as 8-bit BGR: grey and one-channel frames repeated, BGRA's alpha dropped."""
    if frame.dtype != np.uint8:
        raise ValueError(f"frames are 8-bit, not {frame.dtype}")
    if frame.size == 0:
        raise ValueError(f"an empty frame {frame.shape}")
    if frame.ndim == 2 or (frame.ndim == 3 and frame.shape[2] == 1):
        return cv2.cvtColor(frame.reshape(frame.shape[:2]), cv2.COLOR_GRAY2BGR)
    if frame.ndim == 3 and frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"a frame is H x W (x 1, 3 or 4), not {frame.shape}")
    return frame


def _shape(m: np.ndarray) -> tuple[float, float, float, tuple[float, ...]]:
    """Aspect (w / h), solidity, extent and log-scaled Hu moments of a blob mask."""
    h, w = m.shape
    u8 = m.astype(np.uint8)
    area = float(m.sum())
    contours, _ = cv2.findContours(u8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull_area = 0.0
    if contours:
        biggest = max(contours, key=cv2.contourArea)
        hull_area = float(cv2.contourArea(cv2.convexHull(biggest)))
    # a contour's area counts pixel centres: a thin blob's hull is smaller than its pixels
    solidity = min(1.0, area / hull_area) if hull_area >= area * 0.5 else 1.0
    hu = cv2.HuMoments(cv2.moments(u8, binaryImage=True)).ravel()
    log_hu = tuple(float(-np.sign(v) * np.log10(abs(v))) if v else 0.0 for v in hu)
    return w / max(h, 1), solidity, area / max(h * w, 1), log_hu


def decide(f: Features) -> tuple[str, float]:
    """The class from measured features (the thresholds above)."""
    if f.pixels == 0:
        return UNKNOWN, 1.0
    if not ASPECT_RANGE[0] <= f.aspect <= ASPECT_RANGE[1]:
        return UNKNOWN, 0.8
    if f.solidity < MIN_SOLIDITY or f.extent < MIN_EXTENT:
        return UNKNOWN, 0.7
    if f.bodies_per_s is not None and f.bodies_per_s > FAST_BODIES_S:
        return UNKNOWN, 0.8
    ex, tr = f.yellow, f.orange + WHITE_WEIGHT * f.white
    min_share = MIN_PAINT_PX / max(f.pixels, 1)
    ex, tr = (ex if ex >= min_share else 0.0), (tr if tr >= min_share else 0.0)
    if f.bodies_per_s is not None and f.bodies_per_s > EXCAVATOR_BODIES_S:
        ex, tr = 0.0, tr + ex * 0.7  # yellow and quick: a yellow haul truck, less surely
    scores = {"excavator": ex, "truck": tr}
    for cls, ev in f.template.items():
        scores[cls] = scores.get(cls, 0.0) + TEMPLATE_WEIGHT * ev
    ranked = sorted(scores.items(), key=lambda kv: -kv[1])
    (best, s1), s2 = ranked[0], (ranked[1][1] if len(ranked) > 1 else 0.0)
    if s1 < MIN_SCORE or s1 < MIN_RATIO * s2:
        return UNKNOWN, round(float(np.clip(1.0 - s1 / FULL_SCORE, 0.0, 1.0)), 3)
    conf = (s1 - s2) / s1 * min(1.0, s1 / FULL_SCORE)
    return best, round(float(np.clip(conf, 0.0, 1.0)), 3)
