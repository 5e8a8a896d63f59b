"""`pitwatch detect`: read frames, find equipment, post frames and detections."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import cv2

from app.detect.sources import open_source
from app.detect.uplink import Item, Uplink


@dataclass(frozen=True)
class Options:
    """What `pitwatch detect` was asked to do."""

    source: str
    server: str
    api_key: str
    camera_id: int
    backend: str = "motion"
    ptz: dict[str, float] | None = None
    ptz_track: tuple[dict[str, float], ...] = ()  # per video frame (JSON lines), last one holds
    weights: Path | None = None
    classes: tuple[str, ...] = ("excavator", "truck", "bulldozer")
    motion_class: str = "excavator"
    queue_dir: Path | None = None
    start: datetime | None = None
    fps: float = 1.0
    frame_interval_s: float = 1.0
    max_frames: int | None = None
    drain_timeout_s: float = 60.0


def _ptz_of(d: dict) -> dict[str, float]:  # type: ignore[type-arg]
    try:
        return {k: float(d[k]) for k in ("pan", "tilt", "zoom")}
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"a PTZ needs numeric pan, tilt and zoom: {d!r}") from exc


def parse_ptz_track(file: str | None) -> tuple[dict[str, float], ...]:
    """Per-frame PTZ from a JSON-lines file (line i is frame i)."""
    if not file or not file.endswith(".jsonl"):
        return ()
    lines = [ln for ln in Path(file).read_text().splitlines() if ln.strip()]
    return tuple(_ptz_of(json.loads(ln)) for ln in lines)


def parse_ptz(text: str | None, file: str | None) -> dict[str, float] | None:
    """PTZ from `pan,tilt,zoom` or a JSON file {"pan", "tilt", "zoom"}."""
    if file and not file.endswith(".jsonl"):
        return _ptz_of(json.loads(Path(file).read_text()))
    if text:
        parts = [float(x) for x in text.split(",")]
        if len(parts) != 3:
            raise ValueError("--ptz wants pan,tilt,zoom")
        return dict(zip(("pan", "tilt", "zoom"), parts, strict=True))
    return None


def _backend(o: Options):  # type: ignore[no-untyped-def]
    if o.backend == "motion":
        from app.detect.motion import MotionDetector

        return MotionDetector()
    from app.detect.onnx_backend import OnnxDetector

    if o.weights is None:
        raise ValueError("--backend onnx needs --weights PATH")
    return OnnxDetector(o.weights, list(o.classes))


def run(o: Options, log=print) -> Uplink:  # type: ignore[no-untyped-def]
    """Process the whole source; returns the uplink (its stats and what is still queued)."""
    det = _backend(o)
    up = Uplink(o.server, o.api_key, o.queue_dir, keep_results=True)
    try:
        _loop(o, det, up)
    except KeyboardInterrupt:
        log("interrupted: delivering what is queued", file=sys.stderr)
    return _drain(o, up, log)


def _loop(o: Options, det, up: Uplink) -> None:  # type: ignore[no-untyped-def]
    """Detect and send, frame by frame."""
    last_ptz: dict[str, float] | None = None
    last_frame_at: datetime | None = None
    for n, f in enumerate(open_source(o.source, o.start, o.fps), start=1):
        track = o.ptz_track[min(f.index, len(o.ptz_track) - 1)] if o.ptz_track else None
        ptz = f.ptz or track or o.ptz
        if ptz is None:
            raise ValueError(f"no PTZ for {f.name}: give --ptz, --ptz-file or a sidecar JSON")
        if last_ptz is not None and ptz != last_ptz:
            det.reset()  # the camera moved: background and tracks start again
        last_ptz = ptz
        found = det.detect(f.image)
        objects = [
            {
                "class": b.cls or o.motion_class,
                "bbox": [round(x, 2) for x in b.bbox],
                "track_id": b.track_id,
                **({"confidence": round(b.confidence, 3)} if b.confidence is not None else {}),
            }
            for b in found
        ]
        jpeg = None
        if objects and (
            last_frame_at is None
            or (f.captured_at - last_frame_at).total_seconds() >= o.frame_interval_s
        ):
            jpeg = cv2.imencode(".jpg", f.image, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()
            last_frame_at = f.captured_at
        if objects:
            up.send(Item(o.camera_id, f.captured_at.isoformat(), ptz, objects, jpeg))
        else:
            up.flush()
        up.stats.read = n
        if o.max_frames and n >= o.max_frames:
            break


def _drain(o: Options, up: Uplink, log) -> Uplink:  # type: ignore[no-untyped-def]
    """Deliver what is left (for up to drain_timeout_s) and report."""
    end = time.monotonic() + o.drain_timeout_s
    while not up.flush() and time.monotonic() < end:
        time.sleep(min(1.0, max(0.0, up.retry_at - time.monotonic())))
    left = up.pending()
    log(
        f"{up.stats.read} frames read, {up.stats.sent} detections and "
        f"{up.stats.frames} frames posted, {up.stats.rejected} refused, "
        f"{up.stats.retries} retries, {left} still queued"
        + (f" in {o.queue_dir}" if left and o.queue_dir else ""),
        file=sys.stderr,
    )
    if left and up.last_error:
        log(f"last error: {up.last_error}", file=sys.stderr)
    return up
