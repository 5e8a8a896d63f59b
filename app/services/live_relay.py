"""A camera's relay (app/services/live.py): its source read in a thread, a watchdog thread
that retires it when unwatched and re-reads the camera, the latest picture through the caps."""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING, Any

from sqlalchemy.orm import Session, sessionmaker

from app.db.lookup import get_or_404
from app.db.models import Camera
from app.errors import ConflictError, NotFoundError
from app.services.live_caps import Caps, LiveConfig
from app.services.live_ptz import PtzLookup
from app.services.live_sources import SourceError, SourcePart, open_source

if TYPE_CHECKING:
    from app.services.live import LiveHub, Viewer

BACKOFF_S, BACKOFF_MAX_S = 0.5, 10.0
STATS_S = 3.0  # the window of the fps and kbps figures
HEALTHY_S = 10.0  # a connection this old has its backoff and told failure forgotten
WATCH_S = 0.5  # the watchdog looks at retirement this often
CONFIG_S = 3.0  # ... and re-reads the camera this often
GONE = "no live source"  # the camera was deleted or its live URL removed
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
        self.ended = False  # the camera or its live source is gone: viewers end
        self.caps = Caps(config.max_kbps)
        self._told: str | None = None  # the failure last told to the viewers
        self._stop = threading.Event()
        self._close: Callable[[], None] | None = None  # closes the source's connection
        self._sent: deque[tuple[float, int]] = deque()
        self._thread = threading.Thread(target=self._run, name=f"live-{camera_id}", daemon=True)
        self._watch = threading.Thread(
            target=self._watchdog, name=f"live-watch-{camera_id}", daemon=True
        )

    def start(self) -> None:
        """Start reading the source."""
        self._thread.start()
        self._watch.start()

    def _watchdog(self) -> None:
        """Retire the relay when unwatched and re-read the camera, whatever the source does."""
        checked = time.monotonic()
        while not self._stop.wait(WATCH_S):
            if self.hub.retire(self):
                self._halt()
                return
            if time.monotonic() - checked >= CONFIG_S:
                checked = time.monotonic()
                self._reread()

    def _halt(self) -> None:
        """Stop reading and close the source's connection now."""
        self._stop.set()
        self._hang_up()

    def _hang_up(self) -> None:
        """Close the source's connection (the reader reconnects unless stopped)."""
        close = self._close
        if close is not None:
            with contextlib.suppress(Exception):
                close()

    def _reread(self) -> None:
        """The camera's live source and caps from the database (kept when it is away)."""
        factory: sessionmaker[Session] = self.ptz.factory
        old = self.config
        try:
            with factory() as db:
                new = camera_config(db, self.camera_id, old.max_bytes, old.max_pixels)
        except (NotFoundError, ConflictError):
            with self.hub.lock:
                self.ended, self.error = True, GONE
                self.error_seq += 1
                viewers = list(self.viewers)
            self.hub.forget(self)
            self._halt()
            for v in viewers:
                v.notify()
            return
        except Exception:
            log.warning("live: camera %s not re-read", self.camera_id, exc_info=True)
            return
        self.config = new
        if new.url != old.url:
            self._hang_up()

    def _run(self) -> None:
        """Open, read, reopen with a backoff, until the relay is stopped."""
        backoff = BACKOFF_S
        while not self._stop.is_set():
            url = self.config.url
            opened = time.monotonic()

            def stop(url: str = url) -> bool:
                return self._stop.is_set() or self.config.url != url

            try:
                source = open_source(url, self.config.max_bytes, stop, self._on_open)
                with contextlib.closing(source):
                    for part in source:
                        self.connected = True
                        if time.monotonic() - opened >= HEALTHY_S:
                            backoff, self._told = BACKOFF_S, None
                        self._on_part(part)
                        if stop():
                            break
            except SourceError as exc:
                if not stop():
                    self._fail(exc.message)
            except Exception:
                if not stop():  # not an effect of closing it from the watchdog
                    log.exception("live: camera %s source failed", self.camera_id)
                    self._fail("protocol error")
            self._close = None
            self.connected = False
            if time.monotonic() - opened >= HEALTHY_S:
                backoff, self._told = BACKOFF_S, None
            if self.config.url != url:
                backoff = BACKOFF_S  # a new source: at once
                continue
            self._stop.wait(backoff)
            backoff = min(BACKOFF_MAX_S, backoff * 2)

    def _on_open(self, close: Callable[[], None]) -> None:
        """The source's connection is open: the watchdog may close it."""
        self._close = close
        if self._stop.is_set():
            self._hang_up()

    def _fail(self, message: str) -> None:
        """Tell the viewers the source failed (once per kind of failure)."""
        with self.hub.lock:
            self.error = message
            if message == self._told:
                return  # told once per failure, not once per attempt
            self._told = message
            self.error_seq += 1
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
            return
        if got is None:
            return
        jpeg, w, h = got
        self.caps.spend(len(jpeg))
        ptz = self.ptz.native(part.ptz) if part.ptz else self.ptz.stored()
        with self.hub.lock:
            seq = (self.latest.seq if self.latest else 0) + 1
            self.latest = LiveFrame(seq, jpeg, part.captured_at, ptz, w, h, part.received)
            self.error = None
            if self._told == GONE:
                self._told = None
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
