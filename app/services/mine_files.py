"""Reading licence files as they come (Shapefile zip, GeoPackage, KML/KMZ) through GDAL.

Uploads are written to a private temporary directory; a zip gives up only the members
whose names end as expected (.shp .shx .dbf .prj .cpg .kml .gpkg), by base name, after
checks on member count, total uncompressed size and path traversal. KML that names a
NetworkLink or declares a DOCTYPE / entity is refused before GDAL sees it, so nothing is
fetched. GDAL's errors reach the client without the temporary path.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
import zipfile
from dataclasses import dataclass, field
from datetime import date, datetime
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import pyogrio
import shapely
from pyogrio.raw import read as ogr_read

from app.errors import InvalidError
from app.geo.polygons import to_geojson
from app.services import mine_file_guard as guard
from app.services.mine_file_encoding import dbf_encoding, normalize_encoding, trim_dbf_names

FORMATS = ("shapefile", "gpkg", "kml", "kmz", "geojson", "csv")
MAX_ZIP_MEMBERS = 200
MAX_UNZIPPED_BYTES = 256 * 1024 * 1024
_WANTED = (".shp", ".shx", ".dbf", ".prj", ".cpg", ".kml", ".gpkg")
_FILE = ["body", "file"]
_KML_REFUSED = re.compile(rb"<\s*(?:[\w.-]+:)?NetworkLink\b|<!\s*(?:DOCTYPE|ENTITY)", re.I)
# the Chinese ExtendedData names as they are (LIBKML would launder them to underscores)
pyogrio.set_gdal_config_options({"LIBKML_LAUNDER_FIELD_NAMES": "NO"})


@dataclass
class FileFeatures:
    """What a licence file holds: its rows (properties, WGS84-or-source GeoJSON geometry)."""

    format: str
    encoding: str
    crs: str | None
    layers: list[str] = field(default_factory=list)
    columns: list[str] = field(default_factory=list)
    rows: list[tuple[dict[str, Any], dict[str, Any]]] = field(default_factory=list)
    skipped: int = 0


def detect_format(data: bytes, filename: str, given: str | None) -> str:
    """The upload's format: the one given, else from magic bytes, else from the name."""
    if given:
        if given not in FORMATS:
            raise InvalidError(f"format must be one of {list(FORMATS)}", ["body", "format"])
        return given
    name = filename.lower()
    if data[:4] == b"PK\x03\x04":
        try:
            names = [n.lower() for n in zipfile.ZipFile(BytesIO(data)).namelist()]
        except zipfile.BadZipFile as exc:
            raise InvalidError("a damaged zip file", _FILE) from exc
        if any(n.endswith(".shp") for n in names):
            return "shapefile"
        if any(n.endswith(".kml") for n in names):
            return "kmz"
        raise InvalidError("the zip holds no .shp (Shapefile) and no .kml (KMZ)", _FILE)
    if data[:16] == b"SQLite format 3\x00":
        return "gpkg"
    head = data[:4096].lstrip(b"\xef\xbb\xbf \t\r\n")
    if head.startswith(b"<") and b"<kml" in head.lower():
        return "kml"
    if head.startswith(b"{") or name.endswith((".json", ".geojson")):
        return "geojson"
    by_name = {".gpkg": "gpkg", ".kml": "kml", ".kmz": "kmz", ".zip": "shapefile"}
    return next((f for ext, f in by_name.items() if name.endswith(ext)), "csv")


