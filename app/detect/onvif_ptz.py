"""PTZ read from (and sent to) the camera over ONVIF, with onvif-zeep-async.

A synchronous facade: `OnvifPtz.connect("http://HOST[:PORT]", user, password)` runs the
async client on a private event loop in a daemon thread. The device service is at
/onvif/device_service; the client reads the camera's clock first (GetSystemDateAndTime,
unauthenticated) so its WS-Security timestamps match a camera whose clock is off, finds the
media and PTZ services (GetServices, else GetCapabilities) and the first media profile with a
PTZ configuration. Every failure becomes `OnvifError` with a readable message.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, TypeVar
from urllib.parse import urlsplit

T = TypeVar("T")
PTZ_NS = "http://www.onvif.org/ver20/ptz/wsdl"
GENERIC_PT = "http://www.onvif.org/ver10/tptz/PanTiltSpaces/PositionGenericSpace"
GENERIC_ZOOM = "http://www.onvif.org/ver10/tptz/ZoomSpaces/PositionGenericSpace"


class OnvifError(RuntimeError):
    """The camera could not be reached, refused us, or has no usable PTZ."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


@dataclass(frozen=True)
class PtzStatus:
    """One GetStatus: the position as the camera reports it, and whether it moves."""

    pan: float
    tilt: float
    zoom: float
    moving: bool
    utc_time: datetime | None


@dataclass(frozen=True)
class DeclaredSpaces:
    """The absolute position spaces the camera declares, with their ranges."""

    pan_range: tuple[float, float]
    tilt_range: tuple[float, float]
    zoom_range: tuple[float, float]
    pan_tilt_space: str
    zoom_space: str


