"""The query of an OGC API - Features items request: bbox, datetime, paging, crs."""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, date, datetime, timedelta, tzinfo
from typing import Any

import shapely
from shapely.geometry import box, shape
from shapely.geometry.base import BaseGeometry

from app.errors import InvalidError
from app.geo import ogc_crs
from app.geo.errors import GeoError

Interval = tuple[datetime | None, datetime | None]
MAX_LIMIT = 1000  # a larger limit is answered with pages of this many


def _geo(exc: GeoError, name: str) -> InvalidError:
    """A GeoError as an InvalidError naming the query parameter."""
    return InvalidError(exc.message, ["query", exc.field or name])


def crs_uri(value: str | None, name: str = "crs") -> str:
    """The canonical URI of a crs parameter (CRS84 when not given)."""
    if value is None or not value.strip():
        return ogc_crs.CRS84
    try:
        return ogc_crs.normalise(value, name)
    except GeoError as exc:
        raise _geo(exc, name) from exc


def parse_bbox(
    text: str | None, bbox_crs: str | None, allowed: list[str] | None = None
) -> BaseGeometry | None:
    """The bbox as lon/lat shapely geometry (two boxes across the antimeridian), or None;
    bbox-crs must be one of `allowed` (the collection's CRS) when given."""
    if text is None:
        if bbox_crs is not None:
            raise InvalidError("bbox-crs is given without bbox", ["query", "bbox-crs"])
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise InvalidError(
            "bbox must be 4 or 6 comma-separated numbers", ["query", "bbox"]
        ) from exc
    if len(values) not in (4, 6) or not all(math.isfinite(v) for v in values):
        raise InvalidError("bbox must be 4 or 6 comma-separated numbers", ["query", "bbox"])
    uri = crs_uri(bbox_crs, "bbox-crs")
    if allowed is not None and uri not in allowed:
        raise InvalidError(
            f"bbox-crs {bbox_crs!r} is not offered here; use one of {allowed}",
            ["query", "bbox-crs"],
        )
    try:
        lon0, lat0, lon1, lat1 = ogc_crs.bbox_to_wgs84(values, uri)
    except GeoError as exc:
        raise _geo(exc, "bbox") from exc
    if not (-90 <= lat0 <= lat1 <= 90) or not (-180 <= lon0 <= 180 and -180 <= lon1 <= 180):
        raise InvalidError(
            "bbox is outside lon -180..180, lat -90..90 or upside down", ["query", "bbox"]
        )
    if lon0 > lon1:  # crosses the antimeridian
        return shapely.union(box(lon0, lat0, 180, lat1), box(-180, lat0, lon1, lat1))
    return box(lon0, lat0, lon1, lat1)


EARLIEST = datetime.min.replace(tzinfo=UTC)
LATEST = datetime.max.replace(tzinfo=UTC)
_TICK = timedelta(microseconds=1)


def day_start(d: date, zone: tzinfo | None, end: bool = False) -> datetime:
    """The UTC instant a calendar day starts in `zone` (None: UTC); with `end`, the last
    instant of that day (the next midnight is the first not in it). Clamped to years 1-9999."""
    try:
        t = datetime(d.year, d.month, d.day, tzinfo=zone or UTC)
        if end:
            t = t + timedelta(days=1)
        t = t.astimezone(UTC)
    except OverflowError:
        return LATEST if end else EARLIEST
    return t - _TICK if end else t


def _as_utc(t: datetime) -> datetime:
    """An aware datetime in UTC, clamped to years 1-9999 (0001-01-01T00:00+01:00 is the first)."""
    try:
        return t.astimezone(UTC)
    except OverflowError:
        return EARLIEST if t.year == 1 else LATEST


