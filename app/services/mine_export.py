"""Export of mines and restricted zones as a GeoPackage or a zipped Shapefile pair.

Layers `mines` (id, name, licence_no, part, valid_from, valid_to, min / max elevation,
vertical_datum, warning_band_m, cross_border_radius_m: one row per licence part when the
parts have their own elevation ranges) and `zones` (id, name, description). The
coordinates are in `crs` when given, else in the CRS every row came in when they share
one (each row taken back through the very transformation it was stored with, so an import
of the export lands where the original did), else WGS84. A Shapefile in GBK that cannot
write some text is a 422 (GB18030 can). Shapefile field names longer than 10 bytes are cut
by `mine_columns.SHORT_NAMES`; the import understands them.
"""

from __future__ import annotations

import tempfile
import zipfile
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import shapely
import shapely.geometry
from pyogrio.raw import write as ogr_write
from pyproj import CRS
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Mine, RestrictedZone
from app.errors import InvalidError
from app.geo.crs import WGS84, crs_label, parse_crs, transformer
from app.geo.datums import DatumLink
from app.geo.errors import GeoError
from app.services.mine_columns import SHORT_NAMES

EXPORT_FORMATS = ("gpkg", "shp")
EXPORT_ENCODINGS = ("UTF-8", "GBK", "GB18030")


def _target(rows: list[Any], crs: str | None) -> CRS:
    """The export CRS: the one asked for, else the rows' common source CRS, else WGS84."""
    if crs:
        try:
            return parse_crs(crs, "crs")
        except GeoError as exc:
            raise InvalidError(exc.message, ["query", "crs"]) from exc
    labels = {r.source_crs for r in rows}
    if len(labels) == 1:
        try:
            return parse_crs(labels.pop())
        except GeoError:
            pass
    return WGS84


def _geometry(row: Any, geojson: dict[str, Any], target: CRS) -> Any:
    """A row's area in the target CRS (back through its own link when that is its CRS)."""
    geom = shapely.geometry.shape(geojson)
    if crs_label(target) == row.source_crs and row.datum_transformation:
        try:
            link = DatumLink.from_record(target, row.datum_transformation)

            def back(xy: np.ndarray) -> np.ndarray:
                x, y = link.from_wgs84(xy[:, 0], xy[:, 1])
                return np.column_stack([x, y])

            return shapely.transform(geom, back)
        except GeoError:
            pass
    if target == WGS84:
        return geom
    t = transformer(WGS84, target)
    return shapely.transform(geom, lambda xy: np.column_stack(t.transform(xy[:, 0], xy[:, 1])))


def _dates(values: list[Any]) -> np.ndarray:
    """A date column (NaT for none)."""
    return np.array([np.datetime64(v, "D") if v else np.datetime64("NaT") for v in values])


def _floats(values: list[Any]) -> np.ndarray:
    """A real column (NaN, written as null, for none)."""
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def _texts(values: list[Any]) -> np.ndarray:
    """A text column."""
    return np.array([v if v is not None else None for v in values], dtype=object)


def _blocks(mine: Mine, geom: Any) -> list[tuple[int, Any, Any, Any]]:
    """(part, geometry, min, max) of a mine: one row per licence part when its parts have
    their own elevation ranges (so an import of the export restores part_elevations)."""
    whole = (mine.min_elevation_m, mine.max_elevation_m)
    parts = list(mine.part_elevations or [])
    polys = list(shapely.get_parts(geom))
    if not parts or len(parts) != len(polys):
        return [(1, geom, *whole)]
    out = []
    for i, (poly, rng) in enumerate(zip(polys, parts, strict=True)):
        lo, hi = (rng["min_elevation_m"], rng["max_elevation_m"]) if rng else whole
        out.append((i + 1, poly, lo, hi))
    return out


