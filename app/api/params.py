"""Request types shared by several routers: path ids, PTZ, paging, times, datums."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import Depends, Form, Path, Query, Request
from pydantic import AfterValidator, AwareDatetime, Field, model_validator

from app.api.deps import get_settings
from app.api.schemas import In, Out
from app.errors import InvalidError
from app.rules.kinds import DispositionName
from app.rules.physics import CLASS_NAME
from app.services.camera_json import normal_float
from app.services.xml_chars import line_fault, note_fault

INSTANT_MIN = datetime(1970, 1, 1, tzinfo=UTC)
INSTANT_MAX = datetime(2200, 1, 1, tzinfo=UTC)


BOUND_MIN = datetime(1900, 1, 1, tzinfo=UTC)
BOUND_MAX = datetime(9000, 1, 1, tzinfo=UTC)


def _within(value: datetime, lo: datetime, hi: datetime) -> datetime:
    """Refuse an instant outside lo..hi UTC (year 1 or 9999 overflow in arithmetic)."""
    try:
        utc = value.astimezone(UTC)
    except OverflowError:
        utc = None
    if utc is None or not lo <= utc < hi:
        raise ValueError(f"must lie between {lo:%Y-%m-%d} and {hi:%Y-%m-%d} UTC")
    return value


def _sane_instant(value: datetime) -> datetime:
    """Refuse a time something happened outside 1970..2200 UTC."""
    return _within(value, INSTANT_MIN, INSTANT_MAX)


def _sane_bound(value: datetime) -> datetime:
    """Refuse a filter bound outside 1900..9000 UTC (a future `since` is a valid, empty
    filter; years 1 and 9999 overflow)."""
    return _within(value, BOUND_MIN, BOUND_MAX)


# an instant with a time zone, within 1970..2200 UTC: every time a client sends
Instant = Annotated[AwareDatetime, AfterValidator(_sane_instant)]
# a time bound of a list filter (`since`, `until`), within 1900..9000 UTC
Bound = Annotated[AwareDatetime, AfterValidator(_sane_bound)]
# a finite float that is not subnormal (bounds per field with Field(ge=..., le=...))
Real = Annotated[float, Field(allow_inf_nan=False), AfterValidator(normal_float)]


def _line(value: str) -> str:
    """Refuse control characters in a single line of user text (a name, a number)."""
    fault = line_fault(value)
    if fault:
        raise ValueError(fault)
    return value


def _note(value: str) -> str:
    """Refuse control characters other than tab and line breaks in a note."""
    fault = note_fault(value)
    if fault:
        raise ValueError(fault)
    return value


# one line of user text: no control characters (names, licence numbers); lengths per field
Line = Annotated[str, AfterValidator(_line)]
# user prose (notes): tab and line breaks allowed, no other control character
Note = Annotated[str, AfterValidator(_note)]


class DatumFields(In):
    """The site's own transformation to WGS84, for a CRS whose datum PROJ cannot tie to it."""

    towgs84: list[Annotated[float, Field(strict=True)]] | None = Field(
        default=None,
        min_length=3,
        max_length=7,
        description="3 or 7 Helmert parameters to WGS84: dx, dy, dz (m), rx, ry, rz "
        "(arc-seconds), ds (ppm)",
    )
    convention: Literal["position_vector", "coordinate_frame"] | None = Field(
        default=None, description="rotation convention of towgs84 (default position_vector)"
    )
    pipeline: str | None = Field(
        default=None,
        min_length=1,
        max_length=4000,
        description="a PROJ pipeline from the CRS (x = easting) to WGS84 lon/lat degrees",
    )
    site_transformation: str | None = Field(
        default=None,
        min_length=1,
        max_length=100,
        description="the name of a registered site transformation",
    )


class DatumTransformationOut(Out):
    """The transformation between an object's source CRS and WGS84, and its accuracy."""

    method: str = Field(
        description="none (WGS84 datum), epsg (PROJ's database), coincident (datum agrees "
        "with WGS84 to the stated accuracy), bound (TOWGS84 in the CRS), towgs84 or pipeline "
        "(the site's own)"
    )
    description: str
    accuracy_m: float | None = Field(description="stated accuracy; null when unknown")
    note: str | None
    datum: str
    site: dict[str, Any] | None
    pipeline: str = Field(description="the exact PROJ pipeline used (CRS -> WGS84 lon/lat)")
    via: str | None = Field(
        default=None,
        description="a pure re-projection run first (a resampled DEM's grid -> its source CRS)",
    )


