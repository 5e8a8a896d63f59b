"""Live video: one relay per camera and process, open only while someone watches.

A camera's relay starts with its first viewer: a thread opens the live source
(app/services/live_sources.py) and keeps the latest picture, within the camera's width,
frame-rate and bit-rate caps (app/services/live_caps.py).

Each viewer (an asyncio task writing an MJPEG response) is woken on every new picture and
sends the newest one: a slow viewer skips pictures, nothing queues. When the last viewer
leaves, the source stays open `live_grace_s` (unprocessed), then it is closed. A source that
fails is reopened with a backoff (0.5 s doubling to 10 s) while viewers remain; its error is
the relay's `error` until a picture arrives again.

A picture's PTZ is the source's `X-PTZ` (mapped to native degrees by the active calibration
when it is in another space), else the camera's latest stored frame's. Every API process
has its own relays: a camera watched through two processes is opened twice.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy.orm import Session

from app.db.lookup import get_or_404
from app.db.models import Camera, redact_url
from app.errors import ConflictError
from app.services.live_caps import Caps, LiveConfig
from app.services.live_ptz import PtzLookup
from app.services.live_sources import SourceError, SourcePart, open_source

BACKOFF_S, BACKOFF_MAX_S = 0.5, 10.0
FRESH_S = 2.0  # a new viewer is sent the latest picture at once if it is this recent
STATS_S = 3.0  # the window of the fps and kbps figures
log = logging.getLogger("pitwatch.live")


@dataclass(frozen=True)
class LiveFrame:
    """A picture as the viewers get it."""

    seq: int
    jpeg: bytes
    captured_at: datetime
    ptz: dict[str, float] | None  # native pan, tilt, zoom
    width: int
    height: int
    received: float  # time.monotonic() of its arrival from the source


class LiveLimitError(Exception):
    """Too many live viewers (per process: 503, per principal: 429)."""

    def __init__(self, detail: str, status: int) -> None:
        super().__init__(detail)
        self.detail, self.status = detail, status


def camera_config(session: Session, camera_id: int, max_bytes: int, max_pixels: int) -> LiveConfig:
    """The camera's live source and caps; 404 for no camera, 409 when it has no live source."""
    cam = get_or_404(session, Camera, camera_id, "camera")
    if not cam.live_url:
        raise ConflictError(
            f"camera {camera_id} has no live source: an admin sets its live_url "
            f"(PUT /api/v1/cameras/{camera_id})"
        )
    return LiveConfig(
        cam.live_url, cam.live_max_fps, cam.live_max_width, cam.live_max_kbps, max_bytes, max_pixels
    )


def camera_source(session: Session, camera_id: int) -> str | None:
    """The camera's live source without its credentials (None: none); 404 for no camera."""
    return redact_url(get_or_404(session, Camera, camera_id, "camera").live_url)


@dataclass(eq=False)
class Viewer:
    """One open live response: its owner and its wake-up on the response's event loop."""

    relay: Relay
    owner: str
    loop: asyncio.AbstractEventLoop
    wake: asyncio.Event = field(default_factory=asyncio.Event)

    def notify(self) -> None:
        """Wake the response (from any thread)."""
        with contextlib.suppress(RuntimeError):  # its loop is closed
            self.loop.call_soon_threadsafe(self.wake.set)

    async def wait(self, timeout_s: float) -> bool:
        """Until something new (True) or the timeout (False)."""
        try:
            async with asyncio.timeout(timeout_s):
                await self.wake.wait()
        except TimeoutError:
            return False
        self.wake.clear()
        return True

    def state(self) -> tuple[LiveFrame | None, str | None, int]:
        """The relay's latest picture, its error and the error's number."""
        r = self.relay
        return r.latest, r.error, r.error_seq


