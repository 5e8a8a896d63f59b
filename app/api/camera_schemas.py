"""Request and answer types of a camera's calibration, derived from the geo dataclasses
(app/geo/camera.py, app/geo/calibration.py) by app/services/camera_json.py: a parameter
added there appears here without an edit."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import Path, Query
from pydantic import Field, create_model

from app.api.schemas import In, Out
from app.geo.calibration import Calibration, FovTable, Position
from app.geo.camera import LinearZoom, Mount, ZoomStop, ZoomTable
from app.services.camera_json import ANY_INTRINSICS, STORED_INTRINSICS, derive, fields_of, model_of

VERSION_MAX = 10**6
Version = Annotated[int, Path(ge=1, le=VERSION_MAX)]
VersionQ = Annotated[int, Query(ge=1, le=VERSION_MAX)]

# a client's intrinsics: linear_zoom, zoom_table or a vendor's fov_table (stored as a table)
IntrinsicsIn = ANY_INTRINSICS
# stored and answered intrinsics: linear_zoom or zoom_table
IntrinsicsOut = STORED_INTRINSICS
MountIn = model_of(Mount)
ZoomStopOut = model_of(ZoomStop)
PositionOut = model_of(Position)

# a new version: every Calibration field but the fitted position, any intrinsics model
CalibrationIn = derive(
    Calibration,
    "CalibrationIn",
    exclude=("position",),
    overrides={"intrinsics": LinearZoom | ZoomTable | FovTable},
    base=In,
)

# a stored version: its Calibration fields and the version's own
CalibrationOut = create_model(  # type: ignore[call-overload]
    "CalibrationOut",
    __base__=Out,
    __doc__="A stored calibration version.",
    id=(int, ...),
    camera_id=(int, ...),
    version=(int, ...),
    is_active=(bool, ...),
    **fields_of(Calibration),
    method=(str, ...),
    provenance=(dict[str, Any], ...),
    created_by=(str, ...),
    created_at=(datetime, ...),
)


class UnreadableVersion(Out):
    """A stored version that no longer parses (activate or add another)."""

    version: int
    is_active: bool
    detail: str


class CalibrationList(Out):
    """All versions, newest first."""

    items: list[CalibrationOut]  # type: ignore[valid-type]
    unreadable: list[UnreadableVersion] = Field(default_factory=list)


class PtzOut(Out):
    """A PTZ reading in the camera's own units."""

    pan: float
    tilt: float
    zoom: float


class Change(Out):
    """A field whose value differs between the two versions (dotted name)."""

    field: str
    a: Any
    b: Any


class GroundShift(Out):
    """How far the grid's ground points move between the versions, metres."""

    median: float | None
    max: float | None
    pixels: int
    located_by_both: int


class CompareOut(Out):
    """What differs between two versions and how far it moves ground points."""

    camera_id: int
    a: int
    b: int
    ptz: PtzOut
    changes: list[Change]
    optical_axis_angle_deg: float
    ground_shift_m: GroundShift
    note: str | None