def _instant(text: str, end: bool, zone: tzinfo | None) -> datetime | None:
    """One end of a datetime interval in UTC (None for '..' or empty); a date is its day in
    the site's time zone (`zone`, else UTC), through its end when it ends an interval."""
    text = text.strip()
    if text in ("", ".."):
        return None
    try:
        if len(text) == 10:
            return day_start(date.fromisoformat(text), zone, end)
        t = datetime.fromisoformat(text.replace("Z", "+00:00").replace("z", "+00:00"))
    except ValueError as exc:
        raise InvalidError(
            f"datetime {text[:40]!r} is not RFC 3339 (e.g. 2024-05-01T00:00:00Z or a/b, ../b)",
            ["query", "datetime"],
        ) from exc
    return _as_utc(t if t.tzinfo else t.replace(tzinfo=UTC))


def parse_datetime(text: str | None, zone: tzinfo | None = None) -> Interval | None:
    """An instant or interval (`a/b`, `../b`, `a/..`) as inclusive UTC bounds, or None."""
    if text is None:
        return None
    if "/" in text:
        a, _, b = text.partition("/")
        if "/" in b:
            raise InvalidError("datetime has more than one '/'", ["query", "datetime"])
        start, stop = _instant(a, False, zone), _instant(b, True, zone)
        if start is None and stop is None:
            raise InvalidError("datetime interval has no bounds", ["query", "datetime"])
        if start and stop and start > stop:
            raise InvalidError("datetime interval ends before it starts", ["query", "datetime"])
        return start, stop
    if text.strip() == "..":
        raise InvalidError("datetime '..' is only allowed in an interval", ["query", "datetime"])
    start = _instant(text, False, zone)
    return start, (_instant(text, True, zone) if len(text.strip()) == 10 else start)


def overlaps(
    when: Interval, start: datetime | date | None, end: datetime | date | None, zone: tzinfo | None
) -> bool:
    """Whether a feature's time [start, end] (None: open; an end date counts through the end
    of that day in `zone`, else UTC) meets the query interval."""
    lo, hi = when
    if start is None and end is None:
        return True
    s = _utc(start, zone, False) if start is not None else None
    e = _utc(end, zone, True) if end is not None else None
    return (hi is None or s is None or s <= hi) and (lo is None or e is None or e >= lo)


def _utc(t: datetime | date, zone: tzinfo | None, end: bool) -> datetime:
    """A datetime in UTC; a date as the first (or, with `end`, last) instant of its day."""
    if not isinstance(t, datetime):
        return day_start(t, zone, end)
    return _as_utc(t if t.tzinfo else t.replace(tzinfo=UTC))


@dataclass(frozen=True)
class Query:
    """A parsed items request."""

    bbox: BaseGeometry | None
    when: Interval | None
    limit: int
    offset: int
    crs: str

    def hits(self, geometry: dict[str, Any] | None) -> bool:
        """Whether a WGS84 GeoJSON geometry meets the bbox (shapely intersects)."""
        if self.bbox is None:
            return True
        return geometry is not None and bool(self.bbox.intersects(shape(geometry)))

    def boxes(self) -> tuple[tuple[float, float, float, float], ...] | None:
        """The bbox as lon/lat ranges (two when it crosses the antimeridian)."""
        if self.bbox is None:
            return None
        parts = getattr(self.bbox, "geoms", [self.bbox])
        return tuple(tuple(p.bounds) for p in parts)  # type: ignore[misc]


def make_query(
    bbox: str | None,
    bbox_crs: str | None,
    when: str | None,
    limit: int,
    offset: int,
    crs: str | None,
    allowed: list[str],
    zone: tzinfo | None = None,
) -> Query:
    """Parse an items request; crs and bbox-crs must be ones the collection lists; limit
    above 1000 is 1000 (dates are days in `zone`, else UTC)."""
    uri = crs_uri(crs)
    if uri not in allowed:
        raise InvalidError(
            f"crs {crs!r} is not offered here; use one of {allowed}", ["query", "crs"]
        )
    bounds = parse_bbox(bbox, bbox_crs, allowed)
    return Query(bounds, parse_datetime(when, zone), min(limit, MAX_LIMIT), offset, uri)
