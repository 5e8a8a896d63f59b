"""OGC API - Features (Parts 1 and 2) documents: landing page, conformance, collections,
items with bbox / datetime / offset paging and links, single items, CRS."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, tzinfo
from typing import Any
from urllib.parse import urlencode

import numpy as np
import shapely
from shapely.geometry import shape
from shapely.geometry.base import BaseGeometry
from sqlalchemy.orm import Session

from app.config import Settings
from app.errors import NotFoundError
from app.geo import ogc_crs
from app.services import ogc_query
from app.services.ogc_collections import SPECS, Item, Prefilter, Spec, crs_list

GEOJSON = "application/geo+json"
JSON = "application/json"
HTML = "text/html"
CONFORMANCE = [
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/core",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/geojson",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/html",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/oas30",
    "http://www.opengis.net/spec/ogcapi-features-2/1.0/conf/crs",
]
WORLD = [-180.0, -90.0, 180.0, 90.0]


@dataclass(frozen=True)
class Links:
    """How to write links back to this service: its base URL and the request's query."""

    base: str  # e.g. http://host:8000/ogc
    params: dict[str, str]  # the request's query parameters

    def url(self, path: str, fmt: str | None = None, **params: Any) -> str:
        """A link to `path` keeping the request's `key` (so query-key clients stay in)."""
        q = {k: v for k, v in {**self._keep(), **params}.items() if v is not None}
        if fmt:
            q["f"] = fmt
        return f"{self.base}{path}" + (f"?{urlencode(q)}" if q else "")

    def _keep(self) -> dict[str, str]:
        """The parameters every link carries."""
        return {"key": self.params["key"]} if "key" in self.params else {}

    def same(self, path: str, fmt: str | None, **changes: Any) -> str:
        """This request's own URL with `changes` (None removes one)."""
        q = {k: v for k, v in self.params.items() if k != "f"}
        q.update(changes)
        return self.url(path, fmt, **q)


def _link(href: str, rel: str, media: str, title: str) -> dict[str, Any]:
    """One link object."""
    return {"href": href, "rel": rel, "type": media, "title": title}


def _alternates(ln: Links, path: str, fmt: str, media: str) -> list[dict[str, Any]]:
    """self in this format, alternate in the other."""
    html = fmt == "html"
    return [
        _link(ln.same(path, fmt), "self", HTML if html else media, "this document"),
        _link(
            ln.same(path, "json" if html else "html"),
            "alternate",
            media if html else HTML,
            "this document as " + ("JSON" if html else "HTML"),
        ),
    ]


def landing(ln: Links, fmt: str, root: str) -> dict[str, Any]:
    """The landing page."""
    return {
        "title": "PitWatch OGC API - Features",
        "description": "Mines, restricted zones, cameras and their footprints, open "
        "incidents and alarms, recent detections (read-only)",
        "links": [
            *_alternates(ln, "", fmt, JSON),
            _link(
                f"{root}/openapi.json",
                "service-desc",
                "application/vnd.oai.openapi+json;version=3.0",
                "the API definition",
            ),
            _link(f"{root}/docs", "service-doc", HTML, "the API documentation"),
            _link(ln.url("/conformance"), "conformance", JSON, "conformance classes"),
            _link(ln.url("/collections"), "data", JSON, "the collections"),
        ],
    }


def conformance() -> dict[str, Any]:
    """The conformance classes."""
    return {"conformsTo": CONFORMANCE}


def spec_of(collection_id: str) -> Spec:
    """A collection's spec or NotFoundError."""
    spec = SPECS.get(collection_id)
    if spec is None:
        raise NotFoundError(f"no collection {collection_id!r}; see /ogc/collections")
    return spec


def _extent(s: Session, settings: Settings, spec: Spec) -> list[float]:
    """The lon/lat bounds of the collection's features (the world when not read whole)."""
    if not spec.extent:
        return WORLD
    if spec.points is not None:
        box = spec.points.bounds(s, settings)
        return WORLD if box is None else [round(v, 9) for v in box]
    geoms = [shape(it.geometry) for it in spec.rows(s, settings, None, Prefilter()) if it.geometry]
    if not geoms:
        return WORLD
    return [round(v, 9) for v in _across(shapely.GeometryCollection(geoms))]


def _east(xy: np.ndarray) -> np.ndarray:
    """Longitudes west of Greenwich moved 360° east."""
    return np.column_stack([np.where(xy[:, 0] < 0, xy[:, 0] + 360, xy[:, 0]), xy[:, 1]])


def _across(geoms: BaseGeometry) -> tuple[float, float, float, float]:
    """The bounds of `geoms`; when they are narrower seen across the antimeridian (a licence
    on both sides of 180°), minx > maxx as OGC API - Features allows."""
    x0, y0, x1, y1 = geoms.bounds
    if x1 - x0 <= 180:
        return x0, y0, x1, y1
    e0, _, e1, _ = shapely.transform(geoms, _east).bounds
    if e1 - e0 >= x1 - x0:
        return x0, y0, x1, y1
    return e0, y0, (e1 - 360 if e1 > 180 else e1), y1


