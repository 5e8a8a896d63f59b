""" "Look there": for a ground point, what each calibrated camera would need to centre it
(pan, tilt, zoom for a field width) and whether it can see it (in range, inside its DEM,
not hidden by terrain), the best camera (visible, in range, least oblique), and the move
queued for the camera's head (app/services/commands.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.config import Settings
from app.db.command_models import CameraCommand
from app.db.models import Camera, Dem
from app.errors import ConflictError, InvalidError
from app.geo.aim import aim_at
from app.geo.camera import CameraModel
from app.geo.errors import GeoError
from app.geo.georef import ground_enu, project
from app.services import commands
from app.services.calibrations import active_calibration, to_models
from app.services.ptz import mapping_of
from app.services.views import site_for


@dataclass(frozen=True)
class Option:
    """One camera's answer for a point."""

    camera_id: int
    name: str
    can_see: bool
    reason: str | None  # why not, in words (None when it can)
    code: str | None  # no_calibration | outside_dem | out_of_range | out_of_reach | hidden | behind
    range_m: float | None
    depression_deg: float | None  # how steeply it looks down at the point (90: straight down)
    ptz: dict[str, float] | None  # native
    raw: dict[str, float] | None  # the head's ONVIF values (the calibration's mapping)
    field_width_m: float | None
    zoom_clamped: bool


def _fmt_km(m: float) -> str:
    """Metres as km text."""
    return f"{m / 1000:.1f} km"


def option_for(
    session: Session, cam: Camera, lon: float, lat: float, height: float | None, width_m: float
) -> Option:
    """What `cam` needs to centre the point, and whether it can see it."""

    def no(code: str, reason: str, **kw: Any) -> Option:
        base: dict[str, Any] = {
            "range_m": None,
            "depression_deg": None,
            "ptz": None,
            "raw": None,
            "field_width_m": None,
            "zoom_clamped": False,
        }
        return Option(cam.id, cam.name, False, reason, code, **{**base, **kw})

    cal = active_calibration(session, cam.id)
    if cal is None:
        return no("no_calibration", f"{cam.name} has no calibration")
    dem = session.get(Dem, cam.dem_id)
    site = site_for(session, cam, cal, dem)
    h = None if height is None else np.array([height])
    enu, hs = ground_enu(site, np.array([lon]), np.array([lat]), h)
    if not np.isfinite(hs[0]):
        # the terrain is held only within the camera's range: beyond it, say so first
        e, n = site.frame.lonlat_to_enu(np.array([lon]), np.array([lat]))
        far = float(np.hypot(e[0], n[0]))
        w, so, ea, no_ = dem.bounds_wgs84 if dem is not None else (0.0, 0.0, 0.0, 0.0)
        if far > cam.max_range_m and w <= lon <= ea and so <= lat <= no_:
            return no(
                "out_of_range",
                f"{_fmt_km(far)} from {cam.name}, beyond its range of {_fmt_km(cam.max_range_m)}",
            )
        return no("outside_dem", f"the point is outside {cam.name}'s DEM")
    p = enu[0]
    rng = float(np.linalg.norm(p))
    dep = math.degrees(math.atan2(-p[2], math.hypot(p[0], p[1])))
    common = {"range_m": rng, "depression_deg": dep}
    if rng > cam.max_range_m:
        return no(
            "out_of_range",
            f"{_fmt_km(rng)} from {cam.name}, beyond its range of {_fmt_km(cam.max_range_m)}",
            **common,
        )
    intr, mount = to_models(cal)
    mapping = mapping_of(cal)
    # the head's zoom range; a head driven in degrees declares none: never under 1x
    onvif = mapping.space == "onvif"
    limits = (mapping.zoom.min, mapping.zoom.max) if onvif else (1.0, intr.zoom_range()[1])
    try:
        a = aim_at(intr, mount, cam.image_width, cam.image_height, p, width_m, limits)
        model = CameraModel.at_ptz(
            intr, mount, a.pan, a.tilt, a.zoom, cam.image_width, cam.image_height
        )
    except GeoError as exc:
        return no("behind", f"{cam.name} cannot point there: {exc.message}", **common)
    ptz = {"pan": a.pan, "tilt": a.tilt, "zoom": a.zoom}
    try:
        rp, rt, rz = mapping.to_raw(a.pan, a.tilt, a.zoom)
        raw: dict[str, float] | None = {"pan": rp, "tilt": rt, "zoom": rz}
    except (GeoError, ValueError):
        raw = None
    kw = {**common, "ptz": ptz, "raw": raw, "field_width_m": a.field_width_m}
    kw["zoom_clamped"] = a.zoom_clamped
    axis = mapping.out_of_reach(a.pan, a.tilt, a.zoom)
    if axis is not None:
        ax = getattr(mapping, axis)
        return no(
            "out_of_reach",
            f"{cam.name}'s head cannot {axis} to {ptz[axis]:.1f} "
            f"(its range is {min(ax.min, ax.max):g}..{max(ax.min, ax.max):g})",
            **kw,
        )
    pr = project(site, model, np.array([lon]), np.array([lat]), h)
    if a.centre_error_px > 2.0 or not pr.in_frame[0]:
        return no("behind", f"{cam.name}'s head cannot centre the point", **kw)
    if not pr.visible[0]:
        return no("hidden", f"terrain hides the point from {cam.name}", **kw)
    return Option(cam.id, cam.name, True, None, None, **kw)


