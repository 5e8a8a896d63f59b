"""The PTZ of a camera's live pictures in native degrees (app/services/live.py): the source's
`X-PTZ` reading (mapped by the active calibration's PTZ mapping when it is in another space,
e.g. ONVIF values), else the camera's latest stored frame's while it is at most
STORED_MAX_AGE_S old and was taken with the head still (else none: no overlay). Read in the
relay's thread, in short units of work of its own, cached."""

from __future__ import annotations

import logging
import math
import time
from datetime import UTC, datetime
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from app.errors import NotFoundError
from app.geo.errors import GeoError
from app.services import frames as frame_service
from app.services.calibrations import active_calibration
from app.services.ptz import mapping_of

PTZ_CACHE_S = 1.0  # the stored frame's PTZ is looked up at most this often
MAPPING_CACHE_S = 10.0
STORED_MAX_AGE_S = 10.0  # an older stored frame's PTZ says nothing of the live picture
log = logging.getLogger("pitwatch.live")


class PtzLookup:
    """The PTZ of a camera's live pictures in native degrees, read in the relay's thread."""

    def __init__(self, factory: sessionmaker[Session], camera_id: int, max_future_s: float) -> None:
        self.factory, self.camera_id, self.max_future_s = factory, camera_id, max_future_s
        self._stored: tuple[float, dict[str, float] | None] = (-math.inf, None)
        self._mapping: tuple[float, Any] = (-math.inf, None)

    def stored(self) -> dict[str, float] | None:
        """The latest stored frame's PTZ while it is recent and still, else None (looked up
        at most once a second)."""
        now = time.monotonic()
        if now - self._stored[0] >= PTZ_CACHE_S:
            value = None
            try:
                with self.factory() as s:
                    f = frame_service.latest_frame(s, self.camera_id, self.max_future_s)
                    at = (
                        f.captured_at if f.captured_at.tzinfo else f.captured_at.replace(tzinfo=UTC)
                    )
                    age = (datetime.now(UTC) - at).total_seconds()
                    if not f.moving and age <= STORED_MAX_AGE_S:
                        value = {"pan": f.pan, "tilt": f.tilt, "zoom": f.zoom}
            except NotFoundError:
                value = None
            except Exception:  # the database is away: no PTZ rather than an old one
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
        except (GeoError, ValueError, TypeError, OverflowError):
            return None
        return {"pan": pan, "tilt": tilt, "zoom": zoom}
