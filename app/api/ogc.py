"""OGC API - Features (read-only) at /ogc, for QGIS, GDAL and any GIS."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import Field

from app.api.deps import DB, FeedReader, get_settings
from app.api.schemas import Out
from app.errors import InvalidError
from app.services import ogc_features as ogc
from app.services import ogc_html

router = APIRouter(prefix="/ogc", tags=["ogc api features"])


class OgcLink(Out):
    """A link of an OGC API document."""

    href: str
    rel: str
    type: str | None = None
    title: str | None = None


class OgcLanding(Out):
    """The landing page."""

    title: str
    description: str
    links: list[OgcLink]


class OgcConformance(Out):
    """The conformance classes the service implements."""

    conformsTo: list[str]  # noqa: N815 (the standard's name)


class OgcCollection(Out):
    """One collection: its CRS (Part 2) and links to its items."""

    id: str
    title: str
    description: str
    itemType: str  # noqa: N815
    extent: dict[str, Any]
    crs: list[str] = Field(description="CRS84 first, EPSG:4326, then the licences' own")
    storageCrs: str  # noqa: N815
    geometryType: str  # noqa: N815
    links: list[OgcLink]


class OgcCollections(Out):
    """Every collection."""

    links: list[OgcLink]
    collections: list[OgcCollection]
    crs: list[str]


class OgcFeature(Out):
    """One feature (GeoJSON), coordinates in the answer's Content-Crs."""

    type: Literal["Feature"]
    id: int
    geometry: dict[str, Any] | None
    properties: dict[str, Any]
    links: list[OgcLink] | None = None


class OgcFeatureCollection(Out):
    """A page of features with paging links."""

    type: Literal["FeatureCollection"]
    features: list[OgcFeature]
    numberMatched: int  # noqa: N815
    numberReturned: int  # noqa: N815
    timeStamp: str  # noqa: N815
    links: list[OgcLink]


class OgcGeoJSON(JSONResponse):
    """JSON sent as application/geo+json."""

    media_type = ogc.GEOJSON


HTML_TOO: dict[int | str, dict[str, Any]] = {
    200: {"content": {"text/html": {"schema": {"type": "string"}}}},
    400: {"description": "a parameter is invalid (it is named)"},
}
Fmt = Annotated[Literal["json", "html"] | None, Query(description="json (the default) or html")]
Key = Annotated[
    str | None,
    Query(max_length=200, description="a read-only API key, when PITWATCH_QUERY_KEYS is on"),
]
CrsQ = Annotated[str | None, Query(max_length=200, description="the CRS of the answer")]


def _fmt(request: Request, f: str | None) -> str:
    """html when asked for by `f` or by an Accept header that prefers it."""
    if f:
        return f
    accept = request.headers.get("accept", "")
    return "html" if "text/html" in accept and "json" not in accept else "json"


def _root(request: Request) -> str:
    """The service's base URL: PITWATCH_PUBLIC_URL when set (behind a proxy), else the
    request's own."""
    return (get_settings(request).public_url or str(request.base_url)).rstrip("/")


def _links(request: Request) -> ogc.Links:
    """Links back to /ogc with the request's query."""
    return ogc.Links(f"{_root(request)}/ogc", dict(request.query_params))


def _send(
    doc: dict[str, Any], fmt: str, page: Callable[[dict[str, Any]], str], media: str = ogc.JSON
) -> Response:
    """The document as JSON (of `media`) or as HTML."""
    if fmt == "html":
        return HTMLResponse(page(doc))
    return JSONResponse(doc, media_type=media)


def _bad(exc: InvalidError) -> JSONResponse:
    """A 400 naming the parameter (OGC API: invalid parameters are 400)."""
    detail = [{"loc": exc.loc, "msg": exc.message, "type": "value_error"}]
    return JSONResponse({"detail": detail}, status_code=400)


@router.get("", response_model=OgcLanding, responses=HTML_TOO)
def landing(request: Request, _: FeedReader, f: Fmt = None, key: Key = None) -> Response:
    """The landing page: links to the API definition, conformance and the collections."""
    doc = ogc.landing(_links(request), _fmt(request, f), _root(request))
    return _send(doc, _fmt(request, f), ogc_html.landing)


