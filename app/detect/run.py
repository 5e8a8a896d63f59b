"""`pitwatch detect`: read frames, find equipment, post frames and detections."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2

from app.detect.assist import outgoing
from app.detect.sources import open_source
from app.detect.uplink import Item, Uplink

if TYPE_CHECKING:
    from app.detect.onvif_ptz import OnvifPtz, PtzStatus

# a reported position that changes by more than this (normalised units, about 0.2° of pan on
# a 360° head) between frames is a move, even when the camera does not say MOVING
POSITION_EPS = 1e-3
Log = Callable[..., None]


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
    motion_class: str = "excavator"  # what motion blobs are called with classify=False
    classify: bool = True  # motion: each blob's class from colour, shape, speed, templates
    templates_dir: Path | None = None  # grey silhouettes `<class>_*.png`
    server_templates: bool = True  # also the server's library (GET /api/v1/templates)
    drop_unknown: bool = False  # motion blobs classified unknown are not sent
    server_assist: bool = False  # learn the scale from the answers, drop metric noise
    queue_dir: Path | None = None
    start: datetime | None = None
    fps: float = 1.0
    frame_interval_s: float = 1.0
    max_frames: int | None = None
    drain_timeout_s: float = 60.0
    onvif_url: str | None = None  # read PTZ from the camera: http://HOST[:PORT]
    onvif_user: str = ""
    onvif_password: str = ""
    settle_s: float = 2.0  # no detections until the head has been still this long
    # a still frame at least this often with nothing detected, so the server's camera checks
    # (image health, pose drift) see a quiet or covered camera too; 0: only with detections
    still_every_s: float = 300.0
    # with --onvif: obey the server's "look there" moves and run the camera's patrol
    control: bool = True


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


def _backend(o: Options, log: Log = print):  # type: ignore[no-untyped-def]
    if o.backend == "motion":
        from app.detect.motion import MotionDetector

        if not o.classify:
            return MotionDetector()
        from app.detect import templates
        from app.detect.classify import BlobClassifier

        server = (o.server, o.api_key) if o.server_templates else None
        lib = templates.library(o.templates_dir, server, lambda m: log(m, file=sys.stderr))
        if lib:
            log(f"motion classifier: {len(lib)} templates", file=sys.stderr)
        return MotionDetector(classifier=BlobClassifier(lib))
    from app.detect.onnx_backend import OnnxDetector

    if o.weights is None:
        raise ValueError("--backend onnx needs --weights PATH")
    return OnnxDetector(o.weights, list(o.classes))


def keeps_answers(source: str) -> bool:
    """Whether the server's answers are kept (for --results): from a folder or a file,
    not from a live stream (they would grow without end)."""
    return Path(source).exists()


def run(o: Options, log: Log = print, clock: Callable[[], float] = time.monotonic) -> Uplink:
    """Process the whole source; returns the uplink (its stats and what is still queued).
    `clock` times the settling after a move (--onvif)."""
    det = _backend(o, log)
    cam = None
    if o.onvif_url:
        from app.detect.onvif_ptz import OnvifPtz

        cam = OnvifPtz.connect(o.onvif_url, o.onvif_user, o.onvif_password)
        sp = cam.spaces()
        log(
            f"ONVIF head at {o.onvif_url}: pan {sp.pan_range}, tilt {sp.tilt_range}, zoom "
            f"{sp.zoom_range} ({sp.pan_tilt_space}); the server maps these with the camera's "
            "calibration ptz_mapping (none stored: pan -180..180°, tilt -90..0°, zoom 1..30x; "
            "fit one with POST /cameras/{id}/calibrations/ptz-mapping)",
            file=sys.stderr,
        )
    book = None
    if o.server_assist:
        from app.detect.assist import ScaleBook

        book = ScaleBook(log)
    on_answer = (lambda it, ans: book.learn(it.ptz, it.objects, ans)) if book else None
    keep = keeps_answers(o.source)
    up = Uplink(o.server, o.api_key, o.queue_dir, keep_results=keep, on_answer=on_answer)
    control = None
    if cam is not None and o.control:
        from app.detect.control import Channel, Controller

        channel = Channel(o.server, o.api_key, o.camera_id)
        control = Controller(channel, OnvifHead(cam), clock=clock, log=log).start()
    try:
        head = _Head(cam, o.settle_s, clock, log) if cam else None
        _loop(o, det, up, head, control, book)
    except KeyboardInterrupt:
        log("interrupted: delivering what is queued", file=sys.stderr)
    finally:
        if control is not None:
            control.stop()
        if cam is not None:
            cam.close()
    return _drain(o, up, log)


class OnvifHead:
    """The head as the command channel drives it: AbsoluteMove in its ONVIF values."""

    def __init__(self, cam: OnvifPtz) -> None:
        self.cam = cam

    def goto(
        self, ptz: dict[str, float], raw: dict[str, float] | None, hold_s: float | None
    ) -> None:
        """Move the head to the command's ONVIF values."""
        if raw is None:
            raise ValueError("the command has no ONVIF values (its mapping cannot reach it)")
        self.cam.absolute_move(raw["pan"], raw["tilt"], raw["zoom"])

    def position(self, timeout_s: float = 20.0) -> dict[str, Any] | None:
        """The head's reading once it has stopped moving (or after `timeout_s`, flagged)."""
        end = time.monotonic() + timeout_s
        time.sleep(0.2)  # a head may report the old position for a moment after the move
        st = self.cam.status()
        while st.moving and time.monotonic() < end:
            time.sleep(0.2)
            st = self.cam.status()
        return {
            "pan": st.pan,
            "tilt": st.tilt,
            "zoom": st.zoom,
            "space": "onvif",
            "moving": st.moving,
        }


