"""Pixel <-> ground for a camera: locate, project, footprint, overlay."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query
from pydantic import Field

from app.api.deps import DB, Reader
from app.api.params import Real
from app.api.schemas import In
from app.services import spatial

router = APIRouter(prefix="/cameras/{camera_id}", tags=["spatialization"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]
Coord = Annotated[float, Field(ge=-1e7, le=1e7)]


class Ptz(In):
    """A PTZ reading in the camera's own units."""

    pan: float = Field(ge=-3600, le=3600)
    tilt: float = Field(ge=-360, le=360)
    zoom: Real = Field(gt=0, le=1e4)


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


PanQ = Annotated[float, Query(ge=-3600, le=3600)]
TiltQ = Annotated[float, Query(ge=-360, le=360)]
ZoomQ = Annotated[Real, Query(gt=0, le=1e4)]


@router.post("/locate")
def locate(camera_id: Id, body: LocateIn, db: DB, _: Reader) -> dict[str, Any]:
    """Each pixel's ground point: status, position, range, incidence, 1-sigma ellipse."""
    v = spatial.view(db, camera_id, body.ptz.pan, body.ptz.tilt, body.ptz.zoom)
    return {"results": spatial.locate_points(v, body.points)}


@router.post("/project")
def project(camera_id: Id, body: ProjectIn, db: DB, _: Reader) -> dict[str, Any]:
    """Each ground point's pixel, whether it is in the frame and whether terrain hides it."""
    v = spatial.view(db, camera_id, body.ptz.pan, body.ptz.tilt, body.ptz.zoom)
    return {"results": spatial.project_points(v, body.points)}


@router.get("/footprint")
def footprint(
    camera_id: Id, pan: PanQ, tilt: TiltQ, zoom: ZoomQ, db: DB, _: Reader
) -> dict[str, Any]:
    """The ground the frame sees (GeoJSON Feature), bounded by max range where it sees sky."""
    return spatial.footprint_geojson(spatial.view(db, camera_id, pan, tilt, zoom))


@router.get("/overlay")
def overlay(
    camera_id: Id, pan: PanQ, tilt: TiltQ, zoom: ZoomQ, db: DB, _: Reader
) -> dict[str, Any]:
    """Licence and restricted-zone boundaries as pixel polylines with per-vertex visibility."""
    return spatial.overlay(db, spatial.view(db, camera_id, pan, tilt, zoom))
