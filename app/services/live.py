"""Live video: one relay per camera and process, open only while someone watches.

A camera's relay starts with its first viewer: a thread opens the live source
(app/services/live_sources.py) and keeps the latest picture, within the camera's width,
frame-rate and bit-rate caps (app/services/live_caps.py).

Each viewer (an asyncio task writing an MJPEG response) is woken on every new picture and
sends the newest one: a slow viewer skips pictures, nothing queues. When the last viewer
leaves, the source stays open `live_grace_s` (unprocessed), then it is closed: a watchdog
thread checks this twice a second whatever the source sends (or does not), and closes the
source's connection itself. A source that fails is reopened with a backoff (0.5 s doubling to
10 s, back to 0.5 s only after a connection stayed healthy 10 s) while viewers remain; its
error (a fixed category) is the relay's `error` until a picture arrives again, told to the
viewers once per kind of failure.

The watchdog also re-reads the camera every CONFIG_S: new caps apply at once, a new live URL
reopens the source, and a camera deleted or without a live URL ends the relay (its viewers
get an error part and their responses end).

A picture's PTZ is the source's `X-PTZ` (mapped to native degrees by the active calibration
when it is in another space), else the camera's latest stored frame's while that is recent
and still (app/services/live_ptz.py). Every app has its own hub (`hub_of`): a camera watched
through two processes is opened twice. The relay itself: app/services/live_relay.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.orm import Session

from app.db.lookup import get_or_404
from app.db.models import Camera, redact_url
from app.services.live_caps import LiveConfig
from app.services.live_ptz import PtzLookup
from app.services.live_relay import LiveFrame, Relay, camera_config

__all__ = ["LiveFrame", "LiveHub", "LiveLimitError", "Viewer", "camera_config", "hub_of"]
FRESH_S = 2.0  # a new viewer is sent the latest picture at once if it is this recent


class LiveLimitError(Exception):
    """Too many live viewers (per process: 503, per principal: 429)."""

    def __init__(self, detail: str, status: int) -> None:
        super().__init__(detail)
        self.detail, self.status = detail, status


def fresh_s(config: LiveConfig) -> float:
    """How old the latest picture may be to be sent to a viewer who has not had it."""
    return max(FRESH_S, 2.0 / config.max_fps)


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

    def state(self) -> tuple[LiveFrame | None, str | None, int, bool]:
        """The relay's latest picture (None while the source fails or when it is stale),
        its error, the error's number, and whether the relay has ended."""
        r = self.relay
        with r.hub.lock:
            f, error, n, ended = r.latest, r.error, r.error_seq, r.ended
        if error or ended or (f and time.monotonic() - f.received >= fresh_s(r.config)):
            f = None
        return f, error, n, ended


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
            if relay.error or (f is not None and time.monotonic() - f.received < fresh_s(config)):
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

    def forget(self, relay: Relay) -> None:
        """The relay is ended: the next viewer starts a new one."""
        with self.lock:
            if self._relays.get(relay.camera_id) is relay:
                del self._relays[relay.camera_id]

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


_HUBS_LOCK = threading.Lock()


def hub_of(state: Any) -> LiveHub:
    """The hub of an app (kept on its `state`: two apps in a process share no relay)."""
    with _HUBS_LOCK:
        found = getattr(state, "live_hub", None)
        if found is None:
            found = state.live_hub = LiveHub()
        return found
