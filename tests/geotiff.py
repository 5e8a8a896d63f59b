"""Small GeoTIFFs made in memory for tests."""

from __future__ import annotations

import numpy as np
from rasterio.io import MemoryFile
from rasterio.transform import Affine


def float_tif(heights: np.ndarray, t: Affine, crs: str, nodata: float | None = None) -> bytes:
    """A one-band float32 GeoTIFF of `heights` on transform `t` in `crs`."""
    rows, cols = heights.shape
    with MemoryFile() as mem:
        with mem.open(
            driver="GTiff",
            width=cols,
            height=rows,
            count=1,
            dtype="float32",
            crs=crs,
            transform=t,
            nodata=nodata,
        ) as dst:
            dst.write(heights.astype(np.float32), 1)
        return bytes(mem.read())
