"""Loading the caster's compiled code before the first request needs it.

numba loads its cached machine code on a process's first cast (1-2 s here, whatever the
DEM's size); the app does it once at start in a background thread, on a tiny synthetic
terrain, so that the first locate a camera asks for does not wait for it.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
from affine import Affine

from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.crs import utm_crs_for
from app.geo.dem import DemGrid
from app.geo.georef import Site, locate, project
from app.geo.local import REFRACTION_K, LocalFrame
from app.geo.raycast import Terrain

log = logging.getLogger(__name__)


def warm_caster() -> None:
    """Locate and project a few pixels on a small synthetic hill (results discarded)."""
    lon, lat = 9.0, 45.0  # UTM 32N central meridian
    y, x = np.mgrid[0:64, 0:64]
    h = (100.0 + 20.0 * np.sin(x / 9.0) * np.cos(y / 7.0)).astype(np.float32)
    grid = DemGrid(h, Affine(25.0, 0, 499_200.0, 0, -25.0, 4_984_600.0), utm_crs_for(lon, lat))
    site = Site(
        Terrain.from_grid(grid),
        LocalFrame.build(grid, lat, lon, 700.0),
        160.0,
        REFRACTION_K,
        max_range_m=700.0,
    )
    cam = CameraModel.at_ptz(
        Intrinsics.linear(800, 800, 319.5, 239.5), Mount(), 45.0, -20.0, 1.0, 640, 480
    )
    loc = locate(site, cam, np.array([[320.0, 400.0], [100.0, 470.0]]))
    project(site, cam, loc.lon, loc.lat, loc.height)


_started = threading.Event()


def start_warmup() -> threading.Thread | None:
    """`warm_caster` in a daemon thread, once per process (a failure is logged, never
    raised); None when it was started before."""
    if _started.is_set():
        return None
    _started.set()

    def run() -> None:
        try:
            warm_caster()
        except Exception:  # pragma: no cover - warming is an optimisation only
            log.exception("warming the caster failed")

    t = threading.Thread(target=run, name="warm-caster", daemon=True)
    t.start()
    return t
