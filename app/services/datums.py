"""Datum transformations in use cases: a request's site transformation, the named registry,
and the datum policy's limit from the settings."""

from __future__ import annotations

import re
from typing import Any

from pyproj import CRS
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.config import get_settings
from app.db import audit
from app.db.lookup import delete_audited, get_or_404, page_of
from app.db.models import SiteTransformation as SiteRow
from app.errors import ConflictError, InvalidError, loc_of
from app.geo.crs import parse_crs
from app.geo.datums import DatumLink, SiteTransformation, link_for
from app.geo.errors import GeoError

FIELDS = ("towgs84", "convention", "pipeline", "site_transformation")
NAME = re.compile(r"^[\w .:()+-]{1,100}$")


def max_error_m() -> float:
    """The largest transformation error the datum policy accepts (PITWATCH_DATUM_MAX_ERROR_M)."""
    return get_settings().datum_max_error_m


def _site(row: SiteRow) -> SiteTransformation:
    """The geo value of a registered row."""
    return SiteTransformation(
        tuple(row.towgs84) if row.towgs84 is not None else None,
        row.convention or "position_vector",
        row.pipeline,
        row.name,
        row.accuracy_m,
    )


def site_from_request(
    session: Session, data: dict[str, Any], loc: tuple[str | int, ...] = ("body",)
) -> SiteTransformation | None:
    """The site transformation a request gives (`towgs84`, `pipeline` or a registered
    `site_transformation` name), or None; InvalidError naming the field."""
    given = [k for k in ("towgs84", "pipeline", "site_transformation") if data.get(k) is not None]
    if len(given) > 1:
        raise InvalidError(f"give only one of {given}", [*loc, given[1]])
    if data.get("convention") is not None and data.get("towgs84") is None:
        raise InvalidError("convention goes with towgs84", [*loc, "convention"])
    if not given:
        return None
    if given[0] == "site_transformation":
        name = str(data["site_transformation"])
        row = session.scalar(select(SiteRow).where(SiteRow.name == name))
        if row is None:
            raise InvalidError(
                f"no site transformation named {name!r}; register it at "
                "/api/v1/datums/site-transformations",
                [*loc, "site_transformation"],
            )
        return _site(row)
    try:
        return SiteTransformation(
            tuple(data["towgs84"]) if data.get("towgs84") is not None else None,
            data.get("convention") or "position_vector",
            data.get("pipeline"),
        )
    except GeoError as exc:
        raise InvalidError(exc.message, [*loc, *loc_of(exc.field)]) from exc


def check(
    session: Session, crs_text: str, points: list[list[float]], data: dict[str, Any]
) -> DatumLink:
    """What transformation data at `points` in `crs_text` would get (a dry run)."""
    site = site_from_request(session, data)
    try:
        crs = parse_crs(crs_text, "crs")
        xs = [p[0] for p in points]
        ys = [p[1] for p in points]
        return link_for(crs, xs, ys, site, max_error_m())
    except GeoError as exc:
        raise InvalidError(exc.message, ["body", *loc_of(exc.field)]) from exc


def create_site_transformation(session: Session, data: dict[str, Any], actor: str) -> SiteRow:
    """Register a named site transformation (its parameters are checked, not its CRS)."""
    name = str(data["name"]).strip()
    if not NAME.match(name):
        raise InvalidError(
            "name may hold letters, digits, spaces and . : ( ) + - _ (1-100)", ["body", "name"]
        )
    if session.scalar(select(SiteRow.id).where(SiteRow.name == name)) is not None:
        raise ConflictError(f"a site transformation named {name!r} exists")
    try:
        site = SiteTransformation(
            tuple(data["towgs84"]) if data.get("towgs84") is not None else None,
            data.get("convention") or "position_vector",
            data.get("pipeline"),
            name,
            data.get("accuracy_m"),
        )
    except GeoError as exc:
        raise InvalidError(exc.message, ["body", *loc_of(exc.field)]) from exc
    if data.get("convention") is not None and site.towgs84 is None:
        raise InvalidError("convention goes with towgs84", ["body", "convention"])
    if data.get("crs"):
        # optionally prove it on points of the CRS it is meant for
        pts = data.get("points") or []
        if not pts:
            raise InvalidError("give points (x, y in crs) to prove it on", ["body", "points"])
        try:
            crs: CRS = parse_crs(str(data["crs"]), "crs")
            link_for(crs, [p[0] for p in pts], [p[1] for p in pts], site)
        except GeoError as exc:
            raise InvalidError(exc.message, ["body", *loc_of(exc.field)]) from exc
    row = SiteRow(
        name=name,
        description=data.get("description") or "",
        towgs84=list(site.towgs84) if site.towgs84 is not None else None,
        convention=site.convention if site.towgs84 is not None else None,
        pipeline=site.pipeline,
        accuracy_m=site.accuracy_m,
        created_by=actor,
    )
    session.add(row)
    try:
        session.flush()
    except IntegrityError as exc:  # the same name registered at the same moment
        session.rollback()
        raise ConflictError(f"a site transformation named {name!r} exists") from exc
    audit.record(
        session, actor, "site_transformation.create", "site_transformation", row.id, site.record()
    )
    return row


def get_site_transformation(session: Session, row_id: int) -> SiteRow:
    """One registered site transformation or NotFoundError."""
    return get_or_404(session, SiteRow, row_id, "site transformation")


def delete_site_transformation(session: Session, row_id: int, actor: str) -> None:
    """Forget a name; objects stored with it keep their own copy of the parameters."""
    row = get_site_transformation(session, row_id)
    details = {"name": row.name}
    delete_audited(
        session, row, actor, "site_transformation.delete", "site_transformation", details
    )


def list_site_transformations(
    session: Session, cursor: str | None, limit: int
) -> tuple[list[SiteRow], str | None]:
    """One page of registered site transformations."""
    return page_of(session, SiteRow, cursor, limit)
