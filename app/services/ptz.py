"""A head's reported PTZ as native readings: ONVIF values mapped by the active calibration
version's PTZ mapping (app/geo/ptz_mapping.py), native readings as they are."""

from __future__ import annotations

from typing import Any

from app.db.models import CameraCalibration
from app.errors import InvalidError
from app.geo.errors import GeoError
from app.geo.ptz_mapping import PtzMapping
from app.services import camera_json

DEFAULT_MAPPING = PtzMapping()  # ONVIF generic spaces: pan -180..180°, tilt -90..0°, zoom 1..30×


def mapping_of(cal: CameraCalibration | None) -> PtzMapping:
    """The PTZ mapping of a calibration version (the default linear one when it has none)."""
    got = camera_json.load(cal).ptz_mapping if cal is not None else None
    return got or DEFAULT_MAPPING


def native(
    cal: CameraCalibration | None, ptz: dict[str, Any], where: tuple[str | int, ...]
) -> tuple[dict[str, float], dict[str, Any] | None]:
    """(native pan/tilt/zoom, the reading as reported when it was not native); 422 naming
    the field (under `where`) when a reported value is outside the head's declared range."""
    space = ptz.get("space", "native")
    reading = {k: float(ptz[k]) for k in ("pan", "tilt", "zoom")}
    if space == "native":
        return reading, None
    try:
        pan, tilt, zoom = mapping_of(cal).to_native(**reading)
    except GeoError as exc:
        raise InvalidError(exc.message, [*where, *(exc.field or "ptz").split(".")[1:]]) from exc
    if not zoom > 0:
        raise InvalidError(f"the mapping gives zoom {zoom:g}, not positive", [*where, "zoom"])
    return {"pan": pan, "tilt": tilt, "zoom": zoom}, {"space": space, **reading}
