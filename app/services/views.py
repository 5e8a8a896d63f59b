"""Locate, project, footprint and overlay for a stored camera at a PTZ state."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Camera, CameraCalibration, Dem, RestrictedZone
from app.errors import ConflictError, InvalidError, loc_of
from app.geo.antimeridian import joined_rings
from app.geo.camera import CameraModel
from app.geo.dem import DemGrid
from app.geo.errors import GeoError
from app.geo.georef import Sigmas, Site, check_pixels, locate, project
from app.geo.local import REFRACTION_K, LocalFrame
from app.geo.overlay import footprint, horizon, polygon_overlay, skyline
from app.geo.raycast import Terrain
from app.services import dem_cache, floor_contours, terrain
from app.services.calibrations import active_calibration, to_models
from app.services.cameras import get_camera

_lock = threading.Lock()
_terrains: OrderedDict[tuple[Any, ...], Terrain] = OrderedDict()
_sites: OrderedDict[tuple[Any, ...], Site] = OrderedDict()


@dataclass(frozen=True)
class View:
    """A camera at a PTZ state, ready for geometry."""

    camera: Camera
    calibration: CameraCalibration
    site: Site
    model: CameraModel
    sigmas: Sigmas  # dem_m: the base DEM's; per hit: terrain.sigma_at(site, e, n, dem_m)
    at: datetime | None = None  # the terrain stack's layers in force at (None: the newest)


def _terrain(dem: Dem, grid: DemGrid) -> Terrain:
    """The cast-ready terrain of a window of a DEM, built once per process and window."""
    key = (dem.sha256, tuple(grid.transform)[:6], grid.shape)
    with _lock:
        if key in _terrains:
            return _terrains[key]
    terr = Terrain.from_grid(grid)
    with _lock:
        _terrains[key] = terr
        while len(_terrains) > 8:
            _terrains.popitem(last=False)
    return terr


def camera_position(cam: Camera, cal: CameraCalibration | None) -> tuple[float, float, float]:
    """(latitude, longitude, height_m): the calibration's fitted position, else the camera's."""
    pos = cal.position if cal is not None else None
    if pos:
        return pos["latitude"], pos["longitude"], pos["height_m"]
    return cam.latitude, cam.longitude, cam.effective_height_m


def site_for(
    session: Session,
    cam: Camera,
    cal: CameraCalibration | None,
    dem: Dem | None = None,
    at: datetime | None = None,
) -> Site:
    """The PTZ-independent part, cached by everything it depends on: on the terrain stack's
    layers in force at `at` (None: the newest), the DEM alone when it has no patch."""
    dem = dem or session.get(Dem, cam.dem_id)
    assert dem is not None
    lat, lon, height = camera_position(cam, cal)
    k = cal.refraction_k if cal is not None else REFRACTION_K
    patches = terrain.patches_at(session, dem, at)
    layers = tuple((p.id, p.sha256) for p in patches)
    key = (cam.id, lat, lon, height, cam.max_range_m, dem.sha256, k, layers)
    with _lock:
        if key in _sites:
            return _sites[key]
    stack = terrain.composite(session, dem, patches, lat, lon, cam.max_range_m) if patches else None
    height_sigma = None
    if stack is not None:
        grid, terr, height_sigma = stack
    else:
        # only the DEM's window within the camera's reach, decimated from its overviews
        # when that is over dem_cache.WINDOW_CELLS cells
        reach = dem_cache.reach_m(cam.max_range_m)
        grid = dem_cache.get_window(session, dem.id, lat, lon, reach)
        terr = _terrain(dem, grid)
    site = Site(
        terr,
        LocalFrame.build(grid, lat, lon, cam.max_range_m),
        height,
        k,
        max_range_m=cam.max_range_m,
        height_sigma=height_sigma,
    )
    with _lock:
        _sites[key] = site
        while len(_sites) > 64:
            _sites.popitem(last=False)
    return site


def geo_error(exc: GeoError) -> InvalidError:
    """A GeoError as a 422 naming its field."""
    return InvalidError(exc.message, ["body", *loc_of(exc.field)])


def view(
    session: Session,
    camera_id: int,
    pan: float,
    tilt: float,
    zoom: float,
    cal: CameraCalibration | None = None,
) -> View:
    """A camera at a PTZ state with its active (or the given) calibration; 409 when none."""
    cam = get_camera(session, camera_id)
    cal = cal or active_calibration(session, camera_id)
    return view_of(session, cam, cal, session.get(Dem, cam.dem_id), pan, tilt, zoom)


def view_of(
    session: Session,
    cam: Camera,
    cal: CameraCalibration | None,
    dem: Dem | None,
    pan: float,
    tilt: float,
    zoom: float,
    at: datetime | None = None,
) -> View:
    """`view` of rows already at hand (e.g. a cached camera state), on the terrain in force
    at `at` (None: the newest); 409 without a calibration."""
    if cal is None:
        raise ConflictError(
            f"camera {cam.id} has no calibration; POST one to "
            f"/api/v1/cameras/{cam.id}/calibrations first"
        )
    intr, mount = to_models(cal)
    try:
        model = CameraModel.at_ptz(intr, mount, pan, tilt, zoom, cam.image_width, cam.image_height)
    except GeoError as exc:
        raise geo_error(exc) from exc
    # a camera whose measured pose error exceeds the threshold points no better than that
    pointing = max(cal.calibration_sigma_deg, cam.pose_error_deg or 0.0)
    sig = Sigmas(cal.pixel_sigma_px, pointing, dem.height_sigma_m if dem else 5.0)
    return View(cam, cal, site_for(session, cam, cal, dem, at), model, sig, at)


def _num(v: float) -> float | None:
    """JSON-safe float."""
    return None if not np.isfinite(v) else float(v)


def locate_points(v: View, points: list[list[float]]) -> list[dict[str, Any]]:
    """Ground position of each pixel: `range_m` slant and `ground_distance_m` horizontal
    distance from the camera (`distance_m`: deprecated alias of ground_distance_m)."""
    try:
        uv = check_pixels(v.model, np.asarray(points, float))
    except GeoError as exc:
        raise geo_error(exc) from exc
    loc = locate(v.site, v.model, uv, v.sigmas)
    out = []
    for i, st in enumerate(loc.status):
        ok = st == "located"
        ell = loc.ellipse[i]
        out.append(
            {
                "status": st,
                "latitude": _num(loc.lat[i]),
                "longitude": _num(loc.lon[i]),
                "height_m": _num(loc.height[i]),
                "range_m": _num(loc.range_m[i]),
                "ground_distance_m": _num(loc.distance_m[i]),
                "distance_m": _num(loc.distance_m[i]),  # deprecated alias, one release
                "incidence_deg": _num(loc.incidence_deg[i]),
                "grazing": bool(loc.grazing[i]) if ok else None,
                "uncertainty": {
                    "semi_major_m": _num(ell[0]),
                    "semi_minor_m": _num(ell[1]),
                    "azimuth_deg": _num(ell[2]),
                }
                if ok and np.isfinite(ell).all()
                else None,
            }
        )
    return out


def project_points(v: View, points: list[list[float]]) -> list[dict[str, Any]]:
    """Pixel of each [lon, lat, height?] point."""
    lon = np.array([p[0] for p in points], float)
    lat = np.array([p[1] for p in points], float)
    h = np.array([p[2] if len(p) > 2 and p[2] is not None else np.nan for p in points], float)
    pr = project(v.site, v.model, lon, lat, h)
    return [
        {
            "u": _num(pr.uv[i, 0]),
            "v": _num(pr.uv[i, 1]),
            "in_frame": bool(pr.in_frame[i]),
            "visible": bool(pr.visible[i]),
            "depth_m": _num(pr.depth[i]),
            "height_m": _num(pr.height[i]),
        }
        for i in range(len(points))
    ]


def footprint_geojson(v: View) -> dict[str, Any]:
    """The ground seen by the frame as a GeoJSON Feature."""
    poly = footprint(v.site, v.model)
    props = poly.pop("properties", {})
    az, el, hfov = v.model.view_angles()
    view = {"azimuth_deg": round(az, 3), "elevation_deg": round(el, 3), "hfov_deg": round(hfov, 3)}
    return {
        "type": "Feature",
        "geometry": poly,
        "properties": {"camera_id": v.camera.id, **view, **props},
    }


def overlay_items(session: Session, v: View) -> list[dict[str, Any]]:
    """Licensed areas of the camera's mines, all restricted zones and the mines' floor
    contours as pixel polylines."""
    items = []
    for m in v.camera.mines:
        items.append(
            {
                "kind": "licensed_area",
                "id": m.id,
                "name": m.name,
                "polylines": polygon_overlay(v.site, v.model, joined_rings(m.licensed_area)),
            }
        )
    for z in session.scalars(select(RestrictedZone)):
        items.append(
            {
                "kind": "restricted_zone",
                "id": z.id,
                "name": z.name,
                "polylines": polygon_overlay(v.site, v.model, joined_rings(z.area)),
            }
        )
    items.extend(floor_contours.overlay_items(session, v))  # licence floors (issue 19)
    return items


def overlay(session: Session, v: View) -> dict[str, Any]:
    """The boundaries (`overlay_items`), the level horizon and the terrain skyline."""
    return {
        "camera_id": v.camera.id,
        "image_width": v.model.width,
        "image_height": v.model.height,
        "items": overlay_items(session, v),
        "horizon": horizon(v.model),
        "skyline": skyline(v.site, v.model),
    }
