"""The PTZ of a camera's live pictures in native degrees (app/services/live.py): the source's
`X-PTZ` reading (mapped by the active calibration's PTZ mapping when it is in another space,
e.g. ONVIF values), else the camera's latest stored frame's. Read in the relay's thread, in
short units of work of its own, cached."""

from __future__ import annotations

import logging
import math
import time
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from app.errors import NotFoundError
from app.geo.errors import GeoError
from app.services import frames as frame_service
from app.services.calibrations import active_calibration
from app.services.ptz import mapping_of

PTZ_CACHE_S = 1.0  # the stored frame's PTZ is looked up at most this often
MAPPING_CACHE_S = 10.0
log = logging.getLogger("pitwatch.live")


class PtzLookup:
    """The PTZ of a camera's live pictures in native degrees, read in the relay's thread."""

    def __init__(self, factory: sessionmaker[Session], camera_id: int, max_future_s: float) -> None:
        self.factory, self.camera_id, self.max_future_s = factory, camera_id, max_future_s
        self._stored: tuple[float, dict[str, float] | None] = (-math.inf, None)
        self._mapping: tuple[float, Any] = (-math.inf, None)

    def stored(self) -> dict[str, float] | None:
        """The latest stored frame's PTZ (looked up at most once a second)."""
        now = time.monotonic()
        if now - self._stored[0] >= PTZ_CACHE_S:
            value = self._stored[1]
            try:
                with self.factory() as s:
                    f = frame_service.latest_frame(s, self.camera_id, self.max_future_s)
                    value = {"pan": f.pan, "tilt": f.tilt, "zoom": f.zoom}
            except NotFoundError:
                value = None
            except Exception:  # the database is away: keep what was known
                log.warning("live: stored PTZ of camera %s not read", self.camera_id, exc_info=True)
            self._stored = (now, value)
        return self._stored[1]

    def native(self, ptz: dict[str, Any]) -> dict[str, float] | None:
        """A source's reading in native degrees (None when its mapping refuses it)."""
        reading = {k: float(ptz[k]) for k in ("pan", "tilt", "zoom")}
        if ptz.get("space", "native") == "native":
            return reading
        now = time.monotonic()
        if now - self._mapping[0] >= MAPPING_CACHE_S:
            try:
                with self.factory() as s:
                    self._mapping = (now, mapping_of(active_calibration(s, self.camera_id)))
            except Exception:
                log.warning(
                    "live: PTZ mapping of camera %s not read", self.camera_id, exc_info=True
                )
                self._mapping = (now, self._mapping[1] or mapping_of(None))
        try:
            pan, tilt, zoom = self._mapping[1].to_native(**reading)
        except GeoError:
            return None
        return {"pan": pan, "tilt": tilt, "zoom": zoom}
