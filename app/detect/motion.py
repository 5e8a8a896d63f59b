"""Classical moving-equipment detection: background subtraction (MOG2), morphological
opening and closing, contours filtered by area and aspect, and centroid tracking."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class Box:
    """A detected object: pixel box [x1, y1, x2, y2] and its track."""

    bbox: tuple[float, float, float, float]
    track_id: str
    area: float


@dataclass
class CentroidTracker:
    """Greedy nearest-centroid matching; a track is dropped after `max_missed` frames."""

    max_distance_px: float = 60.0
    max_missed: int = 10
    next_id: int = 1
    tracks: dict[int, tuple[float, float, int]] = field(default_factory=dict)  # id: cx, cy, missed

    def update(self, centres: list[tuple[float, float]]) -> list[int]:
        """Track ids for these centres (new ids for unmatched ones)."""
        ids = [-1] * len(centres)
        pairs = sorted(
            (np.hypot(cx - tx, cy - ty), i, tid)
            for i, (cx, cy) in enumerate(centres)
            for tid, (tx, ty, _) in self.tracks.items()
        )
        used: set[int] = set()
        for d, i, tid in pairs:
            if d > self.max_distance_px or ids[i] != -1 or tid in used:
                continue
            ids[i] = tid
            used.add(tid)
        for tid in list(self.tracks):
            if tid not in used:
                x, y, missed = self.tracks[tid]
                if missed + 1 > self.max_missed:
                    del self.tracks[tid]
                else:
                    self.tracks[tid] = (x, y, missed + 1)
        for i, (cx, cy) in enumerate(centres):
            if ids[i] == -1:
                ids[i] = self.next_id
                self.next_id += 1
            self.tracks[ids[i]] = (cx, cy, 0)
        return ids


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
        return [Box(b, f"m{i}", a) for (b, a), i in zip(boxes, ids, strict=True)]
