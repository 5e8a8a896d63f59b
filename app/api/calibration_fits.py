"""Fitted calibrations: intrinsics from pattern images, the mount from reference points."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, File, Form, UploadFile
from pydantic import Field, model_validator

from app.api.camera_schemas import (
    CalibrationOut,
    IntrinsicsIn,
    IntrinsicsOut,
    MountIn,
    ZoomStopOut,
)
from app.api.deps import DB, Admin, get_settings
from app.api.params import DatumFields, Id, Ptz, Real, ZoomForm
from app.api.schemas import In, Out
from app.config import Settings
from app.geo.mount_fit import F_SCALE_PX_RANGE, FREE_CHOICES
from app.geo.patterns import PatternSpec
from app.geo.zhang import ZhangFlags
from app.services import intrinsics_fit, ptz_fit, reference_fit

router = APIRouter(prefix="/cameras/{camera_id}/calibrations", tags=["calibration"])
Pattern = Literal["chessboard", "circles", "acircles", "charuco"]
Free = Literal[FREE_CHOICES]  # type: ignore[valid-type]


class IntrinsicsFitOut(Out):
    """The Zhang result, the zoom stop it gives, and the new version (unless a dry run)."""

    result: dict[str, Any]
    stop: ZoomStopOut  # type: ignore[valid-type]
    intrinsics: IntrinsicsOut  # type: ignore[valid-type]
    calibration: CalibrationOut | None  # type: ignore[valid-type]
    report_url: str | None = None


def _report_url(camera_id: int, cal: Any) -> str | None:
    """Where the version's PNG report is served."""
    if cal is None:
        return None
    return f"/api/v1/cameras/{camera_id}/calibrations/{cal.version}/report.png"


@router.post("/intrinsics", response_model=IntrinsicsFitOut, status_code=201)
def fit_intrinsics(
    camera_id: Id,
    db: DB,
    who: Admin,
    settings: Annotated[Settings, Depends(get_settings)],
    files: Annotated[list[UploadFile], File(description="JPEG or PNG images of the pattern")],
    pattern: Annotated[Pattern, Form()],
    size: Annotated[str, Form(pattern=r"^\d{1,3}x\d{1,3}$", description="e.g. 9x6")],
    spacing_mm: Annotated[float, Form(gt=0, le=10_000)],
    marker_mm: Annotated[float | None, Form(gt=0, le=10_000)] = None,
    dictionary: Annotated[str, Form(max_length=40)] = "DICT_5X5_100",
    zoom: ZoomForm = 1.0,
    fix_aspect_ratio: Annotated[bool, Form()] = False,
    fix_principal_point: Annotated[bool, Form()] = False,
    zero_tangent_dist: Annotated[bool, Form()] = False,
    fix_k3: Annotated[bool, Form()] = False,
    outlier_factor: Annotated[float, Form(ge=1.5, le=100)] = 3.0,
    as_linear: Annotated[bool, Form(description="store as f = zoom·f1")] = False,
    save: Annotated[bool, Form(description="false: report only")] = True,
) -> dict[str, Any]:
    """Zhang's method on the images; the result becomes the zoom stop at `zoom`."""
    cols, rows = intrinsics_fit.parse_size(size, "size")
    uploads = [
        intrinsics_fit.Upload(f.filename or f"file{i}", f.file.read()) for i, f in enumerate(files)
    ]
    spec = PatternSpec(pattern, cols, rows, spacing_mm, marker_mm, dictionary)
    flags = ZhangFlags(fix_aspect_ratio, fix_principal_point, zero_tangent_dist, fix_k3)
    out = intrinsics_fit.fit_and_store(
        db,
        camera_id,
        uploads,
        spec,
        zoom,
        flags,
        outlier_factor,
        as_linear,
        save,
        who.actor,
        settings.max_image_pixels,
    )
    db.commit()
    return {**out, "report_url": _report_url(camera_id, out["calibration"])}


