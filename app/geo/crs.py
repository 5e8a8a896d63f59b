"""Coordinate reference systems: parsing, UTM choice, Gauss-Krüger zone prefixes."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError, ProjError

from app.geo.errors import GeoError

WGS84 = CRS.from_epsg(4326)


@lru_cache(maxsize=256)
def parse_crs(text: str, field: str = "crs") -> CRS:
    """A CRS from an EPSG code ("EPSG:4547", "4547"), a PROJ string or WKT."""
    value = str(text).strip()
    if not value:
        raise GeoError("CRS is empty", field)
    if value.isdigit():
        value = f"EPSG:{value}"
    try:
        crs = CRS.from_user_input(value)
    except CRSError as exc:
        raise GeoError(f"unknown CRS {text[:80]!r}: {str(exc)[:160]}", field) from exc
    if not (crs.is_geographic or crs.is_projected):
        raise GeoError(f"CRS {crs.name!r} is neither geographic nor projected", field)
    check_on_earth(crs, field)
    return crs


def check_on_earth(crs: CRS, field: str = "crs") -> None:
    """GeoError unless PROJ can relate the CRS to WGS 84 (a Moon or Mars CRS it cannot)."""
    try:
        transformer(crs, WGS84)
    except ProjError as exc:
        why = str(exc).split("proj_create_operations: ")[-1].split(". You may")[0]
        raise GeoError(
            f"CRS {crs.name!r} cannot be related to WGS 84 (is it a CRS of the Earth?): "
            f"{why[:200]}",
            field,
        ) from exc


def crs_label(crs: CRS) -> str:
    """A short human label: 'EPSG:4547' when it has a code, else its name."""
    epsg = crs.to_epsg()
    return f"EPSG:{epsg}" if epsg else crs.name


@lru_cache(maxsize=256)
def transformer(src: CRS, dst: CRS) -> Transformer:
    """A cached lon/lat-ordered (always_xy) transformer."""
    return Transformer.from_crs(src, dst, always_xy=True)


def utm_crs_for(lon: float, lat: float) -> CRS:
    """The WGS84 UTM zone CRS that contains a point."""
    zone = int(np.floor((lon + 180.0) / 6.0)) % 60 + 1
    return CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)


def is_metric_projected(crs: CRS) -> bool:
    """True for a projected CRS whose axes are in metres."""
    if not crs.is_projected:
        return False
    return all((ax.unit_name or "").lower() in ("metre", "meter") for ax in crs.axis_info[:2])


def _tm_parameters(crs: CRS) -> tuple[float, float] | None:
    """(false easting, central meridian) of a Transverse Mercator CRS, else None."""
    if crs.is_bound and crs.source_crs is not None:
        crs = crs.source_crs
    op = crs.coordinate_operation
    if op is None or "transverse mercator" not in (op.method_name or "").lower():
        return None
    fe = cm = None
    for p in op.params:
        name = p.name.lower()
        if "false easting" in name:
            fe = float(p.value)
        elif "longitude of natural origin" in name or "central meridian" in name:
            cm = float(p.value)
    if fe is None or cm is None:
        return None
    return fe, cm


def normalize_gk_eastings(crs: CRS, xs: np.ndarray, field: str = "x") -> np.ndarray:
    """Add or strip a Gauss-Krüger zone prefix on eastings so they match the CRS.

    Chinese registries write eastings either as 38 500 000-style (zone 38 prefixed) or
    500 000-style. A zone CRS (false easting zone·10⁶ + 500 000, e.g. EPSG:4526) given
    unprefixed eastings gets the prefix added; a central-meridian CRS (false easting
    500 000, e.g. EPSG:4547) given prefixed eastings gets it stripped after checking the
    zone agrees with the central meridian (3° zones: CM = 3·zone; 6° zones: CM = 6·zone − 3).
    """
    params = _tm_parameters(crs)
    xs = np.asarray(xs, dtype=float)
    if params is None or xs.size == 0:
        return xs
    fe, cm = params
    if fe >= 1_000_000:
        prefix = np.floor(fe / 1_000_000) * 1_000_000
        small = xs < 1_000_000
        return np.where(small, xs + prefix, xs)
    big = xs >= 1_000_000
    if not big.any():
        return xs
    zones = np.unique(np.floor(xs[big] / 1_000_000).astype(int))
    if zones.size != 1:
        raise GeoError(f"eastings carry several zone prefixes {zones.tolist()}", field)
    zone = int(zones[0])
    if not (abs(3 * zone - cm) < 1e-6 or abs(6 * zone - 3 - cm) < 1e-6):
        raise GeoError(
            f"easting zone prefix {zone} does not match the central meridian {cm:g}° of "
            f"{crs_label(crs)}",
            field,
        )
    return np.where(big, xs - zone * 1_000_000, xs)
