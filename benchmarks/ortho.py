"""Speed of the frame on the map: a 1024x1024 ortho from a 1920x1080 demo frame.

Run: python3 benchmarks/ortho.py [--runs 3] [--side 1024]

The demo site (Tower A at its preset, a 1920x1080 lens with the demo's field of view), a
square Web Mercator extent around its footprint, `--side` pixels a side. Per run:

- map: `app.geo.ortho.sampling_map` from nothing (pyproj nodes, DEM heights, projection,
  the depth image and the exact casts of the unsure points, the fixed-point maps);
- drape: `ortho.drape` with that map (cv2.remap of the BGRA frame);
- png: `cv2.imencode` at the service's level (app/services/ortho.PNG_LEVEL);
- jpeg: decoding the stored frame (the service does it for every new PNG);
- cold total: jpeg + map + drape + png, what a request for a new view costs;
- baseline: a plain per-pixel cv2.remap (INTER_LINEAR, float32 maps) of the same frame
  through the same map precomputed, the floor of any drape; ratios are against it;
- peak memory: tracemalloc's peak over one more (untimed) map build, against the bytes of
  the map it makes, and with the map built in one piece (`band_px` the whole image).

numba's kernels are compiled (or loaded from its cache) by one untimed build first. Every
figure is the median (min-max) over `--runs` runs; the short steps take the best of 5
timings within a run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.demo.render import background, view, world_for
from app.demo.scenario import CAMERAS
from app.geo import ortho
from app.geo.overlay import footprint
from app.services.ortho import PNG_LEVEL


def timed(fn: Callable[[], Any], repeats: int = 1) -> tuple[float, Any]:
    """Fastest wall time of several calls, and the last result."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _fmt(xs: list[float], scale: float = 1000.0, spec: str = ".0f") -> str:
    """Median (min-max), in ms by default."""
    v = [x * scale for x in xs]
    return f"{statistics.median(v):{spec}} ({min(v):{spec}}-{max(v):{spec}})"


def square(ext: ortho.Extent, side: int) -> ortho.Extent:
    """A square extent of `side` pixels around the same centre, covering `ext`."""
    span = max(ext.east - ext.west, ext.north - ext.south)
    cx, cy = (ext.west + ext.east) / 2, (ext.south + ext.north) / 2
    return ortho.Extent(cx - span / 2, cy - span / 2, cx + span / 2, cy + span / 2, side, side)


def one_run(v: Any, ext: ortho.Extent, jpeg: bytes) -> dict[str, Any]:
    """One run's timings (s) and the PNG sizes by compression level."""
    t_map, smap = timed(lambda: ortho.sampling_map(v.site, v.model, ext))
    t_jpeg, img = timed(lambda: cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), 5)
    t_drape, out = timed(lambda: ortho.drape(img, smap), 5)
    level = [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL]
    t_png, _ = timed(lambda: cv2.imencode(".png", out, level), 5)
    mx, my = cv2.convertMaps(smap.map1, smap.map2, cv2.CV_32FC1)
    t_base, _ = timed(lambda: cv2.remap(img, mx, my, cv2.INTER_LINEAR), 5)
    levels = {}
    for lvl in (0, 1, 3, 6):
        flags = [cv2.IMWRITE_PNG_COMPRESSION, lvl]
        t_l, (_, buf) = timed(lambda flags=flags: cv2.imencode(".png", out, flags), 3)
        levels[lvl] = (t_l, len(buf))
    return {
        "map": t_map,
        "drape": t_drape,
        "png": t_png,
        "jpeg": t_jpeg,
        "total": t_jpeg + t_map + t_drape + t_png,
        "baseline": t_base,
        "levels": levels,
        "counts": smap.counts,
        "map_mb": smap.nbytes / 2**20,
    }


def peak_mb(fn: Callable[[], Any]) -> float:
    """tracemalloc's peak (MB) over one call (numpy's buffers are traced)."""
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def main() -> None:
    """Print the figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--side", type=int, default=1024)
    args = ap.parse_args()
    world = world_for()
    spec = replace(CAMERAS[0], width=1920, height=1080, fx1=CAMERAS[0].fx1 * 1920 / 1280)
    v = view(world, spec, spec.presets[0])
    frame = background(world, v)
    jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()
    ext = square(ortho.extent_for(footprint(v.site, v.model), size=args.side), args.side)
    ortho.sampling_map(v.site, v.model, ext)  # compile / load the kernels
    runs = [one_run(v, ext, jpeg) for _ in range(args.runs)]
    counts = runs[-1]["counts"]
    print(
        f"ortho {ext.width}x{ext.height} from a {spec.width}x{spec.height} frame, "
        f"{counts['visible']} of {counts['pixels']} pixels shown ({counts['in_frame']} in "
        f"frame), {args.runs} runs, load average {os.getloadavg()[0]:.1f}"
    )
    base = [r["baseline"] for r in runs]
    print("step | ms, median (min-max) | ratio to the plain remap")
    for k in ("map", "drape", "png", "jpeg", "total", "baseline"):
        xs = [r[k] for r in runs]
        ratios = [a / b for a, b in zip(xs, base, strict=True)]
        print(f"{k} | {_fmt(xs)} | {_fmt(ratios, 1.0, '.1f')}x")
    print("PNG level | ms | bytes")
    for lvl in (0, 1, 3, 6):
        ts = [r["levels"][lvl][0] for r in runs]
        print(f"{lvl} | {_fmt(ts, spec='.1f')} | {runs[-1]['levels'][lvl][1]}")
    whole = ext.width * ext.height
    banded = peak_mb(lambda: ortho.sampling_map(v.site, v.model, ext))
    one = peak_mb(lambda: ortho.sampling_map(v.site, v.model, ext, band_px=whole))
    own = runs[-1]["map_mb"]
    print(
        f"map peak memory: {banded:.0f} MB in bands of {ortho.BAND_PX} px, {one:.0f} MB in "
        f"one piece, for a map of {own:.0f} MB ({banded / own:.1f}x and {one / own:.1f}x)"
    )
    ok = statistics.median(r["total"] for r in runs) < 1.0
    print(f"cold full ortho under 1 s: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
