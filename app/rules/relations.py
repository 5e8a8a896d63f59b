"""How a located detection relates to licensed areas and restricted zones (DESIGN.md §6).

Containment is PNPoly on WGS84 lon/lat (the stored geometry); distances are metres in the
camera's local frame. The probability that the true position is outside an area is
p_outside = Φ(d / σ) with d the signed distance to its boundary and σ the 1-sigma position
error along the direction to the nearest boundary point (the boundary taken as straight
there). A position "straddles" a boundary when 0.05 < p_outside < 0.95.

Precedence: a restricted zone (any class) → a zone boundary straddled (uncertain) →
classes that are not mining equipment are `ignored` → inside a licence (the deepest one,
valid licences first): uncertain if straddled, else near_boundary / inside /
expired_licence → outside every licence: uncertain if the nearest boundary is straddled,
else cross_border (nearest monitored mine within its radius) or illegal_mining.

Elevation limits (issue 19): a point `inside` or `near_boundary` a valid licence whose
part (of a MultiPolygon) has a floor or ceiling in force is `below_floor` when its height
is below the floor by more than its vertical sigma, `above_ceiling` when above the ceiling
by more (`app/rules/elevations.py` `compare`), and only when it is surely inside
horizontally (p_outside < 0.05); an unknown height keeps the horizontal relation, as do
`uncertain` (straddling) and every relation outside the licence.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import date

import numpy as np
from scipy.special import ndtr

from app.geo.pnpoly import Rings, contains, nearest_boundary
from app.rules import elevations
from app.rules.kinds import Relation
from app.rules.licences import valid_on as licence_valid_on

STRADDLE = (0.05, 0.95)


@dataclass(frozen=True)
class Area:
    """A licensed area or a restricted zone, in lon/lat and in the camera's local frame."""

    id: int
    lonlat: Rings
    local: Rings
    valid_from: date | None = None
    valid_to: date | None = None
    warning_band_m: float = 20.0
    cross_border_radius_m: float = 500.0
    monitored: bool = True
    # elevation range in force per polygon part: (lon/lat rings of the part, (floor,
    # ceiling)); empty: no limits. One entry (or equal ranges) needs no part test.
    part_ranges: tuple[tuple[Rings, elevations.Range], ...] = ()

    def range_at(self, lon: float, lat: float) -> elevations.Range:
        """(floor, ceiling) in force at a point inside the area ((None, None): no limit)."""
        if not self.part_ranges:
            return (None, None)
        if len({r for _, r in self.part_ranges}) == 1:
            return self.part_ranges[0][1]
        x, y = np.array([lon], float), np.array([lat], float)
        for rings, rng in self.part_ranges:
            if contains(rings, x, y)[0]:
                return rng
        return (None, None)

    def valid_on(self, day: date) -> bool:
        """Whether the licence is valid that day (open ends are unbounded)."""
        return licence_valid_on(self.valid_from, self.valid_to, day)


@dataclass(frozen=True)
class Verdict:
    """The relation of one detection."""

    relation: str
    mine_id: int | None = None
    zone_id: int | None = None
    distance_m: float | None = None  # signed distance to the deciding licence boundary
    p_outside: float | None = None  # probability of being outside the deciding licence
    reason: str | None = None
    elevation_excess_m: float | None = None  # below_floor / above_ceiling: metres beyond


@dataclass(frozen=True)
class _Measure:
    """Signed distance and p_outside of every point against one area."""

    d: np.ndarray
    p_out: np.ndarray
    inside: np.ndarray