class Geometry(In):
    """A GeoJSON Polygon or MultiPolygon (checked in depth by the service)."""

    type: str = Field(pattern="^(Polygon|MultiPolygon)$")
    coordinates: list[Any] = Field(min_length=1)


def _towgs84_form(text: str | None) -> list[float] | None:
    """'dx,dy,dz[,rx,ry,rz,ds]' as numbers."""
    if text is None or not text.strip():
        return None
    try:
        return [float(v) for v in text.replace(";", ",").split(",")]
    except ValueError as exc:
        raise InvalidError(
            "towgs84 must be 3 or 7 comma-separated numbers", ["body", "towgs84"]
        ) from exc


def datum_form(
    towgs84: Annotated[
        str | None, Form(max_length=400, description="dx,dy,dz[,rx,ry,rz,ds]")
    ] = None,
    convention: Annotated[Literal["position_vector", "coordinate_frame"] | None, Form()] = None,
    pipeline: Annotated[str | None, Form(max_length=4000)] = None,
    site_transformation: Annotated[str | None, Form(max_length=100)] = None,
) -> dict[str, Any]:
    """The datum fields of a multipart form as a dict like DatumFields'."""
    return {
        "towgs84": _towgs84_form(towgs84),
        "convention": convention or None,
        "pipeline": pipeline or None,
        "site_transformation": site_transformation or None,
    }


# a database id in a path (a positive 32-bit integer)
ID_MAX = 2**31 - 1
Id = Annotated[int, Path(ge=1, le=ID_MAX)]
# an optional id in a query (a filter)
IdQ = Annotated[int | None, Query(ge=1, le=ID_MAX)]
# an id in a request body
DbId = Annotated[int, Field(ge=1, le=ID_MAX)]

# PTZ readings in the camera's own units (raw, before the calibration maps them to angles)
PAN_MAX = 3600.0
TILT_MAX = 360.0
ZOOM_MAX = 1e4


class Ptz(In):
    """A PTZ reading in the camera's own units."""

    pan: float = Field(ge=-PAN_MAX, le=PAN_MAX)
    tilt: float = Field(ge=-TILT_MAX, le=TILT_MAX)
    zoom: Real = Field(gt=0, le=ZOOM_MAX)


PtzSpace = Literal["native", "onvif"]
SPACE_DOC = (
    "native: the camera's own degree readings (the calibration's mount maps them); onvif: "
    "ONVIF normalised values, mapped by the calibration version's ptz_mapping"
)


class IngestPtz(Ptz):
    """The PTZ of a frame or detection batch as the head reported it, and whether it moved."""

    zoom: Real = Field(ge=0, le=ZOOM_MAX)
    space: PtzSpace = Field(default="native", description=SPACE_DOC)
    moving: bool = Field(
        default=False, description="the head was slewing (detections are refused then)"
    )

    @model_validator(mode="after")
    def _zoom(self) -> IngestPtz:
        if self.space == "native" and not self.zoom > 0:
            raise ValueError("zoom must be positive for a native reading")
        return self


PanQ = Annotated[float, Query(ge=-PAN_MAX, le=PAN_MAX)]
TiltQ = Annotated[float, Query(ge=-TILT_MAX, le=TILT_MAX)]
ZoomQ = Annotated[Real, Query(gt=0, le=ZOOM_MAX)]
PanForm = Annotated[float, Form(ge=-PAN_MAX, le=PAN_MAX)]
TiltForm = Annotated[float, Form(ge=-TILT_MAX, le=TILT_MAX)]
ZoomForm = Annotated[Real, Form(gt=0, le=ZOOM_MAX)]
RawZoomForm = Annotated[Real, Form(ge=0, le=ZOOM_MAX)]
SpaceForm = Annotated[PtzSpace, Form(description=SPACE_DOC)]
MovingForm = Annotated[bool, Form(description="the head was slewing")]


class Page:
    """Cursor and limit query parameters of a list."""

    def __init__(
        self,
        request: Request,
        cursor: Annotated[str | None, Query(max_length=200)] = None,
        limit: Annotated[int, Query(ge=1, le=500)] = 100,
    ) -> None:
        self.cursor = cursor
        self.limit = min(limit, get_settings(request).max_page_size)


Paging = Annotated[Page, Depends()]


class AckIn(In):
    """An acknowledgement."""

    note: Note = Field(default="", max_length=4000)


class ResolveIn(In):
    """A resolution."""

    disposition: DispositionName
    note: Note = Field(default="", max_length=4000)


class UndoIn(In):
    """An undo of a resolution."""

    note: Note = Field(default="", max_length=4000)


CLASS_PATTERN = f"^{CLASS_NAME.pattern}$"  # a detection class, e.g. excavator