class _Head:
    """The camera's PTZ read over ONVIF once per frame, and whether it has settled."""

    def __init__(
        self, cam: OnvifPtz, settle_s: float, clock: Callable[[], float], log: Log
    ) -> None:
        self.cam, self.settle_s, self.clock, self.log = cam, settle_s, clock, log
        self.last_raw: tuple[float, float, float] | None = None
        self.moved_at: float | None = None
        self.failing = False

    def _moved(self, st: PtzStatus) -> bool:
        raw = (st.pan, st.tilt, st.zoom)
        last, self.last_raw = self.last_raw, raw
        if last is None:
            return False
        return max(abs(a - b) for a, b in zip(raw, last, strict=True)) > POSITION_EPS

    def read(self) -> dict[str, Any] | None:
        """The frame's PTZ (moving: not settled yet), or None while the camera is unreadable."""
        from app.detect.onvif_ptz import OnvifError

        try:
            st = self.cam.status()
        except OnvifError as exc:
            if not self.failing:
                self.log(f"PTZ unknown, sending nothing: {exc}", file=sys.stderr)
            self.failing = True
            self.moved_at = self.clock()  # it may have moved meanwhile
            return None
        if self.failing:
            self.log("PTZ readable again", file=sys.stderr)
            self.failing = False
        now = self.clock()
        if self._moved(st) or st.moving:
            self.moved_at = now
        settling = self.moved_at is not None and now - self.moved_at < self.settle_s
        return {
            "pan": st.pan,
            "tilt": st.tilt,
            "zoom": st.zoom,
            "space": "onvif",
            "moving": st.moving or settling,
        }


def _loop(
    o: Options,
    det: Any,
    up: Uplink,
    head: _Head | None = None,
    control: Any = None,
    book: Any = None,
) -> None:
    """Detect and send, frame by frame. With `head` (ONVIF), a frame taken while the head
    moves or settles gets no detections: it is posted flagged moving and the detector
    starts again. With `control`, the first settled frame after each commanded move is
    posted (the server sees the new pose). With `book` (--server-assist), blobs of a
    metric size no machine has are not sent."""
    timed = hasattr(det, "classifier")  # the motion backend times its tracks' speeds
    moved_at: float | None = None
    last_ptz: dict[str, Any] | None = None
    last_frame_at: datetime | None = None
    last_still_at: datetime | None = None
    for n, f in enumerate(open_source(o.source, o.start, o.fps), start=1):
        hold = False
        if head is not None:
            ptz = head.read()
            hold = ptz is None or bool(ptz["moving"])
            if hold:
                det.reset()
        else:
            track = o.ptz_track[min(f.index, len(o.ptz_track) - 1)] if o.ptz_track else None
            ptz = f.ptz or track or o.ptz
            if ptz is None:
                raise ValueError(f"no PTZ for {f.name}: give --ptz, --ptz-file or a sidecar JSON")
            if last_ptz is not None and ptz != last_ptz:
                det.reset()  # the camera moved: background and tracks start again
            last_ptz = ptz
        if control is not None and control.moved.is_set():
            control.moved.clear()
            moved_at = head.clock() if head is not None else None
        if hold:
            found = []
        elif timed:
            found = det.detect(f.image, f.captured_at.timestamp())
        else:
            found = det.detect(f.image)
        objects = outgoing(found, o.motion_class, o.drop_unknown, ptz, book, up.stats)
        jpeg = None
        still_due = (
            o.still_every_s > 0
            and not hold
            and (
                last_still_at is None
                or (f.captured_at - last_still_at).total_seconds() >= o.still_every_s
            )
        )
        # the first settled frame after a commanded move is posted whatever the interval
        settled = (
            moved_at is not None and not hold and head and head.clock() - moved_at >= o.settle_s
        )
        if settled:
            still_due = True
        if (
            ptz is not None
            and (objects or hold or still_due)
            and (
                settled
                or last_frame_at is None
                or (f.captured_at - last_frame_at).total_seconds() >= o.frame_interval_s
            )
        ):
            jpeg = cv2.imencode(".jpg", f.image, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()
            last_frame_at = f.captured_at
            if settled:
                moved_at = None
            if not hold:
                last_still_at = f.captured_at
        if ptz is not None and (objects or jpeg is not None):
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
        f"{up.stats.frames} frames posted, {up.stats.dropped} blobs not sent, "
        f"{up.stats.rejected} refused, "
        f"{up.stats.retries} retries, {left} still queued"
        + (f" in {o.queue_dir}" if left and o.queue_dir else ""),
        file=sys.stderr,
    )
    if left and up.last_error:
        log(f"last error: {up.last_error}", file=sys.stderr)
    return up
