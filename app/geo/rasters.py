"""Untrusted raster bytes: opened as a GeoTIFF only, in memory, with GDAL barred from
other files and from the network, and its declared size checked before any pixel is read.

GDAL can open hundreds of formats, and some of them name other files or URLs (a VRT's
sources, a GeoTIFF's external-overview pointer); every path is fixed here (the in-memory
file), none is ever built from user input.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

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
    data: bytes, field: str = "file", max_cells: int | None = None
) -> Iterator[DatasetReader]:
    """Open GeoTIFF bytes safely; GeoError naming `field` for anything else.

    `max_cells` caps width x height x bands as declared by the header, checked before any
    pixel is decoded (a few kilobytes of sparse tiles can declare gigabytes).
    """
    if not data:
        raise GeoError("file is empty", field)
    with rasterio.Env(**SAFE_GDAL), MemoryFile(data) as mem:
        try:
            src = mem.open(driver=list(ALLOWED_DRIVERS))
        except RasterioError as exc:
            raise GeoError(
                "file is not a raster PitWatch accepts: only GeoTIFF is (GDAL said: "
                f"{str(exc).replace(mem.name, '<upload>')[:120]})",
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
            _refuse_pointers(src, mem.name, field)
            yield src
