"""How every accepted CRS is tied to WGS84: the transformation used, its accuracy, the policy.

PROJ happily transforms between datums it cannot relate, with a *ballpark* offset that
simply drops the datum shift (160 m for CH1903, about 100 m for Xian 1980). PitWatch never
lets that happen silently. For a CRS and the extent of the data it describes, `link_for`
picks the transformation to WGS84:

- the datum is WGS84, or PROJ's best transformation for that area is known to within
  `max_error_m` (ETRS89, NZGD2000, CH1903, OSGB36 Helmert, ...): it is used, and when a
  better one needs a grid file that is not installed, the note names the grid;
- the datum coincides with WGS84 to about a metre although PROJ only has a ballpark for
  it (CGCS2000): it is used with the accuracy PitWatch states;
- otherwise (Xian 1980, Beijing 1954 in most of China, NAD27 without its grids) the data
  is refused with a GeoError that names the CRS, the datum and what to supply, unless the
  site gives its own transformation: `towgs84` Helmert parameters or a PROJ pipeline.

A `DatumLink` keeps the chosen operation as a PROJ pipeline string, so a stored object is
re-read with exactly the transformation it was stored with, whatever PROJ's database says
later.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from pyproj import CRS, Geod, Transformer
from pyproj.aoi import AreaOfInterest
from pyproj.crs import BoundCRS
from pyproj.crs.coordinate_operation import ToWGS84Transformation
from pyproj.enums import TransformDirection
from pyproj.exceptions import CRSError, ProjError
from pyproj.transformer import TransformerGroup

from app.geo.crs import check_on_earth
from app.geo.errors import GeoError

WGS84_GEOGRAPHIC = CRS.from_epsg(4326)
DEFAULT_MAX_ERROR_M = 5.0
# a site's transformation that moves the data further than this from the datum-less
# position has the wrong sign, units or convention
MAX_SITE_SHIFT_M = 2000.0
CONVENTIONS = ("position_vector", "coordinate_frame")
_GEOD = Geod(ellps="WGS84")

# datums that agree with WGS84 to about a metre although PROJ relates them only by a
# ballpark offset; datum name (as in PROJ's database) -> (accuracy in metres, why)
COINCIDENT: dict[str, tuple[float, str]] = {
    "China 2000": (
        1.0,
        "CGCS2000 is ITRF97 at epoch 2000.0; WGS 84 (G1150 and later) agrees with ITRF to "
        "centimetres, plus about 3 cm a year of plate motion since 2000",
    ),
}


@dataclass(frozen=True)
class SiteTransformation:
    """A site's own tie of a datum to WGS84: Helmert parameters or a PROJ pipeline."""

    towgs84: tuple[float, ...] | None = None
    convention: str = "position_vector"
    pipeline: str | None = None
    name: str | None = None
    accuracy_m: float | None = None

    def __post_init__(self) -> None:
        """Check the parameters' shape, range and the pipeline's safety."""
        if (self.towgs84 is None) == (self.pipeline is None):
            raise GeoError("give either towgs84 or pipeline", "towgs84")
        if self.towgs84 is not None:
            check_towgs84(self.towgs84)
            if self.convention not in CONVENTIONS:
                raise GeoError(f"convention must be one of {list(CONVENTIONS)}", "convention")
        if self.pipeline is not None:
            check_pipeline(self.pipeline)
        if self.accuracy_m is not None and not (
            math.isfinite(self.accuracy_m) and 0 <= self.accuracy_m <= 10_000
        ):
            raise GeoError("accuracy_m must be between 0 and 10000", "accuracy_m")

    def position_vector(self) -> tuple[float, ...]:
        """The parameters in PROJ's +towgs84 (position vector) convention."""
        assert self.towgs84 is not None
        p = tuple(float(v) for v in self.towgs84)
        if len(p) == 7 and self.convention == "coordinate_frame":
            return (*p[:3], -p[3], -p[4], -p[5], p[6])
        return p

    def record(self) -> dict[str, Any]:
        """The JSON form stored with an object (and with a registered name)."""
        return {
            "towgs84": list(self.towgs84) if self.towgs84 is not None else None,
            "convention": self.convention if self.towgs84 is not None else None,
            "pipeline": self.pipeline,
            "name": self.name,
            "accuracy_m": self.accuracy_m,
        }


