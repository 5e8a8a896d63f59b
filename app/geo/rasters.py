"""Untrusted raster bytes: opened as a GeoTIFF only, in memory, with GDAL barred from
other files and from the network, and its declared size checked before any pixel is read.

GDAL can open hundreds of formats, and some of them name other files or URLs (a VRT's
sources, a GeoTIFF's external-overview pointer); every path is fixed here (the in-memory
file), none is ever built from user input.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import rasterio
from rasterio.errors import RasterioError
from rasterio.io import DatasetReader, MemoryFile

from app.geo.errors import GeoError

ALLOWED_DRIVERS = ("GTiff",)
# GDAL configuration while an untrusted raster is open
SAFE_GDAL = {
    "GDAL_DISABLE_READDIR_ON_OPEN": "EMPTY_DIR",  # no directory listing: no sibling files
    "CPL_VSIL_CURL_ALLOWED_EXTENSIONS": "",  # no name matches: /vsicurl/ and kin open nothing
    "GDAL_HTTP_MAX_RETRY": "0",
    "GDAL_HTTP_TIMEOUT": "1",
    "GDAL_HTTP_CONNECTTIMEOUT": "1",
    "GDAL_PAM_ENABLED": "NO",  # no .aux.xml side files read or written
    "GDAL_GEOREF_SOURCES": "INTERNAL",  # no .tfw / .tab / .wld side files
    "GDAL_VRT_ENABLE_RAWRASTERBAND": "NO",
    "GDAL_VRT_ENABLE_PYTHON": "NO",
}
# GDAL's block cache while a DEM is imported or read (its default, 5 % of the RAM, would let
# one import keep over a gigabyte of decoded tiles)
GDAL_CACHE_MB = 64
# metadata domains that point GDAL at other datasets
_POINTER_DOMAINS = frozenset({"OVERVIEWS"})


def _refuse_pointers(src: DatasetReader, own: str, field: str) -> None:
    """Refuse a dataset that names another file (before anything makes GDAL follow it)."""
    pointers = _POINTER_DOMAINS & set(src.tag_namespaces() or ())
    if pointers:
        raise GeoError(
            f"the GeoTIFF's metadata ({', '.join(sorted(pointers))}) points at other files; "
            "upload a self-contained GeoTIFF",
            field,
        )
    if list(src.files) != [own]:
        raise GeoError("the GeoTIFF references other files; upload a self-contained one", field)


@contextmanager
def open_geotiff(
    data: bytes | Path,
    field: str = "file",
    max_cells: int | None = None,
    overview_level: int | None = None,
) -> Iterator[DatasetReader]:
    """Open GeoTIFF bytes (or a file PitWatch wrote itself) safely; GeoError naming `field`
    for anything else.

    `max_cells` caps width x height x bands as declared by the header, checked before any
    pixel is decoded (a few kilobytes of sparse tiles can declare gigabytes).
    `overview_level` opens that internal overview (0 = the first, half size) instead.
    """
    if (data.stat().st_size if isinstance(data, Path) else len(data)) == 0:
        raise GeoError("file is empty", field)
    with ExitStack() as stack:
        stack.enter_context(rasterio.Env(GDAL_CACHEMAX=GDAL_CACHE_MB, **SAFE_GDAL))
        if isinstance(data, Path):
            name = str(data)
            opener = lambda **kw: rasterio.open(name, driver=ALLOWED_DRIVERS[0], **kw)  # noqa: E731
        else:
            mem = stack.enter_context(MemoryFile(data))
            name = mem.name
            opener = lambda **kw: mem.open(driver=list(ALLOWED_DRIVERS), **kw)  # noqa: E731
        kw = {} if overview_level is None else {"overview_level": overview_level}
        try:
            src = opener(**kw)
        except RasterioError as exc:
            raise GeoError(
                "file is not a raster PitWatch accepts: only GeoTIFF is (GDAL said: "
                f"{str(exc).replace(name, '<upload>')[:120]})",
                field,
            ) from exc
        with src:
            if src.driver not in ALLOWED_DRIVERS:
                raise GeoError(f"file is a {src.driver} raster, not a GeoTIFF", field)
            cells = src.width * src.height * src.count
            if max_cells is not None and cells > max_cells:
                raise GeoError(
                    f"the GeoTIFF declares {src.width}x{src.height}x{src.count} = "
                    f"{cells:,} cells, over the limit of {max_cells:,}",
                    field,
                )
            _refuse_pointers(src, name, field)
            yield src