def _safe_members(zf: zipfile.ZipFile) -> list[zipfile.ZipInfo]:
    """The members worth extracting, after the count, size and traversal checks."""
    infos = zf.infolist()
    if len(infos) > MAX_ZIP_MEMBERS:
        raise InvalidError(f"the zip has over {MAX_ZIP_MEMBERS} members", _FILE)
    if sum(i.file_size for i in infos) > MAX_UNZIPPED_BYTES:
        raise InvalidError(f"the zip unpacks to over {MAX_UNZIPPED_BYTES} bytes", _FILE)
    out, seen = [], set()
    for info in infos:
        parts = info.filename.replace("\\", "/").split("/")
        if info.filename.startswith(("/", "\\")) or ".." in parts or ":" in parts[0]:
            raise InvalidError(f"the zip member {info.filename[:80]!r} leaves its folder", _FILE)
        base = parts[-1]
        if info.is_dir() or not base.lower().endswith(_WANTED) or base.startswith("."):
            continue
        if base.lower() in seen:
            raise InvalidError(f"the zip holds two files named {base[:80]!r}", _FILE)
        seen.add(base.lower())
        out.append(info)
    return out


def _unzip(data: bytes, into: Path) -> list[Path]:
    """Extract the expected members by base name, counting the bytes really written."""
    try:
        zf = zipfile.ZipFile(BytesIO(data))
        total, paths = 0, []
        for info in _safe_members(zf):
            base = info.filename.replace("\\", "/").split("/")[-1]
            target = into / base
            with zf.open(info) as src, open(target, "wb") as dst:
                while chunk := src.read(1 << 20):
                    total += len(chunk)
                    if total > MAX_UNZIPPED_BYTES:
                        raise InvalidError(
                            f"the zip unpacks to over {MAX_UNZIPPED_BYTES} bytes", _FILE
                        )
                    dst.write(chunk)
            paths.append(target)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, EOFError) as exc:
        raise InvalidError(f"a damaged or unsupported zip file: {exc}", _FILE) from exc
    except (ValueError, RuntimeError) as exc:  # e.g. an encrypted member
        raise InvalidError(f"the zip cannot be read: {exc}", _FILE) from exc
    return paths


def _value(v: Any) -> Any:
    """A plain Python value of a GDAL field (dates as ISO text, NaN / NaT as None)."""
    if isinstance(v, np.datetime64):
        return None if np.isnat(v) else str(v.astype("datetime64[D]"))
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, datetime | date):
        return v.isoformat()[:10]
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    return v.strip() if isinstance(v, str) else v


def _areal(wkb: bytes | None) -> dict[str, Any] | None:
    """The 2-D Polygon / MultiPolygon GeoJSON of a feature, None for a point or a line."""
    if wkb is None:
        return None
    geom = shapely.force_2d(shapely.from_wkb(wkb))
    if geom.geom_type == "GeometryCollection":
        polys = [g for g in shapely.get_parts(geom) if g.geom_type in ("Polygon", "MultiPolygon")]
        parts = [p for g in polys for p in shapely.get_parts(g)]
        geom = shapely.MultiPolygon(parts) if len(parts) > 1 else (parts[0] if parts else geom)
    if geom.geom_type not in ("Polygon", "MultiPolygon") or geom.is_empty:
        return None
    return to_geojson(geom)


def _gdal_message(exc: Exception, tmp: str) -> str:
    """GDAL's message without the temporary path."""
    return str(exc).replace(tmp + os.sep, "").replace(tmp, "")[:300]


def _source(fmt: str, data: bytes, tmp: Path) -> Path:
    """The path GDAL opens for the upload, written under `tmp`."""
    if fmt in ("shapefile", "kmz"):
        paths = _unzip(data, tmp)
        ext = ".shp" if fmt == "shapefile" else ".kml"
        found = sorted(p for p in paths if p.suffix.lower() == ext)
        if not found:
            raise InvalidError(f"the zip holds no {ext} file", _FILE)
        if fmt == "kmz":
            _check_kml(found[0].read_bytes())
            return found[0]
        guard.check_shapefiles(tmp)
        return tmp
    path = tmp / ("upload.gpkg" if fmt == "gpkg" else "upload.kml")
    if fmt == "kml":
        _check_kml(data)
    path.write_bytes(data)
    if fmt == "gpkg":
        guard.check_gpkg(path)
    return path


