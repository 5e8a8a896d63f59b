"""Pixel <-> ground for a camera: locate, project, footprint, overlay."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter
from pydantic import Field

from app.api.deps import DB, Reader
from app.api.params import Id, PanQ, Ptz, TiltQ, ZoomQ
from app.api.schemas import In, Out, Uncertainty, deprecated_alias
from app.services import views

router = APIRouter(prefix="/cameras/{camera_id}", tags=["spatialization"])
Coord = Annotated[float, Field(ge=-1e7, le=1e7)]


class LocateIn(In):
    """Pixels to place on the ground."""

    ptz: Ptz
    points: list[Annotated[list[Coord], Field(min_length=2, max_length=2)]] = Field(
        min_length=1, max_length=10000
    )


class ProjectIn(In):
    """Ground points [lon, lat] or [lon, lat, height] to place in the picture."""

    ptz: Ptz
    points: list[
        Annotated[list[Annotated[float, Field(ge=-1e5, le=1e5)]], Field(min_length=2, max_length=3)]
    ] = Field(min_length=1, max_length=10000)


class LocatedPoint(Out):
    """Where one pixel looks on the terrain (null fields where it found no ground)."""

    status: Literal["located", "sky", "out_of_dem", "no_data", "below_terrain"]
    latitude: float | None
    longitude: float | None
    height_m: float | None
    range_m: float | None = Field(description="slant range from the camera")
    ground_distance_m: float | None = Field(description="horizontal distance from the camera")
    distance_m: float | None = deprecated_alias("ground_distance_m")
    incidence_deg: float | None = Field(description="angle between the ray and the terrain")
    grazing: bool | None = Field(description="the ray meets the ground at a grazing angle")
    uncertainty: Uncertainty | None


class LocateOut(Out):
    """One result per pixel, in order."""

    results: list[LocatedPoint]


class ProjectedPoint(Out):
    """Where one ground point appears in the picture."""

    u: float | None
    v: float | None
    in_frame: bool
    visible: bool = Field(description="not hidden by terrain")
    depth_m: float | None = Field(description="distance along the optical axis")
    height_m: float | None = Field(description="the point's height (the terrain's if not sent)")


class ProjectOut(Out):
    """One result per ground point, in order."""

    results: list[ProjectedPoint]


class FootprintPolygon(Out):
    """A GeoJSON Polygon of [lon, lat] (no rings when the frame sees only sky)."""

    type: Literal["Polygon"]
    coordinates: list[list[list[float]]]


class FootprintProperties(Out):
    """The camera, the view direction, and how much of the border found ground."""

    camera_id: int
    azimuth_deg: float
    elevation_deg: float
    hfov_deg: float
    located_fraction: float | None = Field(
        default=None, description="share of border rays that hit ground"
    )
    max_range_m: float | None = Field(default=None, description="where sky rays are cut off")
    sky_only: bool | None = Field(default=None, description="present (true) when it sees no ground")


class Footprint(Out):
    """The ground seen by a frame as a GeoJSON Feature."""

    type: Literal["Feature"]
    geometry: FootprintPolygon
    properties: FootprintProperties


class Polyline(Out):
    """A pixel polyline with per-vertex visibility (false: hidden by terrain)."""

    points: list[list[float]] = Field(description="[u, v] pixels")
    visible: list[bool]


class OverlayItem(Out):
    """A licensed area, restricted zone or licence floor contour drawn into the frame."""

    kind: Literal["licensed_area", "restricted_zone", "floor_contour"]
    id: int = Field(description="the mine or zone")
    name: str
    polylines: list[Polyline]
    mine_id: int | None = Field(default=None, description="floor_contour: the mine")
    part: int | None = Field(
        default=None, description="floor_contour: the polygon part of the licence (0-based)"
    )
    elevation_m: float | None = Field(
        default=None,
        description="floor_contour: the floor (min_elevation_m) whose terrain contour this is",
    )


class Overlay(Out):
    """Boundaries, level horizon and terrain skyline in the frame's pixels."""

    camera_id: int
    image_width: int
    image_height: int
    items: list[OverlayItem]
    horizon: list[Polyline]
    skyline: list[list[float]] = Field(description="per column, the lowest sky pixel [u, v]")


@router.post("/locate", response_model=LocateOut)
def locate(camera_id: Id, body: LocateIn, db: DB, _: Reader) -> dict[str, Any]:
    """Each pixel's ground point: status, position, range, incidence, 1-sigma ellipse."""
    v = views.view(db, camera_id, body.ptz.pan, body.ptz.tilt, body.ptz.zoom)
    return {"results": views.locate_points(v, body.points)}


@router.post("/project", response_model=ProjectOut)
def project(camera_id: Id, body: ProjectIn, db: DB, _: Reader) -> dict[str, Any]:
    """Each ground point's pixel, whether it is in the frame and whether terrain hides it."""
    v = views.view(db, camera_id, body.ptz.pan, body.ptz.tilt, body.ptz.zoom)
    return {"results": views.project_points(v, body.points)}


@router.get("/footprint", response_model=Footprint, response_model_exclude_unset=True)
def footprint(
    camera_id: Id, pan: PanQ, tilt: TiltQ, zoom: ZoomQ, db: DB, _: Reader
) -> dict[str, Any]:
    """The ground the frame sees (GeoJSON Feature), bounded by max range where it sees sky."""
    return views.footprint_geojson(views.view(db, camera_id, pan, tilt, zoom))


@router.get("/overlay", response_model=Overlay)
def overlay(
    camera_id: Id, pan: PanQ, tilt: TiltQ, zoom: ZoomQ, db: DB, _: Reader
) -> dict[str, Any]:
    """Licence and restricted-zone boundaries as pixel polylines with per-vertex visibility."""
    return views.overlay(db, views.view(db, camera_id, pan, tilt, zoom))
