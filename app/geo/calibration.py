"""A calibration version as plain values: what a camera's model is stored and entered as.

The camera parameters themselves (intrinsics, mount) are declared in app/geo/camera.py; the
API's models and the validator of stored versions are derived from both modules
(app/services/camera_json.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

from annotated_types import Ge, Gt, Le, Lt, MaxLen, MinLen, doc

from app.geo.camera import NO_DIST, Dist, LinearZoom, Mount, Zoom, ZoomStop, ZoomTable, dist5
from app.geo.camera import increasing as _increasing
from app.geo.local import REFRACTION_K
from app.geo.ptz_mapping import PtzMapping

Fov = Annotated[float, Gt(0.01), Lt(179)]


@dataclass(frozen=True)
class FovEntry:
    """A vendor's field of view at one zoom."""

    zoom: Zoom
    hfov_deg: Annotated[Fov, doc("horizontal field of view, degrees")]
    vfov_deg: Annotated[Fov | None, doc("vertical field of view, degrees (default: fy = fx)")] = (
        None
    )


@dataclass(frozen=True)
class FovTable:
    """A vendor's zoom -> field-of-view table; stored as a zoom table centred on the image."""

    model: Literal["fov_table"] = field(default="fov_table", init=False)
    entries: Annotated[tuple[FovEntry, ...], MinLen(1), MaxLen(200)]
    dist: Dist = NO_DIST

    def __post_init__(self) -> None:
        object.__setattr__(self, "entries", tuple(self.entries))
        object.__setattr__(self, "dist", dist5(tuple(self.dist)))
        _increasing([e.zoom for e in self.entries], "entries")

    def zoom_table(self, width: int, height: int) -> ZoomTable:
        """Focal lengths for a width x height picture: fx = (W/2)/tan(hfov/2); fy from vfov,
        else fx; the principal point at the image centre."""
        stops = []
        for e in self.entries:
            fx = (width / 2) / math.tan(math.radians(e.hfov_deg) / 2)
            vfov = e.vfov_deg
            fy = fx if vfov is None else (height / 2) / math.tan(math.radians(vfov) / 2)
            stops.append(ZoomStop(e.zoom, fx, fy, (width - 1) / 2, (height - 1) / 2, self.dist))
        return ZoomTable(tuple(stops))


@dataclass(frozen=True)
class Position:
    """A fitted camera position; it overrides the camera's own."""

    latitude: Annotated[float, Ge(-90), Le(90), doc("WGS84 degrees")]
    longitude: Annotated[float, Ge(-180), Le(180), doc("WGS84 degrees")]
    height_m: Annotated[float, Ge(-1e4), Le(1e5), doc("metres in the DEM datum")]


@dataclass(frozen=True)
class Calibration:
    """One calibration version of a camera (DESIGN.md §9)."""

    intrinsics: LinearZoom | ZoomTable
    mount: Mount = field(default_factory=Mount)
    refraction_k: Annotated[float, Ge(-1.0), Le(1.0), doc("atmospheric refraction")] = REFRACTION_K
    pixel_sigma_px: Annotated[float, Ge(0.01), Le(1000), doc("pixel noise, 1 sigma")] = 1.0
    calibration_sigma_deg: Annotated[float, Ge(0), Le(10), doc("pointing, 1 sigma")] = 0.05
    position: Position | None = None
    ptz_mapping: Annotated[
        PtzMapping | None, doc("how reported ONVIF PTZ becomes native readings (none: degrees)")
    ] = None