class ReferencePointIn(Ptz):
    """A pixel seen at a PTZ reading and the ground point it shows."""

    u: float = Field(ge=-1e5, le=1e5)
    v: float = Field(ge=-1e5, le=1e5)
    latitude: float | None = Field(default=None, ge=-90, le=90)
    longitude: float | None = Field(default=None, ge=-180, le=180)
    x: float | None = Field(
        default=None, ge=-1e8, le=1e8, description="easting in the body's `crs` (a GCP file)"
    )
    y: float | None = Field(default=None, ge=-1e8, le=1e8, description="northing in `crs`")
    height: float | None = Field(
        default=None, ge=-1000, le=10_000, description="DEM datum; default: the DEM"
    )
    label: str | None = Field(default=None, max_length=80)

    @model_validator(mode="after")
    def _one_position(self) -> ReferencePointIn:
        """Either latitude and longitude (WGS84) or x and y (in `crs`)."""
        geo = self.latitude is not None and self.longitude is not None
        xy = self.x is not None and self.y is not None
        if geo == xy or (not geo and (self.latitude, self.longitude) != (None, None)):
            raise ValueError("give latitude and longitude (WGS84), or x and y (in crs)")
        return self


class ReferenceFitIn(DatumFields):
    """Reference points and what to fit."""

    points: list[ReferencePointIn] = Field(min_length=1, max_length=500)
    crs: str | None = Field(
        default=None,
        min_length=1,
        max_length=20000,
        description="CRS of the points' x and y (for example a surveyed GCP file in LV03 or "
        "CGCS2000 Gauss-Kruger); its datum goes through the datum policy",
    )
    fit: list[Free] = Field(
        default_factory=lambda: ["azimuth_offset", "tilt_offset", "roll"], min_length=1
    )
    intrinsics: IntrinsicsIn | None = None  # type: ignore[valid-type]
    initial_mount: MountIn | None = None  # type: ignore[valid-type]
    loss: Literal["linear", "soft_l1", "huber", "cauchy", "arctan"] = "soft_l1"
    f_scale_px: Real | None = Field(default=None, ge=F_SCALE_PX_RANGE[0], le=F_SCALE_PX_RANGE[1])
    save: bool = True


class ReferenceFitOut(Out):
    """The fit's figures and the new version (unless a dry run)."""

    fit: dict[str, Any]
    calibration: CalibrationOut | None  # type: ignore[valid-type]
    report_url: str | None = None


@router.post("/reference-points", response_model=ReferenceFitOut, status_code=201)
def fit_reference_points(camera_id: Id, body: ReferenceFitIn, db: DB, who: Admin) -> dict[str, Any]:
    """Fit the mount (and optionally position, height, focal scale) to reference points."""
    data = body.model_dump()
    data["initial_mount"] = (
        body.initial_mount.model_dump(exclude_unset=True) if body.initial_mount else None  # type: ignore[attr-defined]
    )
    out = reference_fit.fit_and_store(db, camera_id, data, who.actor)
    db.commit()
    return {**out, "report_url": _report_url(camera_id, out["calibration"])}


class OnvifPointIn(In):
    """A pixel seen at a reading in the head's ONVIF units, and the ground point it shows."""

    pan: float = Field(ge=-1e6, le=1e6, description="as reported (ONVIF)")
    tilt: float = Field(ge=-1e6, le=1e6, description="as reported (ONVIF)")
    zoom: float = Field(ge=-1e6, le=1e6, description="as reported (ONVIF)")
    u: float = Field(ge=-1e5, le=1e5)
    v: float = Field(ge=-1e5, le=1e5)
    latitude: float = Field(ge=-90, le=90)
    longitude: float = Field(ge=-180, le=180)
    height: float | None = Field(default=None, ge=-1000, le=10_000, description="default: DEM")


class PtzMappingFitIn(In):
    """Reference points in ONVIF units and which axes of the PTZ mapping to fit."""

    points: list[OnvifPointIn] = Field(min_length=2, max_length=500)
    axes: list[Literal["pan", "tilt"]] = Field(
        default_factory=lambda: ["pan", "tilt"], min_length=1
    )
    table: bool = Field(
        default=False, description="a table through the points, not a straight line per axis"
    )
    save: bool = True


class PtzMappingFitOut(Out):
    """The fitted mapping with each point's native reading and residual, and the version."""

    fit: dict[str, Any]
    calibration: CalibrationOut | None  # type: ignore[valid-type]


@router.post("/ptz-mapping", response_model=PtzMappingFitOut, status_code=201)
def fit_ptz_mapping(camera_id: Id, body: PtzMappingFitIn, db: DB, who: Admin) -> dict[str, Any]:
    """Fit how the head's ONVIF readings become native degrees (direction, offset and scale
    of pan and tilt, or a table) from reference points; the mount and lens are kept."""
    data = body.model_dump()
    data["axes"] = list(dict.fromkeys(data["axes"]))
    out = ptz_fit.fit_and_store(db, camera_id, data, who.actor)
    db.commit()
    return out
