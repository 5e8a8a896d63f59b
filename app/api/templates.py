"""The equipment-template library: silhouettes cut from evidence, listed, served, removed."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Response
from pydantic import Field

from app.api.deps import DB, Operator, Reader, get_settings
from app.api.params import CLASS_PATTERN, DbId, Id, Paging
from app.api.schemas import In, ListOf, Out
from app.config import Settings
from app.services import templates as tpl

router = APIRouter(prefix="/templates", tags=["templates"])
Cfg = Annotated[Settings, Depends(get_settings)]


class TemplateIn(In):
    """Which detection's box to cut, and as what class (default: the detection's)."""

    detection_id: DbId
    cls: str | None = Field(
        default=None, alias="class", pattern=CLASS_PATTERN, description="e.g. excavator"
    )


class TemplateOut(Out):
    """A silhouette of the library (its PNG at `png_url`)."""

    id: int
    cls: str = Field(serialization_alias="class")
    width: int = Field(description="of the PNG, pixels")
    height: int = Field(description="of the PNG, pixels")
    detection_id: int | None = Field(description="cut from this detection (null once deleted)")
    created_by: str
    created_at: datetime
    png_url: str


def _out(row: Any) -> dict[str, Any]:
    """A TemplateOut's fields."""
    return {
        "id": row.id,
        "cls": row.cls,
        "width": row.width,
        "height": row.height,
        "detection_id": row.detection_id,
        "created_by": row.created_by,
        "created_at": row.created_at,
        "png_url": f"/api/v1/templates/{row.id}.png",
    }


@router.post("", status_code=201, response_model=TemplateOut, response_model_by_alias=True)
def add_template(body: TemplateIn, db: DB, who: Operator, settings: Cfg) -> dict[str, Any]:
    """Cut a detection's box (with a few pixels of margin) from its frame into a grey
    silhouette (at most 128 px on its long side); 422 when the detection has no frame, 409
    when the library is full or already holds it."""
    row = tpl.create(db, body.detection_id, body.cls, who.actor, settings.evidence_window_s)
    db.commit()
    return _out(row)


@router.get("", response_model=ListOf[TemplateOut], response_model_by_alias=True)
def list_templates(
    db: DB,
    _: Reader,
    page: Paging,
    cls: Annotated[str | None, Query(alias="class", pattern=CLASS_PATTERN)] = None,
) -> dict[str, Any]:
    """The library in id order, of one class when `class` is given."""
    rows, nxt = tpl.listing(db, cls, page.cursor, page.limit)
    return {"items": [_out(r) for r in rows], "next_cursor": nxt}


@router.get(
    "/{template_id}.png",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}, "description": "the grey silhouette"}},
)
def template_png(template_id: Id, db: DB, _: Reader) -> Response:
    """A template's silhouette."""
    row = tpl.get(db, template_id)
    return Response(row.png, media_type="image/png", headers={"Cache-Control": "private"})


@router.delete("/{template_id}", status_code=204)
def delete_template(template_id: Id, db: DB, who: Operator) -> Response:
    """Remove a template from the library (supervisors and admins, audited)."""
    tpl.delete(db, template_id, who.actor)
    db.commit()
    return Response(status_code=204)
