"""The frame on the map: a stored frame orthorectified onto the terrain as a PNG with its
Web Mercator bounds, cached per process (sampling maps per view, PNGs per frame)."""

from __future__ import annotations

import hashlib
import json
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from sqlalchemy.orm import Session

from app.db.frame_models import Frame
from app.db.models import Camera, Dem
from app.errors import ConflictError, InvalidError, NotFoundError, UnavailableError
from app.geo import images, ortho
from app.geo.errors import GeoError
from app.geo.overlay import footprint
from app.services import frames as frame_service
from app.services.calibrations import active_calibration
from app.services.cameras import get_camera
from app.services.views import View, camera_position, view_of

# zlib level 1: 1024² BGRA of the demo in ~35 ms and ~220 kB; level 6 took 2.3x as long
# for 30 % fewer bytes, level 0 is 18x larger (benchmarks/ortho.py measures it)
PNG_LEVEL = 1
MAP_CACHE_BYTES = 256 * 2**20
PNG_CACHE_BYTES = 64 * 2**20
# a cold 2048² sampling map costs about 3 s of CPU and 100 MB at its peak: at most this
# many are built at once per process; a request that gets no slot within BUILD_WAIT_S
# answers 503 with Retry-After (cached maps and PNGs need no slot)
BUILD_SLOTS = threading.BoundedSemaphore(2)
BUILD_WAIT_S = 1.0
BUILD_RETRY_S = 2


class ByteLRU:
    """A thread-safe least-recently-used cache bounded by the bytes of its values."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._items: OrderedDict[Hashable, tuple[Any, int]] = OrderedDict()
        self._total = 0
        self._lock = threading.Lock()
        self._building: dict[Hashable, threading.Lock] = {}

    @property
    def nbytes(self) -> int:
        """Bytes held."""
        return self._total

    def get(self, key: Hashable) -> Any | None:
        """The value, now the most recently used, or None."""
        with self._lock:
            item = self._items.get(key)
            if item is None:
                return None
            self._items.move_to_end(key)
            return item[0]

    def put(self, key: Hashable, value: Any, nbytes: int) -> None:
        """Keep a value (one larger than the whole cache is not kept)."""
        if nbytes > self.limit:
            return
        with self._lock:
            old = self._items.pop(key, None)
            self._total += nbytes - (old[1] if old else 0)
            self._items[key] = (value, nbytes)
            while self._total > self.limit:
                _, (_, dropped) = self._items.popitem(last=False)
                self._total -= dropped

    def once(self, key: Hashable, make: Callable[[], tuple[Any, int]]) -> tuple[Any, bool]:
        """The cached value or `make()`'s (value, bytes), built by one thread while the others
        asking for the same key wait for it; and whether it was cached."""
        got = self.get(key)
        if got is not None:
            return got, True
        with self._lock:
            lock = self._building.setdefault(key, threading.Lock())
        try:
            with lock:
                got = self.get(key)
                if got is not None:
                    return got, True
                value, nbytes = make()
                self.put(key, value, nbytes)
                return value, False
        finally:
            with self._lock:
                self._building.pop(key, None)

    def clear(self) -> None:
        """Forget everything."""
        with self._lock:
            self._items.clear()
            self._total = 0


MAPS = ByteLRU(MAP_CACHE_BYTES)
PNGS = ByteLRU(PNG_CACHE_BYTES)


@dataclass(frozen=True)
class Plan:
    """One ortho request resolved: the frame, the camera at its PTZ, the map extent, keys."""

    frame: Frame
    view: View
    extent: ortho.Extent
    map_key: tuple[Any, ...]
    png_key: tuple[Any, ...]

    @property
    def etag(self) -> str:
        """A strong validator of the PNG (frame, calibration, site, extent)."""
        return '"' + hashlib.sha256(repr(self.png_key).encode()).hexdigest()[:32] + '"'

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(south, west, north, east) degrees."""
        return self.extent.bounds()