def check_towgs84(values: tuple[float, ...] | list[float]) -> None:
    """3 translations (m), or 7: translations (m), rotations (arc-seconds), scale (ppm)."""
    if len(values) not in (3, 7):
        raise GeoError(
            f"towgs84 needs 3 or 7 numbers (dx, dy, dz [m], rx, ry, rz [arc-seconds], "
            f"ds [ppm]), got {len(values)}",
            "towgs84",
        )
    limits = [2000.0] * 3 + [60.0] * 3 + [100.0]
    names = ["dx", "dy", "dz", "rx", "ry", "rz", "ds"]
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise GeoError(f"{names[i]} must be a finite number", f"towgs84[{i}]")
        if abs(v) > limits[i]:
            unit = ["m", "m", "m", "arc-seconds", "arc-seconds", "arc-seconds", "ppm"][i]
            raise GeoError(
                f"{names[i]} = {v} is beyond ±{limits[i]:g} {unit}: wrong units?", f"towgs84[{i}]"
            )


_KEY_VALUE = re.compile(r"\+?([A-Za-z_0-9]+)\s*=\s*(\S*)")
_FILE_KEYS = ("init", "file")


def check_pipeline(text: str) -> None:
    """A PROJ pipeline string (not WKT or PROJJSON) that reads no file by path: grids and
    models are named by file name only, found in PROJ's own data directories."""
    if len(text) > 4000:
        raise GeoError("pipeline is longer than 4000 characters", "pipeline")
    if not re.match(r"^\s*\+?proj\s*=\s*pipeline(\s|$)", text):
        raise GeoError(
            "pipeline must be a PROJ pipeline string starting with +proj=pipeline", "pipeline"
        )
    if any(c in text for c in "[]{}\"'"):
        raise GeoError("pipeline must be a PROJ string, not WKT or JSON", "pipeline")
    for key, value in _KEY_VALUE.findall(text):
        if key.lower() in _FILE_KEYS or any(c in value for c in "/\\") or ".." in value:
            raise GeoError(
                f"pipeline may name PROJ grids and models by file name only, not "
                f"{key}={value[:60]}",
                "pipeline",
            )