@router.get("/conformance", response_model=OgcConformance, responses=HTML_TOO)
def conformance(request: Request, _: FeedReader, f: Fmt = None, key: Key = None) -> Response:
    """Core, GeoJSON, HTML, OpenAPI 3.0 and CRS (Part 2)."""
    return _send(ogc.conformance(), _fmt(request, f), ogc_html.conformance)


@router.get("/collections", response_model=OgcCollections, responses=HTML_TOO)
def collections(
    request: Request, db: DB, _: FeedReader, f: Fmt = None, key: Key = None
) -> Response:
    """Mines, zones, cameras, camera footprints, open incidents and alarms, detections."""
    fmt = _fmt(request, f)
    return _send(
        ogc.collections(db, get_settings(request), _links(request), fmt), fmt, ogc_html.collections
    )


CollectionId = Annotated[str, Field(max_length=64)]


@router.get("/collections/{collection_id}", response_model=OgcCollection, responses=HTML_TOO)
def collection(
    collection_id: CollectionId,
    request: Request,
    db: DB,
    _: FeedReader,
    f: Fmt = None,
    key: Key = None,
) -> Response:
    """One collection, with the CRS its items can be had in."""
    fmt = _fmt(request, f)
    doc = ogc.collection(
        db, get_settings(request), _links(request), ogc.spec_of(collection_id), fmt
    )
    return _send(doc, fmt, ogc_html.collection)


@router.get(
    "/collections/{collection_id}/items",
    response_model=OgcFeatureCollection,
    response_class=OgcGeoJSON,
    responses=HTML_TOO,
)
def items(
    collection_id: CollectionId,
    request: Request,
    db: DB,
    _: FeedReader,
    bbox: Annotated[
        str | None, Query(max_length=400, description="minx,miny,maxx,maxy in bbox-crs")
    ] = None,
    bbox_crs: Annotated[str | None, Query(alias="bbox-crs", max_length=200)] = None,
    datetime: Annotated[
        str | None,
        Query(max_length=100, description="an instant, or an interval a/b with '..' open"),
    ] = None,
    limit: Annotated[int, Query(ge=1, description="1 to 1000; more is answered with 1000")] = 100,
    offset: Annotated[int, Query(ge=0, description="past the last match: an empty page")] = 0,
    crs: CrsQ = None,
    f: Fmt = None,
    key: Key = None,
) -> Response:
    """A page of features: `bbox`, `datetime`, `limit`/`offset` with next/prev links."""
    spec = ogc.spec_of(collection_id)
    fmt = _fmt(request, f)
    try:
        zone = get_settings(request).site_zone()
        q = ogc.query(db, spec, bbox, bbox_crs, datetime, limit, offset, crs, zone)
    except InvalidError as exc:
        return _bad(exc)
    doc = ogc.items(db, get_settings(request), _links(request), spec, q, fmt)
    answer = _send(doc, fmt, lambda d: ogc_html.items(d, spec.title), ogc.GEOJSON)
    answer.headers["Content-Crs"] = f"<{q.crs}>"
    return answer


@router.get(
    "/collections/{collection_id}/items/{feature_id}",
    response_model=OgcFeature,
    response_class=OgcGeoJSON,
    responses=HTML_TOO,
)
def item(
    collection_id: CollectionId,
    feature_id: Annotated[int, Field(ge=1, le=2**53)],
    request: Request,
    db: DB,
    _: FeedReader,
    crs: CrsQ = None,
    f: Fmt = None,
    key: Key = None,
) -> Response:
    """One feature."""
    spec = ogc.spec_of(collection_id)
    fmt = _fmt(request, f)
    try:
        doc, uri = ogc.item(db, get_settings(request), _links(request), spec, feature_id, crs, fmt)
    except InvalidError as exc:
        return _bad(exc)
    answer = _send(doc, fmt, lambda d: ogc_html.item(d, spec.title), ogc.GEOJSON)
    answer.headers["Content-Crs"] = f"<{uri}>"
    return answer