def _check_kml(data: bytes) -> None:
    """Refuse KML that would make GDAL fetch something (NetworkLink, DTD, entities)."""
    guard.check_kml(data)
    if _KML_REFUSED.search(data):
        raise InvalidError(
            "the KML has a NetworkLink or a DOCTYPE / ENTITY declaration; PitWatch reads "
            "only what the file itself holds",
            _FILE,
        )


def _layers(src: Path, fmt: str, layer: str | None) -> list[str]:
    """The layers to read: the one asked for, else `mines` when present, else all."""
    names = [str(n) for n, _ in pyogrio.list_layers(src)]
    if fmt == "shapefile":
        names = sorted(names)
    if layer is not None:
        if layer not in names:
            raise InvalidError(f"no layer {layer[:80]!r}; the file has {names}", ["body", "layer"])
        return [layer]
    if not names:
        raise InvalidError("the file has no layers", _FILE)
    return ["mines"] if "mines" in names else names


def read_features(
    data: bytes, fmt: str, encoding: str | None, layer: str | None, crs: str | None
) -> FileFeatures:
    """The rows of a Shapefile zip, GeoPackage, KML or KMZ; `crs` overrides the file's."""
    with tempfile.TemporaryDirectory(prefix="pitwatch-import-") as tmpdir:
        tmp = Path(tmpdir)
        try:
            return _read(data, fmt, encoding, layer, crs, tmp)
        except InvalidError:
            raise
        except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError) as exc:
            raise InvalidError(
                f"GDAL cannot read the {fmt}: {_gdal_message(exc, tmpdir)}", _FILE
            ) from None
        except (RuntimeError, ValueError, UnicodeError, shapely.errors.ShapelyError) as exc:
            raise InvalidError(
                f"the {fmt} cannot be read: {_gdal_message(exc, tmpdir)}", _FILE
            ) from None


def _read(
    data: bytes, fmt: str, encoding: str | None, layer: str | None, crs: str | None, tmp: Path
) -> FileFeatures:
    """read_features inside its temporary directory."""
    src = _source(fmt, data, tmp)
    used = "UTF-8"
    if fmt == "shapefile":
        dbfs = sorted(tmp.glob("*.dbf")) + sorted(tmp.glob("*.DBF"))
        cpg = next(iter(sorted(tmp.glob("*.cpg")) + sorted(tmp.glob("*.CPG"))), None)
        if encoding:
            used = normalize_encoding(encoding, ["body", "encoding"])
        elif cpg is not None and cpg.read_bytes().strip():
            used = normalize_encoding(cpg.read_bytes().decode("latin-1"), [*_FILE, cpg.name])
        elif dbfs:
            used = dbf_encoding(dbfs[0])
        if used.replace("-", "").upper() == "UTF8":
            for dbf in dbfs:
                trim_dbf_names(dbf)
    out = FileFeatures(fmt, used, None)
    guard.check_driver(src, fmt)
    out.layers = _layers(src, fmt, layer)
    guard.check_count(src, out.layers)
    for name in out.layers:
        meta, _, geoms, values = ogr_read(
            src, layer=name, encoding=used if fmt == "shapefile" else None, force_2d=True
        )
        file_crs = meta.get("crs")
        if crs is None and file_crs is None:
            raise InvalidError(
                f"layer {name!r} has no CRS (a Shapefile without its .prj); give crs",
                ["body", "crs"],
            )
        if crs is None and out.crs is not None and str(file_crs) != out.crs:
            raise InvalidError(f"the layers {out.layers} are in different CRSs", ["body", "layer"])
        out.crs = crs or str(file_crs)
        for c in meta["fields"]:
            if str(c) not in out.columns:
                out.columns.append(str(c))
        cols = [str(c) for c in meta["fields"]]
        for i, wkb in enumerate(geoms):
            geo = _areal(wkb)
            if geo is None:
                out.skipped += 1
                continue
            out.rows.append(({c: _value(values[j][i]) for j, c in enumerate(cols)}, geo))
    if not out.rows:
        raise InvalidError("the file has no polygon features", _FILE)
    return out