@dataclass(frozen=True)
class DatumLink:
    """A CRS and the exact transformation PitWatch uses between it and WGS84 lon/lat."""

    crs: CRS
    method: str  # none | epsg | coincident | bound | towgs84 | pipeline | legacy
    description: str
    accuracy_m: float | None
    definition: str  # PROJ pipeline: CRS (x = easting) -> WGS84 lon/lat degrees
    note: str | None = None
    site: SiteTransformation | None = None
    # a pure conversion run first: CRS -> the coordinates `definition` starts from (a
    # resampled DEM's UTM grid back to its source CRS, whose transformation was chosen)
    via: str | None = None
    _fwd: Transformer | None = field(default=None, compare=False, repr=False)
    _via: Transformer | None = field(default=None, compare=False, repr=False)

    def forward(self) -> Transformer:
        """The CRS -> WGS84 transformer (built once from the stored definition; a
        `from_pipeline` transformer, which pyproj makes safe to share between threads)."""
        if self._fwd is None:
            try:
                object.__setattr__(self, "_fwd", Transformer.from_pipeline(self.definition))
            except ProjError as exc:
                raise GeoError(f"PROJ cannot build the stored transformation: {exc}") from exc
        assert self._fwd is not None
        return self._fwd

    def _pre(self) -> Transformer | None:
        """The `via` conversion, if any."""
        if self.via and self._via is None:
            object.__setattr__(self, "_via", Transformer.from_pipeline(self.via))
        return self._via

    def to_wgs84(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 (lon, lat) of CRS (x = easting, y = northing) coordinates."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        pre = self._pre()
        if pre is not None:
            x, y = pre.transform(x, y)
        lon, lat = self.forward().transform(x, y)
        return np.asarray(lon), np.asarray(lat)

    def from_wgs84(self, lon: Any, lat: Any) -> tuple[np.ndarray, np.ndarray]:
        """CRS (x, y) of WGS84 (lon, lat)."""
        x, y = self.forward().transform(
            np.asarray(lon, float), np.asarray(lat, float), direction=TransformDirection.INVERSE
        )
        pre = self._pre()
        if pre is not None:
            x, y = pre.transform(x, y, direction=TransformDirection.INVERSE)
        return np.asarray(x), np.asarray(y)

    def through(self, crs: CRS, source: CRS) -> DatumLink:
        """The same transformation for data in `crs`, a pure re-projection of `source`."""
        via = Transformer.from_crs(crs, source, always_xy=True).definition
        if self.via:
            raise GeoError("a link already converts from another CRS", "crs")
        return DatumLink(
            crs,
            self.method,
            self.description,
            self.accuracy_m,
            self.definition,
            self.note,
            self.site,
            via,
        )

    def record(self) -> dict[str, Any]:
        """What is stored with a DEM, mine or zone and shown in its answers."""
        return {
            "method": self.method,
            "description": self.description,
            "accuracy_m": self.accuracy_m,
            "note": self.note,
            "datum": datum_name(self.crs),
            "site": self.site.record() if self.site is not None else None,
            "pipeline": self.definition,
            "via": self.via,
        }

    @staticmethod
    def from_record(crs: CRS, rec: dict[str, Any]) -> DatumLink:
        """Rebuild a stored link with exactly the pipeline it was stored with."""
        site = rec.get("site")
        if not rec.get("pipeline") or not rec.get("method"):
            raise GeoError("the stored transformation record is incomplete")
        return DatumLink(
            crs,
            str(rec["method"]),
            str(rec.get("description") or ""),
            rec.get("accuracy_m"),
            str(rec["pipeline"]),
            rec.get("note"),
            SiteTransformation(
                tuple(site["towgs84"]) if site.get("towgs84") is not None else None,
                site.get("convention") or "position_vector",
                site.get("pipeline"),
                site.get("name"),
                site.get("accuracy_m"),
            )
            if site
            else None,
            rec.get("via"),
        )


def datum_name(crs: CRS) -> str:
    """The horizontal datum's name (or the datum ensemble's)."""
    geo = crs.source_crs.geodetic_crs if crs.is_bound and crs.source_crs else crs.geodetic_crs
    if geo is None:
        return "unknown"
    return geo.datum.name if geo.datum is not None else geo.name


def is_wgs84_datum(crs: CRS) -> bool:
    """True when the CRS's datum is WGS 84 (the ensemble or one of its realisations)."""
    return not crs.is_bound and datum_name(crs).startswith("World Geodetic System 1984")


def _label(crs: CRS) -> str:
    """'EPSG:2383 (Xian 1980 / 3-degree Gauss-Kruger CM 114E)' or the name."""
    code = crs.to_epsg()
    return f"EPSG:{code} ({crs.name})" if code else repr(crs.name)


def _describe(description: str) -> str:
    """PROJ's operation description without its axis-order and unit-change steps."""
    parts = [
        p.strip()
        for p in description.split(" + ")
        if not p.strip().startswith(("axis order change", "unit change"))
    ]
    return " + ".join(parts) or description


@lru_cache(maxsize=256)
def _approx(wkt: str) -> Transformer:
    """PROJ's default transformer to WGS84 lon/lat (cached: building one can take 0.1 s)."""
    return Transformer.from_crs(CRS.from_wkt(wkt), WGS84_GEOGRAPHIC, always_xy=True)


def approx_lonlat(crs: CRS, xs: Any, ys: Any) -> tuple[np.ndarray, np.ndarray]:
    """Greenwich longitude and latitude in degrees, within metres to a few hundred metres
    (PROJ's best or ballpark): for choosing areas, never for positions."""
    with np.errstate(all="ignore"):
        lon, lat = _approx(crs.to_wkt()).transform(np.asarray(xs, float), np.asarray(ys, float))
    lon = (np.asarray(lon) + 180.0) % 360.0 - 180.0
    return lon, np.asarray(lat)


def lon_range(lon: np.ndarray) -> tuple[float, float]:
    """(west, east) of longitudes in [-180, 180); west > east when they cross 180°."""
    w, e = float(lon.min()), float(lon.max())
    if e - w > 180.0:  # the short way round crosses the antimeridian
        return float(lon[lon >= 0].min()), float(lon[lon < 0].max())
    return w, e


def _aoi(crs: CRS, xs: np.ndarray, ys: np.ndarray) -> AreaOfInterest | None:
    """The data's extent in Greenwich degrees (across 180° when it crosses it)."""
    if xs.size == 0:
        return None
    lon, lat = approx_lonlat(crs, xs, ys)
    ok = np.isfinite(lon) & np.isfinite(lat) & (np.abs(lat) <= 90)
    if not ok.any():
        raise GeoError(f"the coordinates are not places on Earth in {_label(crs)}", "crs")
    w, e = lon_range(lon[ok])
    s, n = float(lat[ok].min()), float(lat[ok].max())
    return AreaOfInterest(w, max(s, -90.0), e, min(n, 90.0))


def _ballpark(t: Transformer) -> bool:
    """True for PROJ's datum-less fallback (or an operation of unknown accuracy)."""
    return "ballpark" in t.description.lower() or t.accuracy is None or t.accuracy < 0


@dataclass(frozen=True)
class _Candidate:
    """PROJ's best transformation for a CRS and area, as plain values (shareable)."""

    definition: str
    description: str
    accuracy: float | None
    ballpark: bool
    better: tuple[tuple[str, float, tuple[str, ...]], ...]  # needing grids not installed


def _aoi_key(aoi: AreaOfInterest | None) -> tuple[float, float, float, float] | None:
    """The area rounded outwards to 0.01° (so nearby data shares a cache entry)."""
    if aoi is None:
        return None
    return (
        math.floor(aoi.west_lon_degree * 100) / 100,
        math.floor(aoi.south_lat_degree * 100) / 100,
        math.ceil(aoi.east_lon_degree * 100) / 100,
        math.ceil(aoi.north_lat_degree * 100) / 100,
    )


def _candidates(crs: CRS, aoi: AreaOfInterest | None, field: str) -> _Candidate:
    """PROJ's best transformation to WGS84 for the area (searching PROJ's database takes
    0.1-0.3 s for some CRSs, so the answer is cached per CRS and rounded area)."""
    try:
        return _search(crs.to_wkt(), _aoi_key(aoi))
    except (CRSError, ProjError) as exc:
        raise GeoError(f"no transformation from {_label(crs)} to WGS 84: {exc}", field) from exc
    except LookupError as exc:
        raise GeoError(f"PROJ knows no transformation from {_label(crs)} to WGS 84", field) from exc


@lru_cache(maxsize=512)
def _search(wkt: str, aoi: tuple[float, float, float, float] | None) -> _Candidate:
    """The uncached search (TransformerGroup; its transformers are not kept)."""
    group = TransformerGroup(
        CRS.from_wkt(wkt),
        WGS84_GEOGRAPHIC,
        always_xy=True,
        area_of_interest=AreaOfInterest(*aoi) if aoi else None,
    )
    if not group.transformers:
        raise LookupError(wkt[:80])
    best = group.transformers[0]
    ballpark = _ballpark(best)
    better = tuple(
        (op.name, float(op.accuracy), tuple(g.short_name for g in op.grids if not g.available))
        for op in group.unavailable_operations
        if op.accuracy is not None
        and op.accuracy >= 0
        and (ballpark or op.accuracy < (best.accuracy or 0))
    )
    return _Candidate(
        best.definition,
        best.description,
        None if best.accuracy is None or best.accuracy < 0 else float(best.accuracy),
        ballpark,
        better,
    )


def _site_link(crs: CRS, site: SiteTransformation, xs: np.ndarray, ys: np.ndarray) -> DatumLink:
    """A link from the site's own parameters, checked against the datum-less position."""
    base = crs.source_crs if crs.is_bound and crs.source_crs is not None else crs
    if is_wgs84_datum(base):
        raise GeoError(
            f"{_label(base)} is on the WGS 84 datum already: a site transformation does not "
            "apply (give the CRS the parameters belong to)",
            "towgs84" if site.towgs84 is not None else "pipeline",
        )
    if site.towgs84 is not None:
        try:
            geo = base.geodetic_crs
            assert geo is not None
            bound = BoundCRS(
                source_crs=base,
                target_crs=WGS84_GEOGRAPHIC,
                transformation=ToWGS84Transformation(geo, *site.position_vector()),
            )
            fwd = Transformer.from_crs(bound, WGS84_GEOGRAPHIC, always_xy=True)
        except (CRSError, ProjError) as exc:
            raise GeoError(f"towgs84 cannot be applied: {str(exc)[:160]}", "towgs84") from exc
        what = f"{len(site.towgs84)}-parameter Helmert ({site.convention.replace('_', ' ')})"
        where = "towgs84"
    else:
        assert site.pipeline is not None
        try:
            fwd = Transformer.from_pipeline(site.pipeline)
        except ProjError as exc:
            raise GeoError(f"PROJ cannot build the pipeline: {str(exc)[:160]}", "pipeline") from exc
        what, where = "PROJ pipeline", "pipeline"
    name = f"site transformation {site.name!r}: " if site.name else "site transformation: "
    link = DatumLink(
        base,
        "towgs84" if site.towgs84 is not None else "pipeline",
        f"{name}{what} from {datum_name(base)} to WGS 84",
        site.accuracy_m,
        fwd.definition,
        None if site.accuracy_m is not None else "accuracy not stated by the site",
        site,
    )
    _check_site_shift(link, base, xs, ys, where)
    return link


def _check_site_shift(
    link: DatumLink, base: CRS, xs: np.ndarray, ys: np.ndarray, where: str
) -> None:
    """Refuse a site transformation that lands the data far from its datum-less position."""
    if xs.size == 0:
        return
    i = np.arange(0, xs.size, max(1, xs.size // 16))
    try:
        lon, lat = link.to_wgs84(xs[i], ys[i])
    except ProjError as exc:
        raise GeoError(f"the transformation fails on the data: {str(exc)[:160]}", where) from exc
    lon0, lat0 = approx_lonlat(base, xs[i], ys[i])  # PROJ's best, or its datum-less ballpark
    ok = np.isfinite(lon) & np.isfinite(lat) & (np.abs(lat) <= 90)
    if not ok.all():
        raise GeoError(
            "the transformation gives no WGS84 position for the data: wrong direction (it "
            "must go from the CRS to WGS 84 lon/lat degrees) or units?",
            where,
        )
    _, _, d = _GEOD.inv(lon0, lat0, lon, lat)
    shift = float(np.max(np.abs(d)))
    if shift > MAX_SITE_SHIFT_M:
        raise GeoError(
            f"the transformation moves the data {shift / 1000:.1f} km from where it lies "
            f"without a datum shift (at most {MAX_SITE_SHIFT_M / 1000:g} km is plausible): "
            "wrong sign, units (rotations are arc-seconds, scale ppm), rotation convention, "
            "or direction (the pipeline must go from the CRS to WGS 84 lon/lat degrees)?",
            where,
        )


def _bound_link(
    crs: CRS, xa: np.ndarray, ya: np.ndarray, max_error_m: float, field: str
) -> DatumLink:
    """A CRS that carries TOWGS84: checked like a site's parameters. An all-zero TOWGS84
    (what GDAL writes for many datums) is no statement: the source CRS goes through the
    policy, and only a GRS80/WGS84-ellipsoid datum keeps the zero shift when PROJ has
    nothing better."""
    source = crs.source_crs
    assert source is not None
    op = crs.coordinate_operation
    params = tuple(float(v) for v in (op.towgs84 if op is not None else []) or [])
    if params and not any(params):
        try:
            return link_for(source, xa, ya, None, max_error_m, field)
        except GeoError:
            ell = source.ellipsoid
            geocentric = (
                ell is not None
                and abs(ell.semi_major_metre - 6378137.0) < 0.01
                and (
                    abs(ell.inverse_flattening - 298.257222101) < 1e-6
                    or abs(ell.inverse_flattening - 298.257223563) < 1e-6
                )
            )
            if not geocentric:
                raise
    if params:
        try:
            check_towgs84(params)
        except GeoError as exc:
            raise GeoError(f"the CRS's TOWGS84: {exc.message}", field) from exc
    fwd = Transformer.from_crs(crs, WGS84_GEOGRAPHIC, always_xy=True)
    link = DatumLink(
        crs,
        "bound",
        f"{_describe(fwd.description)} (TOWGS84 {list(params)} given in the CRS definition)",
        None,
        fwd.definition,
        "accuracy not stated by the CRS definition",
    )
    _check_site_shift(link, source, xa, ya, field)
    return link


def link_for(
    crs: CRS,
    xs: Any = (),
    ys: Any = (),
    site: SiteTransformation | None = None,
    max_error_m: float = DEFAULT_MAX_ERROR_M,
    field: str = "crs",
) -> DatumLink:
    """The transformation to WGS84 for data at (xs, ys) in `crs`, or a GeoError saying why not.

    (xs, ys) are the data's coordinates (easting first) and choose among the regional
    transformations PROJ knows; without them PROJ's global choice is used.
    """
    check_on_earth(crs, field)
    xa = np.asarray(xs, float).ravel()
    ya = np.asarray(ys, float).ravel()
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    if site is not None:
        return _site_link(crs, site, xa, ya)
    if crs.is_bound and crs.source_crs is not None:
        return _bound_link(crs, xa, ya, max_error_m, field)
    cand = _candidates(crs, _aoi(crs, xa, ya), field)
    datum = datum_name(crs)
    grid_note = (
        "a more accurate transformation, {} ({:g} m), needs the PROJ grid {} which is not "
        "installed (put it in PROJ_DATA)".format(
            cand.better[0][0], cand.better[0][1], ", ".join(cand.better[0][2])
        )
        if cand.better
        else None
    )
    supply = (
        "give the site's own transformation: `towgs84` (3 or 7 Helmert parameters, position "
        "vector convention unless `convention` says coordinate_frame), a PROJ `pipeline` from "
        "the CRS to WGS 84 lon/lat, or the name of a registered `site_transformation`"
    )
    if cand.ballpark:
        ell = crs.ellipsoid
        grs80 = ell is not None and abs(ell.semi_major_metre - 6378137.0) < 0.01
        if datum in COINCIDENT and grs80:
            acc, why = COINCIDENT[datum]
            return DatumLink(
                crs,
                "coincident",
                f"{datum} taken as coincident with WGS 84",
                acc,
                cand.definition,
                why,
            )
        raise GeoError(
            f"{_label(crs)} is on the {datum} datum, and PROJ has only a ballpark "
            f"transformation from it to WGS 84 for this area (it ignores the datum shift, "
            f"often 100 m or more)"
            + (f"; {grid_note}" if grid_note else "")
            + f". To use it, {supply}",
            field,
        )
    acc = float(cand.accuracy or 0.0)
    if acc > max_error_m:
        raise GeoError(
            f"{_label(crs)} is on the {datum} datum; the best transformation to WGS 84 "
            f"installed here, {_describe(cand.description)}, is good to only {acc:g} m "
            f"(the limit is {max_error_m:g} m)"
            + (f"; {grid_note}" if grid_note else "")
            + f". Otherwise {supply}",
            field,
        )
    same = is_wgs84_datum(crs)
    return DatumLink(
        crs,
        "none" if same else "epsg",
        "no datum change (WGS 84)" if same else _describe(cand.description),
        acc,
        cand.definition,
        grid_note,
    )