def _frame(
    session: Session, camera_id: int, frame_id: str | None, max_future_s: float
) -> tuple[Camera, Frame]:
    """The camera and its frame (without an id its newest still one: a slewing head's
    picture is blurred and its PTZ uncertain); 404 for another camera's frame."""
    cam = get_camera(session, camera_id)
    if frame_id is None:
        return cam, frame_service.latest_frame(session, camera_id, max_future_s, still=True)
    f = frame_service.get_frame(session, frame_id)
    if f.camera_id != camera_id:
        raise NotFoundError(f"frame {frame_id} is not a frame of camera {camera_id}")
    return cam, f


def plan(
    session: Session,
    camera_id: int,
    frame_id: str | None,
    zoom: int | None,
    size: int | None,
    max_future_s: float,
) -> Plan:
    """Resolve a request (404 no such camera or frame, 409 no calibration, a PTZ the
    calibration cannot model, or a frame that sees no ground) without drawing anything."""
    cam, f = _frame(session, camera_id, frame_id, max_future_s)
    cal = active_calibration(session, camera_id)
    dem = session.get(Dem, cam.dem_id)
    if (f.width, f.height) != (cam.image_width, cam.image_height):
        raise ConflictError(
            f"frame {f.id} is {f.width}x{f.height} but camera {cam.id} is now "
            f"{cam.image_width}x{cam.image_height}"
        )
    try:
        v = view_of(session, cam, cal, dem, f.pan, f.tilt, f.zoom)
    except InvalidError as exc:
        raise ConflictError(f"frame {f.id}: {exc.message}") from exc
    try:
        ext = ortho.extent_for(footprint(v.site, v.model), zoom, size)
    except GeoError as exc:
        raise ConflictError(f"frame {f.id}: {exc.message}") from exc
    assert cal is not None  # view_of refuses a camera without one
    lat, lon, height = camera_position(cam, cal)
    site_key = (cam.id, lat, lon, height, cam.max_range_m, dem.sha256 if dem else None)
    # the version's content too: ids of deleted rows can come back
    model = json.dumps([cal.intrinsics, cal.mount], sort_keys=True)
    view_key = (cal.id, model, cal.refraction_k, cam.image_width, cam.image_height)
    map_key = (*site_key, *view_key, f.pan, f.tilt, f.zoom, *ext.key())
    return Plan(f, v, ext, map_key, (f.id, *map_key))


def _build_map(p: Plan) -> tuple[ortho.SamplingMap, int]:
    """The sampling map of a plan's view and extent, with its size, built in one of the
    process's build slots (503 when none is free soon)."""
    slots = BUILD_SLOTS  # the one acquired is the one released
    if not slots.acquire(timeout=BUILD_WAIT_S):
        raise UnavailableError(
            "the server is busy drawing other frames on the map; try again shortly",
            BUILD_RETRY_S,
        )
    try:
        smap = ortho.sampling_map(p.view.site, p.view.model, p.extent)
    finally:
        slots.release()
    return smap, smap.nbytes


def render(p: Plan) -> tuple[bytes, str]:
    """The plan's PNG (BGRA, transparent where not seen) and what the caches gave:
    "png" (the PNG was cached), "map" (the sampling map was), or "miss"."""

    def make() -> tuple[bytes, int]:
        nonlocal source
        smap, had_map = MAPS.once(p.map_key, lambda: _build_map(p))
        source = "map" if had_map else "miss"
        f = p.frame
        try:
            img = images.decode(f.jpeg, f.width * f.height, "file", ("jpeg",), cv2.IMREAD_COLOR)
            out = ortho.drape(img, smap)
        except GeoError as exc:
            raise ConflictError(f"frame {f.id}: {exc.message}") from exc
        ok, buf = cv2.imencode(".png", out, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
        if not ok:
            raise RuntimeError("PNG encoding failed")
        data = np.asarray(buf).tobytes()
        return data, len(data)

    source = "png"
    png, _ = PNGS.once(p.png_key, make)
    return png, source
