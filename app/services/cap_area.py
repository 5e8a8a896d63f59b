"""What a CAP alert's area and certainty are made of: the incident with its mine, zone and
alarm episodes; the circle's radius from the position's uncertainty; the licence as CAP
polygons; the cameras that saw it."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

from shapely.geometry import Polygon, shape

from app.db.alarm_models import Alarm, Incident
from app.db.models import Mine, RestrictedZone

CIRCLE_SIGMAS = 2.4477  # a 1-sigma ellipse's major axis to 95 % in two dimensions
POLYGON_MAX_POINTS = 500
BISECT_STEPS = 8  # after growing it: the tolerance ends within 3/256 of the least that fits
RADIUS_MIN_KM = 0.001  # 1 m: a circle's least radius (CAP would read 0.0000 as a point)
RINGS_CACHED = 256  # licences and zones whose CAP polygons are kept across requests
_RINGS: OrderedDict[Hashable, list[str]] = OrderedDict()
_LOCK = threading.Lock()


@dataclass
class Facts:
    """An incident and what its message names: mine, zone, alarm episodes."""

    inc: Incident
    mine: Mine | None
    zone: RestrictedZone | None
    alarms: list[Alarm]


def _position_alarm(f: Facts) -> Alarm | None:
    """The episode whose newest position is the incident's (the last seen of them)."""
    same = [a for a in f.alarms if (a.latitude, a.longitude) == (f.inc.latitude, f.inc.longitude)]
    pool = same or f.alarms
    return max(pool, key=lambda a: (a.last_seen_at, a.id)) if pool else None


def radius_km(f: Facts) -> float | None:
    """The circle's radius: 2.45 times the 1-sigma major axis of the position, km, at least
    RADIUS_MIN_KM; None when the position's uncertainty is unknown (no circle then)."""
    a = _position_alarm(f)
    unc = (a.uncertainty if a else None) or {}
    major = unc.get("semi_major_m")
    if major is None:
        return None
    return max(CIRCLE_SIGMAS * float(major) / 1000.0, RADIUS_MIN_KM)


def cameras(f: Facts) -> list[int]:
    """Every camera that saw the incident: its own and its episodes' fused ones."""
    ids = set(f.inc.camera_ids or [])
    for a in f.alarms:
        ids.update(a.camera_ids or [a.camera_id])
    return sorted(ids)


def _simplified(exterior: Any) -> Polygon:
    """The ring with at most POLYGON_MAX_POINTS points: the tolerance grows fourfold, each
    step simplifying the last one's ring (cheaper as it shrinks), then bisects between the
    last two so the ring keeps close to the most points allowed."""
    ring = Polygon(exterior)
    if len(ring.exterior.coords) <= POLYGON_MAX_POINTS:
        return ring
    prev, lo, tol = ring, 0.0, 1e-6
    while True:
        best = prev.simplify(tol, preserve_topology=True)
        if len(best.exterior.coords) <= POLYGON_MAX_POINTS:
            break
        prev, lo, tol = best, tol, tol * 4
    if len(prev.exterior.coords) > 20 * POLYGON_MAX_POINTS:
        return best  # the first step fit: not worth bisecting the whole input
    hi = tol
    for _ in range(BISECT_STEPS):
        mid = (lo + hi) / 2
        cand = prev.simplify(mid, preserve_topology=True)
        if len(cand.exterior.coords) <= POLYGON_MAX_POINTS:
            best, hi = cand, mid
        else:
            lo = mid
    return best


def _ring_text(ring: Polygon) -> str | None:
    """A ring as CAP's "lat,lon ..." (6 decimals, about 0.1 m; repeated points once, first =
    last), or None when fewer than 3 distinct points remain (a licence smaller than that)."""
    pts: list[str] = []
    for lon, lat, *_ in ring.exterior.coords:
        p = f"{lat:.6f},{lon:.6f}"
        if not pts or pts[-1] != p:
            pts.append(p)
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts.pop()
    if len(set(pts)) < 3:
        return None
    return " ".join([*pts, pts[0]])


def rings(area: dict[str, Any]) -> list[str]:
    """CAP polygons of a GeoJSON (Multi)Polygon: each part's outer ring as "lat,lon ...",
    first = last, simplified to at most POLYGON_MAX_POINTS points; a part too small to
    keep 3 distinct points at 6 decimals is left out."""
    geom = shape(area)
    out = []
    for part in getattr(geom, "geoms", [geom]):
        text = _ring_text(_simplified(part.exterior))
        if text is not None:
            out.append(text)
    return out


def _fingerprint(area: dict[str, Any]) -> tuple[Any, ...]:
    """A cheap check that a cached key still means this geometry: its first point and the
    number of points of each ring (an id and time alike in two databases of one process)."""
    coords = area.get("coordinates") or []
    polys = coords if area.get("type") == "MultiPolygon" else [coords]
    first = polys[0][0][0] if polys and polys[0] and polys[0][0] else None
    return (area.get("type"), repr(first), tuple(len(r) for p in polys for r in p))


def cached_rings(key: Hashable, area: dict[str, Any]) -> list[str]:
    """`rings(area)` kept across requests under `key` (kind, id, updated_at of the owner) in
    a small LRU: a 50,000-point licence is simplified once per version, not per feed."""
    key = (key, _fingerprint(area))
    with _LOCK:
        if key in _RINGS:
            _RINGS.move_to_end(key)
            return _RINGS[key]
    made = rings(area)
    with _LOCK:
        _RINGS[key] = made
        while len(_RINGS) > RINGS_CACHED:
            _RINGS.popitem(last=False)
    return made
