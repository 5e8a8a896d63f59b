"""PNG reports a person can read: intrinsics (per-view errors, coverage) and reference points.

Their text is language-neutral (numbers, units and symbols: fx, k1, RMS, px, n used/all);
the dashboard's catalogue explains the colours next to the link (blue: used, red: dropped
or outlier, green: RMS)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from app.geo.zhang import COVERAGE_CELLS, ZhangResult, coverage_grid

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_INK = (40, 40, 40)
_GRID = (215, 215, 215)
_BLUE = (190, 110, 30)
_RED = (40, 40, 210)
_GREEN = (60, 160, 60)


def _text(img: np.ndarray, s: str, xy: tuple[int, int], scale: float = 0.45, color=_INK) -> None:  # type: ignore[no-untyped-def]
    """Anti-aliased label."""
    cv2.putText(img, s, xy, _FONT, scale, color, 1, cv2.LINE_AA)


def _png(img: np.ndarray) -> bytes:
    """Encode as PNG."""
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def _coverage_panel(img: np.ndarray, res: ZhangResult, x0: int, y0: int, width: int) -> None:
    """The image frame with its coarse cells shaded by coverage and every detected point."""
    w, h = res.image_size
    s = width / w
    height = int(round(h * s))
    nx, ny = COVERAGE_CELLS
    hit = coverage_grid(res.points, res.image_size)
    for j in range(ny):
        for i in range(nx):
            a = (x0 + int(i * width / nx), y0 + int(j * height / ny))
            b = (x0 + int((i + 1) * width / nx), y0 + int((j + 1) * height / ny))
            cv2.rectangle(img, a, b, (225, 245, 225) if hit[j, i] else (225, 225, 250), -1)
            cv2.rectangle(img, a, b, _GRID, 1)
    n = max(len(res.points), 1)
    colors = cv2.applyColorMap(np.linspace(0, 255, n).astype(np.uint8).reshape(-1, 1), 2)
    for k, p in enumerate(res.points):
        c = tuple(int(v) for v in colors[k, 0])
        for u, v in p:
            cv2.circle(img, (x0 + int(u * s), y0 + int(v * s)), 2, c, -1, cv2.LINE_AA)
    cv2.rectangle(img, (x0, y0), (x0 + width, y0 + height), _INK, 1)
    _text(img, f"[{nx}x{ny}] {res.coverage:.0%}", (x0, y0 + height + 18))


def _bars_panel(
    img: np.ndarray, bars: Sequence[tuple[str, float, bool]], rms: float, box: tuple[int, ...]
) -> None:
    """Vertical bars of per-view errors (red = dropped) with the overall RMS as a line."""
    x0, y0, width, height = box
    top = max([b[1] for b in bars] + [rms, 1e-6]) * 1.15
    cv2.rectangle(img, (x0, y0), (x0 + width, y0 + height), _INK, 1)
    for t in np.linspace(0, top, 5)[1:]:
        y = y0 + height - int(t / top * height)
        cv2.line(img, (x0, y), (x0 + width, y), _GRID, 1)
        _text(img, f"{t:.3f}", (x0 - 48, y + 4), 0.35)
    bw = width / max(len(bars), 1)
    for i, (name, err, dropped) in enumerate(bars):
        a = (x0 + int(i * bw + bw * 0.15), y0 + height - int(err / top * height))
        b = (x0 + int((i + 1) * bw - bw * 0.15), y0 + height)
        cv2.rectangle(img, a, b, _RED if dropped else _BLUE, -1)
        if len(bars) <= 40:
            label = name.rsplit("/", 1)[-1][:10]
            org = (a[0], y0 + height + 12 + (i % 2) * 11)
            _text(img, label, org, 0.3)
    y = y0 + height - int(rms / top * height)
    cv2.line(img, (x0, y), (x0 + width, y), _GREEN, 1, cv2.LINE_AA)
    _text(img, f"RMS {rms:.3f} px", (x0 + width - 110, y - 5), 0.4, _GREEN)
    _text(img, "px", (x0, y0 - 8))


def intrinsics_report(res: ZhangResult) -> bytes:
    """PNG: summary, image coverage of all detected points, per-view error bars."""
    img = np.full((620, 1240, 3), 255, np.uint8)
    sd = res.std
    _text(
        img,
        f"fx {res.fx:.2f} +/- {sd['fx']:.2f}   fy {res.fy:.2f} +/- {sd['fy']:.2f}   "
        f"cx {res.cx:.2f} +/- {sd['cx']:.2f}   cy {res.cy:.2f} +/- {sd['cy']:.2f}   "
        f"RMS {res.rms_px:.3f} px",
        (20, 28),
        0.55,
    )
    dist = " ".join(f"{d:+.4f}" for d in res.dist)
    _text(
        img,
        f"k1 k2 p1 p2 k3: {dist}   n {len(res.views)}/{len(res.views) + len(res.rejected)}",
        (20, 52),
    )
    _coverage_panel(img, res, 20, 80, 520)
    bars = [(v["name"], v["error_px"], False) for v in res.views]
    bars += [(r["name"], r["error_px"], True) for r in res.rejected if "error_px" in r]
    _bars_panel(img, bars, res.rms_px, (640, 100, 580, 440))
    return _png(img)


def reference_points_report(
    width: int, height: int, points: list[dict[str, Any]], rms_px: float, scale: float = 10.0
) -> bytes:
    """PNG: each reference pixel with its residual vector (×scale) drawn in the image frame."""
    s = min(1000 / width, 700 / height)
    w, h = int(width * s), int(height * s)
    img = np.full((h + 70, w + 40, 3), 255, np.uint8)
    x0, y0 = 20, 40
    cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), _INK, 1)
    for p in points:
        a = (x0 + int(p["u"] * s), y0 + int(p["v"] * s))
        du, dv = p["residual_px"]["du"], p["residual_px"]["dv"]
        b = (int(a[0] + du * scale * s), int(a[1] + dv * scale * s))
        color = _RED if p.get("outlier") else _BLUE
        cv2.circle(img, a, 4, color, 1, cv2.LINE_AA)
        cv2.arrowedLine(img, a, b, color, 1, cv2.LINE_AA, tipLength=0.2)
        _text(img, str(p.get("label") or p["index"]), (a[0] + 6, a[1] - 6), 0.4, color)
    _text(
        img,
        f"du, dv x{scale:g}   RMS {rms_px:.2f} px   n {len(points)}",
        (x0, 26),
        0.5,
    )
    return _png(img)
