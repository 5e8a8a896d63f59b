"""CRS of OGC API - Features Part 2: CRS URIs, axis order, reprojection of WGS84 GeoJSON."""

from __future__ import annotations

import re
from functools import lru_cache
from typing import Any

import numpy as np
import shapely
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError, ProjError
from shapely.geometry import mapping, shape

from app.geo.datums import DatumLink
from app.geo.errors import GeoError

CRS84 = "http://www.opengis.net/def/crs/OGC/1.3/CRS84"
EPSG_URI = "http://www.opengis.net/def/crs/EPSG/0/{code}"
WGS84_URI = EPSG_URI.format(code=4326)
_EPSG = re.compile(r"^(?:https?://www\.opengis\.net/def/crs/EPSG/0/|EPSG:)(\d{3,6})$", re.I)
_CRS84 = ("http://www.opengis.net/def/crs/OGC/1.3/CRS84", "OGC:CRS84", "CRS84")


def uri_of(label: str) -> str | None:
    """The OGC URI of a stored CRS label ('EPSG:4547'), None when it has no EPSG code."""
    m = _EPSG.match(label.strip())
    if m:
        return EPSG_URI.format(code=int(m.group(1)))
    try:
        code = CRS.from_user_input(label).to_epsg()
    except CRSError:
        return None
    return EPSG_URI.format(code=code) if code else None


def normalise(uri: str, field: str) -> str:
    """The canonical URI of a `crs` / `bbox-crs` value (CRS84 or an EPSG URI)."""
    text = uri.strip().strip("[]")
    if text in _CRS84 or text.upper() in ("OGC:CRS84", "CRS84"):
        return CRS84
    m = _EPSG.match(text)
    if not m:
        raise GeoError(f"{field} must be a CRS URI such as {CRS84} or {WGS84_URI}", field)
    uri_ = EPSG_URI.format(code=int(m.group(1)))
    try:
        crs_of(uri_)
    except CRSError as exc:
        raise GeoError(f"{field}: EPSG:{m.group(1)} is not a known CRS", field) from exc
    return uri_


@lru_cache(maxsize=64)
def crs_of(uri: str) -> CRS:
    """The pyproj CRS of a canonical URI."""
    return CRS.from_user_input("OGC:CRS84" if uri == CRS84 else f"EPSG:{uri.rsplit('/', 1)[1]}")


@lru_cache(maxsize=64)
def north_first(uri: str) -> bool:
    """Whether the CRS's authority axis order starts with north/latitude (EPSG:4326, GK)."""
    axes = crs_of(uri).axis_info
    return bool(axes) and axes[0].direction.lower() in ("north", "south")


@lru_cache(maxsize=64)
def _to(uri: str) -> Transformer:
    """WGS84 lon/lat -> the CRS's (easting, northing)."""
    return Transformer.from_crs("OGC:CRS84", crs_of(uri), always_xy=True)


@lru_cache(maxsize=64)
def _from(uri: str) -> Transformer:
    """The CRS's (easting, northing) -> WGS84 lon/lat."""
    return Transformer.from_crs(crs_of(uri), "OGC:CRS84", always_xy=True)


def reproject(geometry: dict[str, Any], uri: str, link: dict[str, Any] | None = None) -> Any:
    """A WGS84 GeoJSON geometry in the CRS of `uri`, in its authority axis order.

    `link` is a stored DatumLink record of that same CRS (a licence's own transformation):
    when given, its exact inverse is used, so a licence comes back in the coordinates it
    was imported in."""
    if uri == CRS84:
        return geometry
    geom = shape(geometry)
    datum = None
    if link is not None and link.get("pipeline"):
        try:
            datum = DatumLink.from_record(crs_of(uri), link)
            datum.forward()
        except GeoError:
            datum = None  # an unreadable stored record: the plain PROJ transformation
    if datum is not None:
        own: DatumLink = datum

        def fwd(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return own.from_wgs84(x, y)
    else:
        tr = _to(uri)

        def fwd(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            ex, ny = tr.transform(x, y)
            return np.asarray(ex), np.asarray(ny)

    swap = north_first(uri)

    def coords(xy: np.ndarray) -> np.ndarray:
        a, b = fwd(xy[:, 0], xy[:, 1])
        return np.column_stack([b, a] if swap else [a, b])

    return mapping(shapely.transform(geom, coords))


def bbox_to_wgs84(values: list[float], uri: str) -> tuple[float, float, float, float]:
    """A bbox (4 or 6 numbers, in the axis order of `uri`) as lon/lat bounds."""
    if len(values) == 6:
        values = [values[0], values[1], values[3], values[4]]
    a, b, c, d = values
    if north_first(uri):
        a, b, c, d = b, a, d, c
    if uri in (CRS84, WGS84_URI):
        return a, b, c, d
    if a > c or b > d:
        raise GeoError("bbox: the lower corner must come first", "bbox")
    try:
        lon0, lat0, lon1, lat1 = _from(uri).transform_bounds(a, b, c, d, densify_pts=21)
    except ProjError as exc:
        raise GeoError(f"bbox cannot be transformed from {uri}: {exc}", "bbox") from exc
    return float(lon0), float(lat0), float(lon1), float(lat1)