def collection(
    s: Session, settings: Settings, ln: Links, spec: Spec, fmt: str = "json"
) -> dict[str, Any]:
    """One collection's description."""
    path = f"/collections/{spec.id}"
    return {
        "id": spec.id,
        "title": spec.title,
        "description": spec.description,
        "itemType": "feature",
        "extent": {"spatial": {"bbox": [_extent(s, settings, spec)], "crs": ogc_crs.CRS84}},
        "crs": crs_list(s, spec),
        "storageCrs": ogc_crs.CRS84,
        "geometryType": spec.geometry,
        "links": [
            *_alternates(ln, path, fmt, JSON),
            _link(ln.url(f"{path}/items", "json"), "items", GEOJSON, f"{spec.title} as GeoJSON"),
            _link(ln.url(f"{path}/items", "html"), "items", HTML, f"{spec.title} as HTML"),
        ],
    }


def collections(s: Session, settings: Settings, ln: Links, fmt: str) -> dict[str, Any]:
    """Every collection."""
    return {
        "links": _alternates(ln, "/collections", fmt, JSON),
        "collections": [collection(s, settings, ln, spec) for spec in SPECS.values()],
        "crs": [ogc_crs.CRS84, ogc_crs.WGS84_URI],
    }


def _feature(item: Item, crs: str) -> dict[str, Any]:
    """An item as a GeoJSON Feature in `crs`."""
    geom = item.geometry
    if geom is not None and crs != ogc_crs.CRS84:
        own = item.link if item.source_crs and ogc_crs.uri_of(item.source_crs) == crs else None
        geom = ogc_crs.reproject(geom, crs, own)
    return {"type": "Feature", "id": item.id, "geometry": geom, "properties": item.properties}


def _allowed(s: Session, spec: Spec) -> list[str]:
    """The CRS URIs `crs=` may name for this collection."""
    return crs_list(s, spec)


def query(
    s: Session,
    spec: Spec,
    bbox: str | None,
    bbox_crs: str | None,
    when: str | None,
    limit: int,
    offset: int,
    crs: str | None,
    zone: tzinfo | None = None,
) -> ogc_query.Query:
    """Parse an items request for this collection (InvalidError names the parameter)."""
    allowed = _allowed(s, spec)
    return ogc_query.make_query(bbox, bbox_crs, when, limit, offset, crs, allowed, zone)


def _prefilter(q: ogc_query.Query) -> Prefilter:
    """The query's lon/lat ranges and time range for the database."""
    start, end = q.when if q.when is not None else (None, None)
    return Prefilter(q.boxes(), start, end)


def _page(s: Session, settings: Settings, spec: Spec, q: ogc_query.Query) -> tuple[list[Item], int]:
    """The page's items and how many match: in SQL for points, else read and tested here."""
    if spec.points is not None:
        return spec.points.page(s, settings, _prefilter(q), q.offset, q.limit)
    zone = settings.site_zone()
    hits = [
        it
        for it in spec.rows(s, settings, None, _prefilter(q))
        if q.hits(it.geometry)
        and (
            q.when is None
            or not spec.temporal
            or ogc_query.overlaps(q.when, it.start, it.end, zone)
        )
    ]
    return hits[q.offset : q.offset + q.limit], len(hits)


def items(
    s: Session, settings: Settings, ln: Links, spec: Spec, q: ogc_query.Query, fmt: str
) -> dict[str, Any]:
    """One page of a collection's features, with numberMatched and paging links."""
    page, matched = _page(s, settings, spec, q)
    path = f"/collections/{spec.id}/items"
    media = HTML if fmt == "html" else GEOJSON
    links = _alternates(ln, path, fmt, GEOJSON)
    if q.offset + len(page) < matched:
        links.append(
            _link(ln.same(path, fmt, offset=q.offset + q.limit), "next", media, "next page")
        )
    if q.offset > 0:
        prev = max(0, min(q.offset, matched) - q.limit)
        links.append(_link(ln.same(path, fmt, offset=prev), "prev", media, "previous page"))
    links.append(_link(ln.url(f"/collections/{spec.id}"), "collection", JSON, spec.title))
    return {
        "type": "FeatureCollection",
        "features": [_feature(it, q.crs) for it in page],
        "numberMatched": matched,
        "numberReturned": len(page),
        "timeStamp": datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z"),
        "links": links,
    }


def item(
    s: Session, settings: Settings, ln: Links, spec: Spec, fid: int, crs: str | None, fmt: str
) -> tuple[dict[str, Any], str]:
    """One feature (and the CRS URI of its coordinates) or NotFoundError."""
    uri = ogc_query.make_query(None, None, None, 1, 0, crs, _allowed(s, spec)).crs
    found = next(iter(spec.rows(s, settings, fid, Prefilter())), None)
    if found is None:
        raise NotFoundError(f"no feature {fid} in {spec.id}")
    feature = _feature(found, uri)
    path = f"/collections/{spec.id}/items/{fid}"
    feature["links"] = [
        *_alternates(ln, path, fmt, GEOJSON),
        _link(ln.url(f"/collections/{spec.id}"), "collection", JSON, spec.title),
    ]
    return feature, uri