def options(
    session: Session, lon: float, lat: float, height: float | None, width_m: float
) -> list[Option]:
    """Every camera's option, the ones that can see first, least oblique (steepest) first."""
    cams = session.scalars(select(Camera).order_by(Camera.id)).all()
    out = [option_for(session, c, lon, lat, height, width_m) for c in cams]

    def steepest(o: Option) -> float:
        return -(o.depression_deg if o.depression_deg is not None else -90.0)

    return sorted(out, key=lambda o: (not o.can_see, steepest(o), o.camera_id))


def best(opts: list[Option]) -> Option | None:
    """The camera to use: visible, in range, least oblique."""
    return next((o for o in opts if o.can_see), None)


def look(
    session: Session,
    settings: Settings,
    camera_id: int | None,
    lon: float,
    lat: float,
    height: float | None,
    width_m: float,
    target: dict[str, Any],
    resume_after_s: float | None,
    actor: str,
) -> tuple[CameraCommand, Option, list[Option]]:
    """Queue the move that centres the point on the camera (None: the best camera); 409 with
    the reason when the camera cannot see it (the other cameras' answers in the message)."""
    if camera_id is None:
        opts = options(session, lon, lat, height, width_m)
        chosen = best(opts)
        if chosen is None:
            why = "; ".join(o.reason or "" for o in opts) or "there are no cameras"
            raise ConflictError(f"no camera can see this point: {why}")
    else:
        cam = session.get(Camera, camera_id)
        if cam is None:
            raise InvalidError(f"no camera {camera_id}", ["body", "camera_id"])
        chosen = option_for(session, cam, lon, lat, height, width_m)
        opts = [chosen]
        if not chosen.can_see:
            others = [o.name for o in options(session, lon, lat, height, width_m) if o.can_see]
            can = f" ({', '.join(others)} can)" if others else " (no camera can)"
            raise ConflictError(f"{chosen.reason}{can}")
    assert chosen.ptz is not None
    if resume_after_s is None:  # the camera's patrol says how long a look holds it
        patrol = (session.get(Camera, chosen.camera_id) or Camera()).patrol or {}
        resume_after_s = float(patrol.get("resume_after_s", settings.look_resume_after_s))
    cmd = commands.queue(
        session,
        settings,
        chosen.camera_id,
        "goto",
        chosen.ptz,
        chosen.raw,
        {**target, "longitude": lon, "latitude": lat, "field_width_m": width_m},
        resume_after_s,
        actor,
    )
    return cmd, chosen, opts
