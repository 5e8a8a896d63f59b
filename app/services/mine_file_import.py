"""Import of licence files in any supported format, with a column mapping and a dry run.

Shapefile, GeoPackage, KML and KMZ are read through GDAL (`mine_files`); GeoJSON and the
corner-point CSV as before. Each feature is one mine, unless a `part` (区块) column is
mapped: then the features of one licence number are its blocks, in block order, each with
its own elevation range. A dry run validates everything, previews it and stores nothing.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import shapely.geometry
from sqlalchemy.orm import Session

from app.db.engine import write_lock
from app.db.models import Mine
from app.errors import InvalidError
from app.services import import_elevations as elev
from app.services import mine_columns as cols
from app.services import mine_files
from app.services.mine_import import (
    _mine_fields,
    check_options,
    parse_csv,
    parse_geojson,
    store_records,
)

PREVIEW_FEATURES = 10


@dataclass(frozen=True)
class ImportOptions:
    """The import form's fields besides the file and the datum."""

    crs: str | None = None
    on_conflict: str = "error"
    xy_order: str = "easting_northing"
    format: str | None = None
    encoding: str | None = None
    layer: str | None = None
    mapping: str | None = None
    dry_run: bool = False


def _polygons(geo: dict[str, Any]) -> list[Any]:
    """The polygon coordinate lists of a Polygon or MultiPolygon."""
    return [geo["coordinates"]] if geo["type"] == "Polygon" else list(geo["coordinates"])


def records_from_features(
    ff: mine_files.FileFeatures, mapping: dict[str, str | None]
) -> list[dict[str, Any]]:
    """Mine records from a file's rows by the mapping."""
    by_part = mapping.get("part") is not None
    ranged = ("elevation_range", "min_elevation_m", "max_elevation_m")
    stated = (any(mapping.get(k) for k in ranged), mapping.get("vertical_datum") is not None)
    groups: OrderedDict[str, dict[str, Any]] = OrderedDict()
    for i, (row, geo) in enumerate(ff.rows):
        loc: list[str | int] = ["body", "file", "features", i]
        props = cols.props_of(row, mapping)
        fields = _mine_fields(props, [*loc, "properties"])
        key = fields["licence_no"]
        if key in groups and not by_part:
            raise InvalidError(
                f"licence_no {key!r} appears twice (map a part / 区块 column for blocks)", loc
            )
        g = groups.setdefault(key, {"fields": fields, "loc": loc, "polys": [], "elev": {}})
        try:
            part = int(float(props.get("part") or 0)) if by_part else 0
        except ValueError as exc:
            raise InvalidError("a block number must be a whole number", [*loc, "part"]) from exc
        g["polys"].extend((part, p) for p in _polygons(geo))
        elev.note_range(g["elev"], part, elev.row_range(props, loc), loc)
        elev.note_datum(g, props, loc)
    records = []
    for g in groups.values():
        polys = sorted(g["polys"], key=lambda p: p[0])
        coords = [c for _, c in polys]
        rec = dict(g["fields"])
        rec.update(
            elev.mine_fields([p for p, _ in polys], g["elev"], elev.Preamble(), g.get("vd"), stated)
        )
        area = (
            {"type": "Polygon", "coordinates": coords[0]}
            if len(coords) == 1
            else {"type": "MultiPolygon", "coordinates": coords}
        )
        rec.update(licensed_area=area, crs=ff.crs or "EPSG:4326", _loc=g["loc"])
        records.append(rec)
    return records


def _geojson(text: str, opts: ImportOptions, info: dict[str, Any]) -> list[dict[str, Any]]:
    """GeoJSON records, with the mapping applied to each feature's properties."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError:
        return parse_geojson(text, opts.crs)  # its own error message
    feats = doc.get("features") if isinstance(doc, dict) else None
    columns: list[str] = []
    for f in feats if isinstance(feats, list) else []:
        props = f.get("properties") if isinstance(f, dict) else None
        if isinstance(props, dict):
            columns += [str(k) for k in props if str(k) not in columns]
    mapping, guessed = cols.resolve(columns, cols.parse_mapping(opts.mapping))
    mapping.pop("part", None)
    renamed = {k: c for k, c in mapping.items() if c is not None and c != k}
    for f in feats if isinstance(feats, list) else []:
        if renamed and isinstance(f, dict) and isinstance(f.get("properties"), dict):
            f["properties"].update(cols.props_of(f["properties"], renamed))
    info.update(columns=columns, mapping=mapping, guessed=guessed)
    info["feature_count"] = len(feats) if isinstance(feats, list) else 0
    return parse_geojson(json.dumps(doc), opts.crs)


def _records(
    data: bytes, filename: str, opts: ImportOptions
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The records of an upload and what the preview says of the file."""
    fmt = mine_files.detect_format(data, filename, opts.format)
    info: dict[str, Any] = {"format": fmt, "layers": [], "encoding": "UTF-8", "crs": opts.crs}
    info.update(columns=[], mapping={}, guessed=[], feature_count=0, skipped_features=0)
    if fmt in ("geojson", "csv"):
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InvalidError(f"the {fmt} is not UTF-8 text", ["body", "file"]) from exc
        if fmt == "geojson":
            return _geojson(text, opts, info), info
        records = parse_csv(text, opts.crs, opts.xy_order)
        info["feature_count"] = len(records)
        return records, info
    ff = mine_files.read_features(data, fmt, opts.encoding, opts.layer, opts.crs)
    given = cols.parse_mapping(opts.mapping)
    mapping, guessed = cols.resolve(ff.columns, given, fmt == "shapefile")
    info.update(layers=ff.layers, encoding=ff.encoding, crs=ff.crs, columns=ff.columns)
    info.update(mapping=mapping, guessed=guessed, feature_count=len(ff.rows))
    info["skipped_features"] = ff.skipped
    return records_from_features(ff, mapping), info


def _preview(mine: Mine, how: str) -> dict[str, Any]:
    """One stored-to-be mine as the preview shows it."""
    geom = shapely.geometry.shape(mine.licensed_area)
    return {
        "name": mine.name,
        "licence_no": mine.licence_no,
        "valid_from": mine.valid_from,
        "valid_to": mine.valid_to,
        "min_elevation_m": mine.min_elevation_m,
        "max_elevation_m": mine.max_elevation_m,
        "area_m2": mine.area_m2,
        "bbox": list(geom.bounds),
        "parts": len(getattr(geom, "geoms", [geom])),
        "action": how,
    }


def import_upload(
    session: Session,
    data: bytes,
    filename: str,
    opts: ImportOptions,
    actor: str,
    datum: dict[str, Any] | None = None,
) -> tuple[list[tuple[Mine, str]], dict[str, Any]]:
    """Import an upload (all or nothing); with dry_run, (no mines, the preview) and nothing
    is stored."""
    check_options(session, opts.crs, opts.on_conflict, datum)
    records, info = _records(data, filename, opts)
    if not opts.dry_run:
        return store_records(session, records, opts.on_conflict, actor, datum), info
    write_lock(session)  # a dry run reads, then writes in its savepoint: not beside an import
    savepoint = session.begin_nested()
    try:
        done = store_records(session, records, opts.on_conflict, actor, datum)
        info["mine_count"] = len(done)
        info["features"] = [_preview(m, how) for m, how in done[:PREVIEW_FEATURES]]
    finally:
        savepoint.rollback()
    return [], info