class Relay:
    """A camera's source, read in a thread while the camera has viewers (and a grace after)."""

    def __init__(
        self, hub: LiveHub, camera_id: int, config: LiveConfig, ptz: PtzLookup, grace_s: float
    ) -> None:
        self.hub, self.camera_id, self.config, self.ptz = hub, camera_id, config, ptz
        self.grace_s = grace_s
        self.viewers: set[Viewer] = set()
        self.idle_since = time.monotonic()
        self.latest: LiveFrame | None = None
        self.error: str | None = None
        self.error_seq = 0
        self.connected = False
        self.caps = Caps(config.max_kbps)
        self._sent: deque[tuple[float, int]] = deque()
        self._thread = threading.Thread(target=self._run, name=f"live-{camera_id}", daemon=True)

    def start(self) -> None:
        """Start reading the source."""
        self._thread.start()

    def _run(self) -> None:
        """Open, read, reopen with a backoff, until the relay is retired."""
        backoff = BACKOFF_S
        while not self.hub.retire(self):
            url = self.config.url
            try:
                with contextlib.closing(open_source(url, self.config.max_bytes)) as source:
                    for part in source:
                        self.connected = True
                        backoff = BACKOFF_S
                        self._on_part(part)
                        if self.config.url != url or self.hub.retire(self):
                            break
            except SourceError as exc:
                self._fail(exc.message)
            except Exception:
                log.exception("live: camera %s source failed", self.camera_id)
                self._fail("the live source could not be read")
            self.connected = False
            end = time.monotonic() + backoff
            while time.monotonic() < end and not self.hub.retire(self):
                time.sleep(min(0.2, max(0.0, end - time.monotonic())))
            backoff = min(BACKOFF_MAX_S, backoff * 2)

    def _fail(self, message: str) -> None:
        """Tell the viewers the source failed."""
        with self.hub.lock:
            if message == self.error:
                return  # told once per failure, not once per attempt
            self.error, self.error_seq = message, self.error_seq + 1
            viewers = list(self.viewers)
        for v in viewers:
            v.notify()

    def _on_part(self, part: SourcePart) -> None:
        """A picture from the source: through the caps to the viewers, or dropped."""
        if not self.caps.admit(part.received, self.config) or not self.viewers:
            return
        got = self.caps.encode(part, self.config)
        if isinstance(got, str):
            self._fail(got)
        if not isinstance(got, tuple):
            return
        jpeg, w, h = got
        self.caps.spend(len(jpeg))
        ptz = self.ptz.native(part.ptz) if part.ptz else self.ptz.stored()
        with self.hub.lock:
            seq = (self.latest.seq if self.latest else 0) + 1
            self.latest = LiveFrame(seq, jpeg, part.captured_at, ptz, w, h, part.received)
            self.error = None
            self._sent.append((part.received, len(jpeg)))
            while self._sent and self._sent[0][0] < part.received - STATS_S:
                self._sent.popleft()
            viewers = list(self.viewers)
        for v in viewers:
            v.notify()

    def stats(self) -> dict[str, Any]:
        """Viewers, state and the recent rate sent (call with the hub's lock held)."""
        now = time.monotonic()
        sent = [(t, n) for t, n in self._sent if t >= now - STATS_S]
        f = self.latest
        return {
            "viewers": len(self.viewers),
            "running": True,
            "connected": self.connected,
            "fps": round(len(sent) / STATS_S, 2),
            "kbps": round(sum(n for _, n in sent) * 8 / 1000 / STATS_S, 1),
            "width": f.width if f else None,
            "height": f.height if f else None,
            "quality": self.caps.quality,
            "last_frame_at": f.captured_at if f else None,
            "error": self.error,
        }


class LiveHub:
    """This process's relays and their viewers."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self._relays: dict[int, Relay] = {}

    def subscribe(
        self,
        camera_id: int,
        config: LiveConfig,
        owner: str,
        ptz: PtzLookup,
        limits: tuple[int, int],
        grace_s: float,
    ) -> Viewer:
        """A viewer of the camera on the calling event loop, within (per process, per
        owner) limits; the camera's relay is started if it is not running."""
        loop = asyncio.get_running_loop()
        max_total, max_per_owner = limits
        with self.lock:
            everyone = [v for r in self._relays.values() for v in r.viewers]
            if len(everyone) >= max_total:
                raise LiveLimitError(f"this server has {max_total} live video viewers", 503)
            mine = sum(1 for v in everyone if v.owner == owner)
            if mine >= max_per_owner:
                raise LiveLimitError(
                    f"you have {mine} live videos open, the most allowed per user or key;"
                    " close one (another tab or client)",
                    429,
                )
            relay = self._relays.get(camera_id)
            fresh = relay is None
            if relay is None:
                relay = self._relays[camera_id] = Relay(self, camera_id, config, ptz, grace_s)
            else:
                relay.config, relay.grace_s = config, grace_s
            viewer = Viewer(relay, owner, loop)
            relay.viewers.add(viewer)
            f = relay.latest
            if relay.error or (f is not None and time.monotonic() - f.received < FRESH_S):
                viewer.wake.set()
        if fresh:
            relay.start()
        return viewer

    def unsubscribe(self, viewer: Viewer) -> None:
        """A viewer left (its relay's grace period starts when it was the last)."""
        with self.lock:
            r = viewer.relay
            if viewer in r.viewers:
                r.viewers.discard(viewer)
                if not r.viewers:
                    r.idle_since = time.monotonic()

    def retire(self, relay: Relay) -> bool:
        """Whether the relay is to stop (no viewer for its grace period); it is then
        forgotten, so that the next viewer starts a new one."""
        with self.lock:
            if self._relays.get(relay.camera_id) is not relay:
                return True
            if relay.viewers or time.monotonic() - relay.idle_since < relay.grace_s:
                return False
            del self._relays[relay.camera_id]
            return True

    def status(self, camera_id: int) -> dict[str, Any]:
        """The camera's relay in this process: viewers, state, recent rate."""
        with self.lock:
            r = self._relays.get(camera_id)
            if r is not None:
                return r.stats()
        return {
            "viewers": 0,
            "running": False,
            "connected": False,
            "fps": 0.0,
            "kbps": 0.0,
            "width": None,
            "height": None,
            "quality": None,
            "last_frame_at": None,
            "error": None,
        }


hub = LiveHub()
