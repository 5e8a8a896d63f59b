"""The caps of a camera's live pictures (app/services/live.py): width, frame rate, bit rate.

- width: a picture wider than `max_width` is decoded at 1/2, 1/4 or 1/8 scale when it is
  that much wider (libjpeg's DCT scaling: cheaper than decoding it whole) and resized;
- frame rate: a token bucket lets at most `max_fps` pictures a second through;
- bit rate: a picture over its share of `max_kbps` (kbps / the frame rate sent: the lower of
  `max_fps` and the source's own, as observed) is encoded again at a lower
  JPEG quality (80 down to 30, at once for that picture); at the lowest quality a byte
  bucket (one second deep) drops pictures instead, so the frame rate falls.

A picture that already fits is sent as the source made it (not decoded at all).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import cv2
import numpy as np

from app.geo import images
from app.geo.errors import GeoError
from app.services.live_sources import SourcePart

QUALITY_MAX, QUALITY_MIN, QUALITY_STEP = 80, 30, 10
log = logging.getLogger("pitwatch.live")
FPS_BURST = 1.5  # frame tokens kept at most (a source's jitter does not halve the rate)


@dataclass(frozen=True)
class LiveConfig:
    """A camera's live source, its caps, and the largest picture accepted from it."""

    url: str
    max_fps: float
    max_width: int
    max_kbps: int
    max_bytes: int = 20 * 1_048_576
    max_pixels: int = 50_000_000


def _decode(jpeg: bytes, width: int, max_width: int) -> np.ndarray | None:
    """The JPEG decoded, at 1/2, 1/4 or 1/8 scale when it is that much wider than wanted."""
    factor = width / max_width
    flag = cv2.IMREAD_COLOR
    for k, f in (
        (8, cv2.IMREAD_REDUCED_COLOR_8),
        (4, cv2.IMREAD_REDUCED_COLOR_4),
        (2, cv2.IMREAD_REDUCED_COLOR_2),
    ):
        if factor >= k:
            flag = f
            break
    return cv2.imdecode(np.frombuffer(jpeg, np.uint8), flag)


def _fit(img: np.ndarray, max_width: int) -> np.ndarray:
    """The picture no wider than max_width."""
    h, w = img.shape[:2]
    if w <= max_width:
        return img
    size = (max_width, max(1, round(h * max_width / w)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


class Caps:
    """One relay's buckets and JPEG quality."""

    def __init__(self, max_kbps: int) -> None:
        self.quality = QUALITY_MAX
        self._frames = FPS_BURST
        self._bytes = max_kbps * 125.0
        self._t = time.monotonic()
        self._interval: float | None = None  # the source's time between pictures (smoothed)

    def admit(self, received: float, cfg: LiveConfig) -> bool:
        """Refill the buckets up to a picture's arrival; whether it may be sent."""
        dt, self._t = max(0.0, received - self._t), received
        if dt > 0:
            self._interval = dt if self._interval is None else 0.8 * self._interval + 0.2 * dt
        rate = cfg.max_kbps * 125.0  # bytes a second
        self._frames = min(FPS_BURST, self._frames + dt * cfg.max_fps)
        self._bytes = min(rate, self._bytes + dt * rate)
        return self._frames >= 1.0 and self._bytes >= 0

    def spend(self, size: int) -> None:
        """A picture of `size` bytes was sent."""
        self._frames -= 1.0
        self._bytes -= size

    def encode(self, part: SourcePart, cfg: LiveConfig) -> tuple[bytes, int, int] | str | None:
        """The picture as sent (JPEG, width, height); a reason when the source's picture is
        unusable; None when it could not be decoded."""
        fps = cfg.max_fps
        if self._interval:
            fps = max(0.05, min(fps, 1.0 / self._interval))
        budget = cfg.max_kbps * 125.0 / fps
        if part.jpeg is not None:
            try:
                head = images.read_header(part.jpeg, "live")
                images.check_pixels(head, cfg.max_pixels, "live")
            except GeoError as exc:
                log.info("live: unusable picture: %s", exc.message)
                return "unusable picture"
            if head.format != "jpeg":
                return "not a JPEG"
            fits = head.width <= cfg.max_width and len(part.jpeg) <= budget
            if fits and self.quality >= QUALITY_MAX:
                return part.jpeg, head.width, head.height
            img = _decode(part.jpeg, head.width, cfg.max_width)
        else:
            img = part.retrieve() if part.retrieve else None
        if img is None:
            return None
        img = _fit(img, cfg.max_width)
        data = b""
        for _ in range(3):  # over its share: a lower quality now, not only from the next
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
            if not ok:
                return None
            data = buf.tobytes()
            if len(data) <= budget or self.quality <= QUALITY_MIN:
                break
            self.quality = max(QUALITY_MIN, self.quality - QUALITY_STEP)
        if len(data) < 0.6 * budget:
            self.quality = min(QUALITY_MAX, self.quality + QUALITY_STEP // 2)
        return data, img.shape[1], img.shape[0]