def _measure(
    area: Area, lon: np.ndarray, lat: np.ndarray, e: np.ndarray, n: np.ndarray, cov: np.ndarray
) -> _Measure:
    """Containment on lon/lat, signed metres and p_outside in the local frame."""
    inside = contains(area.lonlat, lon, lat)  # the stored geometry decides the side
    dist, near = nearest_boundary(area.local, e, n)
    d = np.where(inside, -dist, dist)
    normal = np.column_stack([e - near[:, 0], n - near[:, 1]])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    sig2 = np.einsum("ki,kij,kj->k", normal, np.nan_to_num(cov, nan=0.0), normal)
    sig = np.sqrt(np.maximum(sig2, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(sig > 1e-9, d / np.where(sig > 1e-9, sig, 1.0), np.sign(d) * np.inf)
    p = np.where(np.isinf(z), (z > 0).astype(float), ndtr(np.where(np.isinf(z), 0.0, z)))
    return _Measure(d, p, inside)


def _straddles(p: float) -> bool:
    """True when the position could lie on either side."""
    return STRADDLE[0] < p < STRADDLE[1]


def classify(
    lon: np.ndarray,
    lat: np.ndarray,
    e: np.ndarray,
    n: np.ndarray,
    cov: np.ndarray,
    classes: list[str],
    day: date,
    licences: list[Area],
    zones: list[Area],
    mining_classes: frozenset[str],
    height: np.ndarray | None = None,
    sigma_z: np.ndarray | None = None,
) -> list[Verdict]:
    """The relation of each located point (arrays of one batch); `height` (m, the DEM's
    vertical datum) and its 1-sigma `sigma_z` per point (NaN: unknown) decide the
    elevation limits."""
    lic = [_measure(a, lon, lat, e, n, cov) for a in licences]
    zon = [_measure(z, lon, lat, e, n, cov) for z in zones]
    out = []
    for k, cls in enumerate(classes):
        v = _one(k, cls, day, licences, lic, zones, zon, mining_classes)
        if height is not None:
            sz = float(sigma_z[k]) if sigma_z is not None else float("nan")
            v = _vertical(v, licences, float(lon[k]), float(lat[k]), float(height[k]), sz)
        out.append(v)
    return out


def _vertical(
    v: Verdict, licences: list[Area], lon: float, lat: float, h: float, sz: float
) -> Verdict:
    """A verdict inside a licence turned below_floor / above_ceiling by its height."""
    if v.relation not in (Relation.INSIDE, Relation.NEAR_BOUNDARY) or v.mine_id is None:
        return v
    if v.p_outside is None or not v.p_outside < STRADDLE[0]:
        return v  # perhaps outside the licence: its limits may not apply
    area = next((a for a in licences if a.id == v.mine_id), None)
    if area is None:
        return v
    got = elevations.compare(h, sz, area.range_at(lon, lat))
    if got.relation is None or got.excess_m is None or got.limit_m is None:
        return v
    where = "below the licence floor" if got.relation == "below_floor" else "above the ceiling"
    sig = f" ± {sz:.1f} m" if np.isfinite(sz) else ""
    reason = f"{got.excess_m:.1f} m {where} {got.limit_m:+g} m (height {h:.1f} m{sig})"
    return Verdict(got.relation, v.mine_id, None, v.distance_m, v.p_outside, reason, got.excess_m)


def _one(
    k: int,
    cls: str,
    day: date,
    licences: list[Area],
    lic: list[_Measure],
    zones: list[Area],
    zon: list[_Measure],
    mining: frozenset[str],
) -> Verdict:
    """The relation of point k."""
    for z, m in zip(zones, zon, strict=True):
        if m.p_out[k] <= STRADDLE[0] and m.inside[k]:
            return Verdict(
                Relation.RESTRICTED_ZONE.value, zone_id=z.id, p_outside=float(m.p_out[k])
            )
    for z, m in zip(zones, zon, strict=True):
        if _straddles(m.p_out[k]):
            return Verdict(
                Relation.UNCERTAIN.value,
                zone_id=z.id,
                p_outside=float(m.p_out[k]),
                reason="the position straddles a restricted zone's boundary",
            )
    if cls not in mining:
        return Verdict(
            Relation.IGNORED.value, reason=f"class {cls!r} only counts in restricted zones"
        )
    if not licences:
        return Verdict(
            Relation.ILLEGAL_MINING.value, p_outside=1.0, reason="no licensed area is known here"
        )
    containing = [i for i, m in enumerate(lic) if m.inside[k]]
    if containing:
        # valid licences first, then the deepest
        i = min(containing, key=lambda i: (not licences[i].valid_on(day), lic[i].d[k]))
        a, d, p = licences[i], float(lic[i].d[k]), float(lic[i].p_out[k])
        if _straddles(p):
            return Verdict(
                Relation.UNCERTAIN.value,
                a.id,
                None,
                d,
                p,
                "the position straddles the licence boundary",
            )
        if not a.valid_on(day):
            return Verdict(Relation.EXPIRED_LICENCE.value, a.id, None, d, p)
        return Verdict(
            Relation.NEAR_BOUNDARY.value if -d < a.warning_band_m else Relation.INSIDE.value,
            a.id,
            None,
            d,
            p,
        )
    i = int(np.argmin([m.d[k] for m in lic]))
    d, p = float(lic[i].d[k]), float(lic[i].p_out[k])
    if _straddles(p):
        return Verdict(
            Relation.UNCERTAIN.value,
            licences[i].id,
            None,
            d,
            p,
            "the position straddles the licence boundary",
        )
    near = [
        (float(m.d[k]), a)
        for a, m in zip(licences, lic, strict=True)
        if a.monitored and m.d[k] <= a.cross_border_radius_m
    ]
    if near:
        dm, a = min(near, key=lambda t: t[0])
        mi = licences.index(a)
        return Verdict(Relation.CROSS_BORDER.value, a.id, None, dm, float(lic[mi].p_out[k]))
    return Verdict(
        Relation.ILLEGAL_MINING.value, None, None, d, p, f"nearest licence: mine {licences[i].id}"
    )
