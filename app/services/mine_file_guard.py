"""What GDAL may open of a licence upload: each format's signature, one driver, no VRT.

GDAL tries every driver it has on a path, and some of them (the OGR VRT above all) name
other files, SQL against other databases or URLs. So the OGR VRT driver is taken out of
pyogrio's GDAL when this module loads, /vsicurl/ may read nothing, each upload must carry
its format's signature (SQLite header and GeoPackage application id, a `kml` root element,
the Shapefile magic 9994), and a file GDAL opens with any driver but the expected one is
refused before a feature is read.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re
import sqlite3
from pathlib import Path

import pyogrio

from app.errors import InvalidError

MAX_FEATURES = 10_000
DRIVERS = {"shapefile": "ESRI Shapefile", "gpkg": "GPKG", "kml": ("LIBKML", "KML")}
_FILE = ["body", "file"]
_GPKG_IDS = (b"GPKG", b"GP10", b"GP11")
_PROLOG = re.compile(rb"\s*(?:<\?.*?\?>|<!--.*?-->)", re.S)
_KML_ROOT = re.compile(rb"<(?:[\w.-]+:)?kml[\s>/]")


def _drop_vrt_driver() -> None:
    """Deregister OGR_VRT from pyogrio's GDAL, and keep GDAL_SKIP on a later AllRegister."""
    pyogrio.set_gdal_config_options(
        {
            "GDAL_SKIP": "OGR_VRT",
            "CPL_VSIL_CURL_ALLOWED_EXTENSIONS": ".pitwatch-never",
            "GDAL_HTTP_MAX_RETRY": "0",
        }
    )
    if "OGR_VRT" not in pyogrio.list_drivers():
        return
    here = os.path.join(os.path.dirname(pyogrio.__file__), "..", "pyogrio.libs", "libgdal*")
    found = glob.glob(here)
    lib = ctypes.CDLL(found[0]) if found else ctypes.CDLL(None)
    lib.GDALGetDriverByName.restype = ctypes.c_void_p
    lib.GDALGetDriverByName.argtypes = [ctypes.c_char_p]
    lib.GDALDeregisterDriver.argtypes = [ctypes.c_void_p]
    driver = lib.GDALGetDriverByName(b"OGR_VRT")
    if driver:
        lib.GDALDeregisterDriver(driver)
    if "OGR_VRT" in pyogrio.list_drivers():
        raise RuntimeError("the OGR VRT driver could not be disabled")


_drop_vrt_driver()


def check_kml(data: bytes) -> None:
    """Refuse bytes whose root element is not `kml` (after a BOM, declaration, comments)."""
    text = data[:65536].removeprefix(b"\xef\xbb\xbf")
    pos = 0
    while m := _PROLOG.match(text, pos):
        pos = m.end()
    rest = text[pos:].lstrip()
    if not _KML_ROOT.match(rest):
        raise InvalidError("the file is not KML (its root element is not <kml>)", _FILE)


def check_gpkg(path: Path) -> None:
    """Refuse a file that is not an SQLite database holding a GeoPackage."""
    with open(path, "rb") as f:
        head = f.read(100)
    if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
        raise InvalidError("the file is not a GeoPackage (no SQLite header)", _FILE)
    if head[68:72] in _GPKG_IDS:
        return
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            con.execute("SELECT 1 FROM gpkg_contents LIMIT 1").fetchall()
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise InvalidError("the file is not a GeoPackage (no gpkg_contents)", _FILE) from exc


def check_shapefiles(folder: Path) -> None:
    """Refuse a .shp without the Shapefile file code 9994."""
    for shp in folder.iterdir():
        if shp.suffix.lower() == ".shp":
            with open(shp, "rb") as f:
                if f.read(4) != (9994).to_bytes(4, "big"):
                    raise InvalidError(
                        f"{shp.name!r} is not a Shapefile (no file code 9994)", _FILE
                    )


def check_driver(src: Path, fmt: str) -> None:
    """Refuse a source GDAL opens with any driver but the format's own."""
    kind = "kml" if fmt == "kmz" else fmt
    allowed = DRIVERS[kind]
    driver = str(pyogrio.read_info(src, layer=0).get("driver"))
    if driver not in (allowed if isinstance(allowed, tuple) else (allowed,)):
        raise InvalidError(f"the file opens as {driver[:40]!r}, not as {fmt}", _FILE)


def check_count(src: Path, layers: list[str]) -> None:
    """Refuse more than MAX_FEATURES features over the layers, counted before reading."""
    total = 0
    for name in layers:
        count = int(pyogrio.read_info(src, layer=name, force_feature_count=True)["features"])
        total += max(count, 0)
        if total > MAX_FEATURES:
            raise InvalidError(
                f"the file has over {MAX_FEATURES} features; split it into smaller files", _FILE
            )
