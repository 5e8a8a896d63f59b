"""Classical moving-equipment detection: background subtraction (MOG2), morphological
opening and closing, contours filtered by area and aspect, centroid tracking, and (with a
classifier) each blob's class from its colour, shape, speed and templates."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

from app.detect.tracking import Box, CentroidTracker

if TYPE_CHECKING:
    from app.detect.classify import BlobClassifier

# a track's image speed is its displacement over at least this long (s): per-frame steps
# would read centroid jitter as a speed growing with the frame rate
SPEED_WINDOW_S = 1.0


@dataclass
class MotionDetector:
    """Moving blobs in a fixed camera's picture."""

    min_area_px: float = 40.0
    max_area_px: float = 50_000.0
    min_aspect: float = 0.3  # width / height
    max_aspect: float = 6.0
    warmup_frames: int = 15
    history: int = 300
    var_threshold: float = 50.0  # high enough to ignore JPEG ringing around edges
    # after warm-up the background is learnt slowly, so a slow machine is not absorbed
    learning_rate: float = 0.0005
    open_px: int = 3
    close_px: int = 7
    tracker: CentroidTracker = field(default_factory=CentroidTracker)
    frames: int = 0
    classifier: BlobClassifier | None = None  # None: boxes carry no class
    last_mask: np.ndarray | None = None  # the newest frame's cleaned foreground
    # per track: its recent (time s, centre x, y), back to the newest >= SPEED_WINDOW_S
    # old, and its last image speed (px/s)
    motion: dict[int, tuple[deque[tuple[float, float, float]], float | None]] = field(
        default_factory=dict
    )

    def __post_init__(self) -> None:
        self.bg = cv2.createBackgroundSubtractorMOG2(
            history=self.history, varThreshold=self.var_threshold, detectShadows=False
        )
        self.k_open = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.open_px, self.open_px))
        self.k_close = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.close_px, self.close_px))

    def reset(self) -> None:
        """Forget the background (the camera moved to another PTZ)."""
        self.__post_init__()
        self.frames = 0
        self.tracker = CentroidTracker(self.tracker.max_distance_px, self.tracker.max_missed)
        self.motion = {}
        self.last_mask = None

    def mask(self, image: np.ndarray) -> np.ndarray:
        """The cleaned foreground mask of a frame (and learn the background from it)."""
        rate = -1.0 if self.frames < self.warmup_frames else self.learning_rate
        fg = self.bg.apply(image, learningRate=rate)
        fg = cv2.threshold(fg, 127, 255, cv2.THRESH_BINARY)[1]
        fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, self.k_open)
        return cv2.morphologyEx(fg, cv2.MORPH_CLOSE, self.k_close)

    def _speed(self, tid: int, cx: float, cy: float, t_s: float) -> float | None:
        """The track's image speed (px/s): its displacement since its position about
        SPEED_WINDOW_S ago over the time elapsed (None: not seen that long yet)."""
        hist, speed = self.motion.get(tid) or (deque(), None)
        if not hist or t_s > hist[-1][0]:
            hist.append((t_s, cx, cy))
        while len(hist) > 1 and t_s - hist[1][0] >= SPEED_WINDOW_S:
            hist.popleft()
        t0, x0, y0 = hist[0]
        if t_s - t0 >= SPEED_WINDOW_S:
            speed = float(np.hypot(cx - x0, cy - y0)) / (t_s - t0)
        self.motion[tid] = (hist, speed)
        return speed

    def detect(self, image: np.ndarray, t_s: float | None = None) -> list[Box]:
        """Moving objects in this frame (none while the background is being learnt);
        `t_s` the frame's time in seconds (None: one frame a second)."""
        fg = self.mask(image)
        self.last_mask = fg
        self.frames += 1
        t = float(self.frames) if t_s is None else float(t_s)
        if self.frames <= self.warmup_frames:
            return []
        contours, _ = cv2.findContours(fg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        boxes = []
        for c in contours:
            area = cv2.contourArea(c)
            x, y, w, h = cv2.boundingRect(c)
            if not self.min_area_px <= area <= self.max_area_px:
                continue
            if not self.min_aspect <= w / max(h, 1) <= self.max_aspect:
                continue
            # the centres of the blob's outermost pixels: its lowest row is where it meets
            # the ground
            boxes.append(((float(x), float(y), float(x + w - 1), float(y + h - 1)), area))
        centres = [((b[0] + b[2]) / 2, (b[1] + b[3]) / 2) for b, _ in boxes]
        ids = self.tracker.update(centres)
        for tid in set(self.motion) - set(self.tracker.tracks):
            del self.motion[tid]
        out = []
        for (b, _), i, (cx, cy) in zip(boxes, ids, centres, strict=True):
            speed = self._speed(i, cx, cy, t)
            if self.classifier is None:
                out.append(Box(b, f"m{i}"))
                continue
            cls, conf = self.classifier.classify(image, fg, b, speed)
            out.append(Box(b, f"m{i}", cls, conf))
        return out