def import_onvif() -> Any:
    """Import `onvif` without letting it configure the root logger."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        import onvif
    except ImportError as exc:  # pragma: no cover - the extra is not installed
        raise OnvifError("--onvif needs onvif-zeep-async: pip install 'pitwatch[onvif]'") from exc
    if not handlers and root.handlers:  # onvif.client calls logging.basicConfig()
        for h in root.handlers[len(handlers) :]:
            root.removeHandler(h)
        root.setLevel(level)
    return onvif


def _chain(exc: BaseException) -> list[BaseException]:
    out: list[BaseException] = []
    e: BaseException | None = exc
    while e is not None and e not in out:
        out.append(e)
        e = e.__cause__ or e.__context__
    return out


def _explain(exc: BaseException, url: str, user: str, timeout_s: float) -> OnvifError:
    """A readable OnvifError for whatever the library raised."""
    import aiohttp
    import zeep.exceptions

    for e in _chain(exc):
        if isinstance(e, zeep.exceptions.Fault):
            subs = [getattr(s, "localname", str(s)) for s in (e.subcodes or [])]
            text = f"{e.message or ''} {' '.join(subs)}"
            if "NotAuthorized" in subs or "not authori" in text.lower():
                why = text.strip()
                return OnvifError(
                    f"the ONVIF camera at {url} refused user {user!r}: not authorised ({why})"
                )
            return OnvifError(f"the ONVIF camera at {url} answered a fault: {text.strip()}")
        if isinstance(e, zeep.exceptions.TransportError):
            if e.status_code in (401, 403):
                return OnvifError(
                    f"the ONVIF camera at {url} refused user {user!r}: not authorised "
                    f"(HTTP {e.status_code})"
                )
            return OnvifError(f"the ONVIF camera at {url} answered HTTP {e.status_code}")
        if isinstance(e, asyncio.TimeoutError | TimeoutError):
            return OnvifError(f"the ONVIF camera at {url} did not answer within {timeout_s:g} s")
        if isinstance(e, aiohttp.ClientError | OSError):
            return OnvifError(f"cannot reach the ONVIF camera at {url}: {e}")
    return OnvifError(f"ONVIF camera at {url}: {exc}")


def _first(items: Any) -> Any:
    return items[0] if items else None


def _range(r: Any) -> tuple[float, float]:
    return (float(r.Min), float(r.Max))


class OnvifPtz:
    """A connected camera's PTZ (make one with `OnvifPtz.connect`)."""

    def __init__(self, url: str, user: str, timeout_s: float) -> None:
        self.url, self.user, self.timeout_s = url, user, timeout_s
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        self._cam: Any = None
        self._ptz: Any = None
        self.profile_token = ""
        self.config_token = ""
        self.node_token = ""
        self._spaces: DeclaredSpaces | None = None

    def _run(self, make: Callable[[], Awaitable[T]], timeout_s: float | None = None) -> T:
        """Run a coroutine on the private loop, with a timeout; errors become OnvifError."""
        limit = timeout_s or self.timeout_s

        async def guarded() -> T:
            return await asyncio.wait_for(make(), limit)

        fut = asyncio.run_coroutine_threadsafe(guarded(), self._loop)
        try:
            return fut.result(limit + 5)
        except OnvifError:
            raise
        except Exception as exc:
            fut.cancel()
            raise _explain(exc, self.url, self.user, limit) from exc

    @classmethod
    def connect(cls, url: str, user: str, password: str, timeout_s: float = 5.0) -> OnvifPtz:
        """Connect to the camera at http://HOST[:PORT] and find its PTZ profile."""
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise OnvifError(f"an ONVIF camera URL is http://HOST[:PORT], not {url!r}")
        port = parts.port or (443 if parts.scheme == "https" else 80)
        host = parts.hostname if parts.scheme == "http" else f"https://{parts.hostname}"
        onvif = import_onvif()
        ptz = cls(url, user, timeout_s)

        async def setup() -> None:
            ptz._cam = onvif.ONVIFCamera(
                host, port, user or None, password or None, adjust_time=True, no_cache=True
            )
            await ptz._cam.update_xaddrs()
            if PTZ_NS not in ptz._cam.xaddrs:
                raise OnvifError(f"the ONVIF camera at {url} has no PTZ service")
            media = await ptz._cam.create_media_service()
            profiles = await media.GetProfiles()
            prof = next((p for p in profiles or [] if p.PTZConfiguration is not None), None)
            if prof is None:
                raise OnvifError(f"the ONVIF camera at {url} has no media profile with a PTZ")
            ptz.profile_token = prof.token
            ptz.config_token = prof.PTZConfiguration.token
            ptz.node_token = prof.PTZConfiguration.NodeToken
            ptz._ptz = await ptz._cam.create_ptz_service()

        try:
            ptz._run(setup, timeout_s * 4)  # a few round trips
        except OnvifError:
            ptz.close()
            raise
        return ptz

    def status(self) -> PtzStatus:
        """GetStatus: the reported position, MOVING or not, the camera's UTC time."""

        async def get() -> PtzStatus:
            s = await self._ptz.GetStatus({"ProfileToken": self.profile_token})
            pos = s.Position
            if pos is None or pos.PanTilt is None:
                raise OnvifError(f"the ONVIF camera at {self.url} reports no PTZ position")
            zoom = float(pos.Zoom.x) if pos.Zoom is not None else 0.0
            ms = s.MoveStatus
            moving = ms is not None and "MOVING" in (str(ms.PanTilt), str(ms.Zoom))
            utc = s.UtcTime if isinstance(s.UtcTime, datetime) else None
            return PtzStatus(float(pos.PanTilt.x), float(pos.PanTilt.y), zoom, moving, utc)

        return self._run(get)

    def spaces(self) -> DeclaredSpaces:
        """The declared absolute spaces (GetConfigurationOptions, else GetNode)."""
        if self._spaces is None:

            async def get() -> DeclaredSpaces:
                opts = await self._ptz.GetConfigurationOptions(
                    {"ConfigurationToken": self.config_token}
                )
                sp = opts.Spaces if opts is not None else None
                if sp is None or not sp.AbsolutePanTiltPositionSpace:
                    node = await self._ptz.GetNode({"NodeToken": self.node_token})
                    sp = node.SupportedPTZSpaces
                pts, zs = sp.AbsolutePanTiltPositionSpace, sp.AbsoluteZoomPositionSpace
                pt = next((s for s in pts if s.URI == GENERIC_PT), _first(pts))
                z = next((s for s in zs or [] if s.URI == GENERIC_ZOOM), _first(zs))
                if pt is None:
                    raise OnvifError(f"the ONVIF camera at {self.url} has no absolute PTZ space")
                return DeclaredSpaces(
                    _range(pt.XRange),
                    _range(pt.YRange),
                    _range(z.XRange) if z is not None else (0.0, 1.0),
                    str(pt.URI),
                    str(z.URI) if z is not None else GENERIC_ZOOM,
                )

            self._spaces = self._run(get)
        return self._spaces

    def absolute_move(self, pan: float, tilt: float, zoom: float) -> None:
        """AbsoluteMove to a reported position in the declared spaces."""
        sp = self.spaces()
        req = {
            "ProfileToken": self.profile_token,
            "Position": {
                "PanTilt": {"x": pan, "y": tilt, "space": sp.pan_tilt_space},
                "Zoom": {"x": zoom, "space": sp.zoom_space},
            },
        }
        self._run(lambda: self._ptz.AbsoluteMove(req))

    def continuous_move(
        self, vpan: float, vtilt: float, vzoom: float, timeout_s: float | None = None
    ) -> None:
        """ContinuousMove at generic velocities (-1..1), for `timeout_s` if given."""
        req: dict[str, Any] = {
            "ProfileToken": self.profile_token,
            "Velocity": {"PanTilt": {"x": vpan, "y": vtilt}, "Zoom": {"x": vzoom}},
        }
        if timeout_s is not None:
            req["Timeout"] = timedelta(seconds=timeout_s)
        self._run(lambda: self._ptz.ContinuousMove(req))

    def stop(self) -> None:
        """Stop pan, tilt and zoom."""
        req = {"ProfileToken": self.profile_token, "PanTilt": True, "Zoom": True}
        self._run(lambda: self._ptz.Stop(req))

    def close(self) -> None:
        """Close the client's connections and its event loop."""
        if self._loop.is_closed():
            return
        if self._cam is not None:
            cam, self._cam = self._cam, None
            with contextlib.suppress(Exception):  # closing is best effort
                asyncio.run_coroutine_threadsafe(cam.close(), self._loop).result(5)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)
        self._loop.close()

    def __enter__(self) -> OnvifPtz:
        """The client itself."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the client."""
        self.close()
