"""Intrinsics from calibration images: decode, find the pattern, calibrate, store a version."""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from sqlalchemy.orm import Session

from app.errors import InvalidError
from app.geo import images
from app.geo.calib_report import intrinsics_report
from app.geo.camera import Intrinsics, LinearZoom, ZoomStop, ZoomTable
from app.geo.errors import GeoError
from app.geo.patterns import Found, PatternSpec, find_pattern
from app.geo.zhang import ZhangFlags, ZhangResult, calibrate, scale_to
from app.services import calibrations as cal_service
from app.services import camera_json
from app.services.cameras import get_camera
from app.services.views import geo_error

MAX_IMAGES = 200
MAX_PIXELS = 50_000_000  # per image, as its header declares (PITWATCH_MAX_IMAGE_PIXELS)


@dataclass(frozen=True)
class Upload:
    """One uploaded image."""

    name: str
    data: bytes


def _decode(up: Upload, max_pixels: int) -> tuple[np.ndarray | None, str | None]:
    """Grey image of an upload, or why it cannot be used (the size its header declares is
    checked before decoding)."""
    if not up.data:
        return None, "empty file"
    try:
        head = images.read_header(up.data, "files")
    except GeoError as exc:
        return None, f"not a decodable image (JPEG or PNG): {exc.message}"
    try:
        images.check_pixels(head, max_pixels, "files")
    except GeoError as exc:
        return None, exc.message
    img = cv2.imdecode(np.frombuffer(up.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return None, f"not a decodable image: the {head.format.upper()} cannot be decoded"
    return img, None


def find_all(
    uploads: Iterable[Upload],
    spec: PatternSpec,
    progress: Callable[[str], None] | None = None,
    max_pixels: int = MAX_PIXELS,
) -> tuple[list[tuple[str, Found]], tuple[int, int]]:
    """Pattern search over every image; all usable images must share one size."""
    views: list[tuple[str, Found]] = []
    size: tuple[int, int] | None = None
    for up in uploads:
        img, why = _decode(up, max_pixels)
        if img is not None:
            here = (img.shape[1], img.shape[0])
            size = size or here
            if here != size:
                why = f"size {here[0]}x{here[1]} differs from the first image's {size[0]}x{size[1]}"
        views.append((up.name, find_pattern(img, spec) if why is None else Found(None, None, why)))  # type: ignore[arg-type]
        if progress:
            progress(up.name)
    if size is None:
        why = "; ".join(f"{name}: {f.reason}" for name, f in views[:3])
        raise GeoError(f"none of the files is a decodable image ({why})", "files")
    return views, size


def run(
    uploads: list[Upload],
    spec: PatternSpec,
    flags: ZhangFlags,
    outlier_factor: float,
    progress: Callable[[str], None] | None = None,
    max_pixels: int = MAX_PIXELS,
) -> ZhangResult:
    """Find and calibrate (raises GeoError naming the field)."""
    if not uploads:
        raise GeoError("send at least 3 calibration images", "files")
    if len(uploads) > MAX_IMAGES:
        raise GeoError(f"at most {MAX_IMAGES} images per calibration", "files")
    spec.validate()
    views, size = find_all(uploads, spec, progress, max_pixels)
    return calibrate(views, size, flags, outlier_factor)


def _merge(current: Intrinsics | None, stop: ZoomStop, as_linear: bool) -> Intrinsics:
    """The camera's intrinsics with this stop added (or replacing one at the same zoom)."""
    if as_linear:
        z = stop.zoom
        return LinearZoom(stop.fx / z, stop.fy / z, stop.cx, stop.cy, stop.dist)
    stops: list[ZoomStop] = []
    if isinstance(current, ZoomTable):
        stops = [s for s in current.stops if abs(s.zoom - stop.zoom) > 1e-9]
    return ZoomTable(tuple(sorted([*stops, stop], key=lambda s: s.zoom)))


def _checked(value: ZoomStop | Intrinsics) -> dict[str, Any]:
    """The JSON form of a fitted value; 422 on `files` when it is outside the model's bounds."""
    data = camera_json.dump(value)
    try:
        camera_json.parse(type(value), data, ())
    except InvalidError as exc:
        raise InvalidError(
            f"the fit is outside the camera model's bounds ({exc.message})", ["body", "files"]
        ) from exc
    return data  # type: ignore[no-any-return]


def fit_and_store(
    session: Session,
    camera_id: int,
    uploads: list[Upload],
    spec: PatternSpec,
    zoom: float,
    flags: ZhangFlags,
    outlier_factor: float,
    as_linear: bool,
    save: bool,
    actor: str,
    max_pixels: int = MAX_PIXELS,
) -> dict[str, Any]:
    """Calibrate, make the result a zoom stop and (when `save`) a new calibration version."""
    cam = get_camera(session, camera_id)
    try:
        res = run(uploads, spec, flags, outlier_factor, max_pixels=max_pixels)
        scaled = scale_to(res, cam.image_width, cam.image_height)
    except GeoError as exc:
        raise geo_error(exc) from exc
    fitted = ZoomStop(zoom, **scaled, dist=tuple(res.dist))
    active = cal_service.active_calibration(session, camera_id)
    base = cal_service.settings_of(active)
    current = (
        camera_json.intrinsics(base["intrinsics"], cam.image_width, cam.image_height)
        if base.get("intrinsics")
        else None
    )
    stop = _checked(fitted)
    intrinsics = _checked(_merge(current, fitted, as_linear))
    summary = res.summary()
    report = intrinsics_report(res)
    out: dict[str, Any] = {"result": summary, "stop": stop, "intrinsics": intrinsics}
    if not save:
        out["calibration"] = None
        return out
    provenance = {
        "pattern": {
            "kind": spec.kind,
            "size": f"{spec.cols}x{spec.rows}",
            "spacing_mm": spec.spacing_mm,
            "marker_mm": spec.marker_mm,
            "dictionary": spec.dictionary if spec.kind == "charuco" else None,
        },
        "zoom": zoom,
        "outlier_factor": outlier_factor,
        "as_linear": as_linear,
        "images": [
            {"name": u.name, "bytes": len(u.data), "sha256": hashlib.sha256(u.data).hexdigest()}
            for u in uploads
        ],
        "result": summary,
        "camera_size": [cam.image_width, cam.image_height],
        "based_on_version": active.version if active else None,
    }
    data = {**base, "intrinsics": intrinsics}
    cal = cal_service.add_calibration(
        session, camera_id, data, actor, "intrinsics_zhang", provenance, report
    )
    out["calibration"] = cal
    return out


def parse_size(text: str, field: str = "size") -> tuple[int, int]:
    """'9x6' -> (9, 6), else InvalidError naming the field."""
    try:
        a, b = text.lower().split("x")
        return int(a), int(b)
    except ValueError as exc:
        raise InvalidError("size must look like 9x6 (points per row x rows)", [field]) from exc
