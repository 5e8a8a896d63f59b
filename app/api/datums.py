"""Datum transformations: a dry run of the policy, and the registry of site transformations."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter
from fastapi.responses import Response
from pydantic import Field

from app.api.deps import DB, Admin, Reader
from app.api.params import DatumFields, DatumTransformationOut, Id, Paging
from app.api.schemas import In, ListOf, Out
from app.services import datums as datum_service

router = APIRouter(prefix="/datums", tags=["datums"])


class CheckIn(DatumFields):
    """A CRS, some of the data's positions in it, and optionally the site's transformation."""

    crs: str = Field(min_length=1, max_length=20000)
    points: list[Annotated[list[float], Field(min_length=2, max_length=3)]] = Field(
        min_length=1,
        max_length=10000,
        description="[x, y] positions (easting first) that choose the regional transformation",
    )


class SiteTransformationIn(In):
    """A named site transformation: Helmert parameters or a PROJ pipeline to WGS84."""

    name: str = Field(min_length=1, max_length=100)
    description: str = Field(default="", max_length=5000)
    towgs84: list[Annotated[float, Field(strict=True)]] | None = Field(
        default=None, min_length=3, max_length=7
    )
    convention: Literal["position_vector", "coordinate_frame"] | None = None
    pipeline: str | None = Field(default=None, min_length=1, max_length=4000)
    accuracy_m: float | None = Field(
        default=None,
        ge=0,
        le=10000,
        strict=True,
        description="the accuracy the site's survey states",
    )
    crs: str | None = Field(
        default=None, max_length=20000, description="optional: prove it on this CRS ..."
    )
    points: list[Annotated[list[float], Field(min_length=2, max_length=3)]] = Field(
        default_factory=list, max_length=1000, description="... at these [x, y] positions"
    )


class SiteTransformationOut(Out):
    """A registered site transformation."""

    id: int
    name: str
    description: str
    towgs84: list[float] | None
    convention: str | None
    pipeline: str | None
    accuracy_m: float | None
    created_by: str
    created_at: datetime


@router.post("/check", response_model=DatumTransformationOut)
def check(body: CheckIn, db: DB, _: Reader) -> dict[str, Any]:
    """The transformation data in `crs` at `points` would be stored with, or the 422 it gets."""
    data = body.model_dump()
    return datum_service.check(db, body.crs, body.points, data).record()


@router.post("/site-transformations", response_model=SiteTransformationOut, status_code=201)
def create_site_transformation(body: SiteTransformationIn, db: DB, who: Admin) -> Any:
    """Register a site transformation once; DEMs, mines and zones then name it."""
    row = datum_service.create_site_transformation(db, body.model_dump(), who.actor)
    db.commit()
    return row


@router.get("/site-transformations", response_model=ListOf[SiteTransformationOut])
def list_site_transformations(db: DB, _: Reader, page: Paging) -> dict[str, Any]:
    """All registered site transformations."""
    items, nxt = datum_service.list_site_transformations(db, page.cursor, page.limit)
    return {"items": items, "next_cursor": nxt}


@router.get("/site-transformations/{row_id}", response_model=SiteTransformationOut)
def get_site_transformation(row_id: Id, db: DB, _: Reader) -> Any:
    """One registered site transformation."""
    return datum_service.get_site_transformation(db, row_id)


@router.delete("/site-transformations/{row_id}", status_code=204)
def delete_site_transformation(row_id: Id, db: DB, who: Admin) -> Response:
    """Forget a name (stored objects keep their own copy of its parameters)."""
    datum_service.delete_site_transformation(db, row_id, who.actor)
    db.commit()
    return Response(status_code=204)
