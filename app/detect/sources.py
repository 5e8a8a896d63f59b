"""Where frames come from: a video file, an RTSP/HTTP stream, or a folder of images, read
with OpenCV; each frame with its capture time and, where a sidecar gives it, its PTZ."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff"}


@dataclass(frozen=True)
class Frame:
    """One picture and what is known about it."""

    index: int
    image: np.ndarray
    captured_at: datetime
    ptz: dict[str, float] | None = None
    name: str = ""


def _ptz(d: dict) -> dict[str, float]:  # type: ignore[type-arg]
    return {k: float(d[k]) for k in ("pan", "tilt", "zoom")}


def _sidecar(path: Path) -> dict | None:  # type: ignore[type-arg]
    """`frame.json` next to `frame.jpg`: {"pan", "tilt", "zoom", "captured_at"?}."""
    p = path.with_suffix(".json")
    return json.loads(p.read_text()) if p.exists() else None


def from_folder(folder: Path, start: datetime, fps: float) -> Iterator[Frame]:
    """Images in name order; time from the sidecar, else start + index / fps."""
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    for i, p in enumerate(files):
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            continue
        side = _sidecar(p) or {}
        when = (
            datetime.fromisoformat(side["captured_at"])
            if "captured_at" in side
            else start + timedelta(seconds=i / fps)
        )
        ptz = _ptz(side) if {"pan", "tilt", "zoom"} <= side.keys() else None
        yield Frame(i, img, when, ptz, p.name)


def from_capture(
    spec: str, start: datetime | None, reconnect_s: float | None = None
) -> Iterator[Frame]:
    """A video file or stream through cv2.VideoCapture. Files: time from start + position;
    streams (no start given): the wall clock at reading. With `reconnect_s`, a stream that
    fails or ends is opened again after that many seconds (doubling up to a minute)."""
    i = 0
    delay = reconnect_s or 0.0
    while True:
        cap = cv2.VideoCapture(spec)
        if not cap.isOpened():
            if reconnect_s is None:
                raise OSError(f"cannot open video source {spec!r}")
        else:
            fps = cap.get(cv2.CAP_PROP_FPS) or 10.0
            try:
                while True:
                    ok, img = cap.read()
                    if not ok:
                        break
                    when = start + timedelta(seconds=i / fps) if start else datetime.now(UTC)
                    yield Frame(i, img, when, None, f"{spec}#{i}")
                    i += 1
                    delay = reconnect_s or 0.0
            finally:
                cap.release()
        if reconnect_s is None:
            return
        time.sleep(delay)
        delay = min(60.0, max(delay * 2, 0.5))


def open_source(
    spec: str, start: datetime | None = None, fps: float = 1.0, reconnect_s: float = 2.0
) -> Iterator[Frame]:
    """Frames from a folder, a file or a stream URL (streams reconnect when they drop)."""
    p = Path(spec)
    if p.is_dir():
        return from_folder(p, start or datetime.now(UTC), fps)
    if not p.exists() and "://" not in spec:
        raise FileNotFoundError(f"no such file, folder or stream: {spec}")
    if p.exists():
        return from_capture(spec, start or datetime.now(UTC))
    return from_capture(spec, start, reconnect_s)