def _layers(session: Session, crs: str | None) -> tuple[CRS, list[tuple[str, Any]]]:
    """(CRS, [(layer, (geometries, columns))]) of mines and zones."""
    mines = list(session.scalars(select(Mine).order_by(Mine.id)))
    zones = list(session.scalars(select(RestrictedZone).order_by(RestrictedZone.id)))
    target = _target([*mines, *zones], crs)
    rows = [(m, *b) for m in mines for b in _blocks(m, _geometry(m, m.licensed_area, target))]
    mine_cols: dict[str, np.ndarray] = {
        "id": np.array([m.id for m, *_ in rows], dtype=np.int64),
        "name": _texts([m.name for m, *_ in rows]),
        "licence_no": _texts([m.licence_no for m, *_ in rows]),
        "part": np.array([r[1] for r in rows], dtype=np.int64),
        "valid_from": _dates([m.valid_from for m, *_ in rows]),
        "valid_to": _dates([m.valid_to for m, *_ in rows]),
        "min_elevation_m": _floats([r[3] for r in rows]),
        "max_elevation_m": _floats([r[4] for r in rows]),
        "vertical_datum": _texts([m.vertical_datum for m, *_ in rows]),
        "warning_band_m": _floats([m.warning_band_m for m, *_ in rows]),
        "cross_border_radius_m": _floats([m.cross_border_radius_m for m, *_ in rows]),
    }
    zone_cols: dict[str, np.ndarray] = {
        "id": np.array([z.id for z in zones], dtype=np.int64),
        "name": _texts([z.name for z in zones]),
        "description": _texts([z.description for z in zones]),
    }
    mine_geoms = [r[2] for r in rows]
    zone_geoms = [_geometry(z, z.area, target) for z in zones]
    return target, [("mines", (mine_geoms, mine_cols)), ("zones", (zone_geoms, zone_cols))]


def _write(
    path: Path, layer: str, geoms: list[Any], columns: dict[str, np.ndarray], **kw: Any
) -> None:
    """One layer written by GDAL."""
    wkb = np.array([shapely.to_wkb(g) for g in geoms], dtype=object)
    ogr_write(
        str(path),
        wkb,
        list(columns.values()),
        list(columns),
        layer=layer,
        geometry_type="MultiPolygon",
        promote_to_multi=True,
        **kw,
    )


def _check_encodable(layers: list[tuple[str, Any]], encoding: str) -> None:
    """Refuse an encoding that cannot write some text (GDAL would drop the characters)."""
    bad: list[str] = []
    for layer, (_, columns) in layers:
        texts = [c for c in columns.values() if c.dtype == object]
        for i in range(len(columns["id"])):
            for col in texts:
                v = col[i]
                if isinstance(v, str) and not _encodes(v, encoding):
                    bad.append(f"{layer} {columns['id'][i]} ({columns['name'][i]})")
                    break
    if bad:
        shown = ", ".join(dict.fromkeys(bad))
        raise InvalidError(
            f"{encoding} cannot write the text of {shown[:300]}; use encoding=GB18030 or UTF-8",
            ["query", "encoding"],
        )


def _encodes(text: str, encoding: str) -> bool:
    """Whether `encoding` writes `text` whole."""
    try:
        text.encode(encoding)
    except UnicodeEncodeError:
        return False
    return True


def export(session: Session, fmt: str, encoding: str, crs: str | None) -> tuple[bytes, str]:
    """(file bytes, file name) of the mines and zones as a GeoPackage or a Shapefile zip."""
    if fmt not in EXPORT_FORMATS:
        raise InvalidError(f"format must be one of {list(EXPORT_FORMATS)}", ["query", "format"])
    if encoding not in EXPORT_ENCODINGS:
        raise InvalidError(
            f"encoding must be one of {list(EXPORT_ENCODINGS)}", ["query", "encoding"]
        )
    target, layers = _layers(session, crs)
    if fmt == "shp" and encoding != "UTF-8":
        _check_encodable(layers, encoding)
    wkt = target.to_wkt()
    epsg = target.to_epsg()
    crs_text = f"EPSG:{epsg}" if epsg else wkt
    with tempfile.TemporaryDirectory(prefix="pitwatch-export-") as tmpdir:
        tmp = Path(tmpdir)
        if fmt == "gpkg":
            path = tmp / "pitwatch.gpkg"
            for name, (geoms, columns) in layers:
                _write(path, name, geoms, columns, driver="GPKG", crs=crs_text)
            return path.read_bytes(), "pitwatch.gpkg"
        buf = BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            for name, (geoms, columns) in layers:
                short = {SHORT_NAMES.get(k, k): v for k, v in columns.items()}
                _write(
                    tmp / f"{name}.shp",
                    name,
                    geoms,
                    short,
                    driver="ESRI Shapefile",
                    crs=crs_text,
                    encoding=encoding,
                )
                for f in sorted(tmp.glob(f"{name}.*")):
                    zf.write(f, f.name)
        return buf.getvalue(), "pitwatch-shp.zip"
