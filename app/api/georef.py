"""Pixel <-> ground for a camera: locate, project, footprint, overlay."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter
from pydantic import Field

from app.api.deps import DB, Reader
from app.api.params import Id, PanQ, Ptz, TiltQ, ZoomQ
from app.api.schemas import In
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


@router.post("/locate")
def locate(camera_id: Id, body: LocateIn, db: DB, _: Reader) -> dict[str, Any]:
    """Each pixel's ground point: status, position, range, incidence, 1-sigma ellipse."""
    v = views.view(db, camera_id, body.ptz.pan, body.ptz.tilt, body.ptz.zoom)
    return {"results": views.locate_points(v, body.points)}


@router.post("/project")
def project(camera_id: Id, body: ProjectIn, db: DB, _: Reader) -> dict[str, Any]:
    """Each ground point's pixel, whether it is in the frame and whether terrain hides it."""
    v = views.view(db, camera_id, body.ptz.pan, body.ptz.tilt, body.ptz.zoom)
    return {"results": views.project_points(v, body.points)}


@router.get("/footprint")
def footprint(
    camera_id: Id, pan: PanQ, tilt: TiltQ, zoom: ZoomQ, db: DB, _: Reader
) -> dict[str, Any]:
    """The ground the frame sees (GeoJSON Feature), bounded by max range where it sees sky."""
    return views.footprint_geojson(views.view(db, camera_id, pan, tilt, zoom))


@router.get("/overlay")
def overlay(
    camera_id: Id, pan: PanQ, tilt: TiltQ, zoom: ZoomQ, db: DB, _: Reader
) -> dict[str, Any]:
    """Licence and restricted-zone boundaries as pixel polylines with per-vertex visibility."""
    return views.overlay(db, views.view(db, camera_id, pan, tilt, zoom))
