"""Classical moving-equipment detection: background subtraction (MOG2), morphological
opening and closing, contours filtered by area and aspect, and centroid tracking."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from app.detect.tracking import Box, CentroidTracker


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

    def mask(self, image: np.ndarray) -> np.ndarray:
        """The cleaned foreground mask of a frame (and learn the background from it)."""
        rate = -1.0 if self.frames < self.warmup_frames else self.learning_rate
        fg = self.bg.apply(image, learningRate=rate)
        fg = cv2.threshold(fg, 127, 255, cv2.THRESH_BINARY)[1]
        fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, self.k_open)
        return cv2.morphologyEx(fg, cv2.MORPH_CLOSE, self.k_close)

    def detect(self, image: np.ndarray) -> list[Box]:
        """Moving objects in this frame (none while the background is being learnt)."""
        fg = self.mask(image)
        self.frames += 1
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
        ids = self.tracker.update([((b[0] + b[2]) / 2, (b[1] + b[3]) / 2) for b, _ in boxes])
        return [Box(b, f"m{i}") for (b, _), i in zip(boxes, ids, strict=True)]
