"""PTZ mapping: what a camera head reports (ONVIF's normalised spaces, or degrees) as the
native readings (pan°, tilt°, zoom×) that a calibration's Mount turns into angles (DESIGN §4).

ONVIF Profile S heads report pan and tilt in a generic space of -1..1 and zoom in 0..1; what
those numbers mean in degrees is the vendor's (pan -1..1 is usually 0..360° or -180..180°,
tilt -1..1 anything from -90..0° to -15..90°, and some heads count tilt the other way). A
mapping is stored with each calibration version: per axis a linear map from the declared raw
range to native values (a decreasing map is a reversed axis), or a table of (raw, value)
points fitted from reference views, interpolated piecewise-linearly. `space="degrees"` is a
head whose readings are already degrees (Hikvision ISAPI, Dahua, ONVIF's degree spaces).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from annotated_types import Ge, Le, MaxLen, doc

from app.geo.errors import GeoError

Raw = Annotated[float, Ge(-1e6), Le(1e6), doc("reported value")]
Value = Annotated[float, Ge(-1e6), Le(1e6), doc("native reading (degrees, or zoom ×)")]
TOLERANCE = 1e-6  # a reading this far past its declared range is still accepted (rounding)


@dataclass(frozen=True)
class TablePoint:
    """One fitted point of an axis: a reported value and the native reading it means."""

    raw: Raw
    value: Value


@dataclass(frozen=True)
class AxisMap:
    """One axis: raw_min..raw_max maps linearly onto min..max (min > max: a reversed axis),
    unless a table of at least two points is given (piecewise-linear, extrapolated at the
    ends by the end segments)."""

    raw_min: Raw = -1.0
    raw_max: Raw = 1.0
    min: Value = -180.0
    max: Value = 180.0
    table: Annotated[tuple[TablePoint, ...], MaxLen(200), doc("fitted points, raw increasing")] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "table", tuple(self.table))
        if not self.raw_max > self.raw_min:
            raise ValueError("raw_max must be greater than raw_min")
        if self.max == self.min:
            raise ValueError("min and max must differ")
        if len(self.table) == 1:
            raise ValueError("a table needs at least two points")
        raws = [p.raw for p in self.table]
        if any(b <= a for a, b in itertools.pairwise(raws)):
            raise ValueError("table raw values must strictly increase")
        d = np.diff([p.value for p in self.table])
        if len(d) and not (np.all(d > 0) or np.all(d < 0)):
            raise ValueError("table values must be strictly monotonic")

    def _points(self) -> tuple[np.ndarray, np.ndarray]:
        """(raw, value) knots of the map."""
        if self.table:
            return (
                np.array([p.raw for p in self.table], float),
                np.array([p.value for p in self.table], float),
            )
        return np.array([self.raw_min, self.raw_max]), np.array([self.min, self.max])

    def apply(self, raw: float, name: str) -> float:
        """The native reading of a reported value (GeoError naming ptz.<name> outside the
        declared range)."""
        if not math.isfinite(raw):
            raise GeoError(f"{name} must be a finite number", f"ptz.{name}")
        span = (self.raw_max - self.raw_min) * TOLERANCE
        if not self.raw_min - span <= raw <= self.raw_max + span:
            raise GeoError(
                f"{name} {raw} is outside the head's declared range "
                f"[{self.raw_min:g}, {self.raw_max:g}]",
                f"ptz.{name}",
            )
        return _interp(raw, *self._points())

    def invert(self, value: float) -> float:
        """The reported value for a native reading (what to send in an AbsoluteMove)."""
        x, y = self._points()
        if y[-1] < y[0]:
            x, y = x[::-1], y[::-1]
        return _interp(value, y, x)


def _interp(t: float, xs: np.ndarray, ys: np.ndarray) -> float:
    """Piecewise-linear through (xs, ys) with xs increasing, extrapolated by the end segments."""
    i = int(np.clip(np.searchsorted(xs, t) - 1, 0, len(xs) - 2))
    w = (t - xs[i]) / (xs[i + 1] - xs[i])
    return float(ys[i] + w * (ys[i + 1] - ys[i]))


def _pan() -> AxisMap:
    return AxisMap(-1.0, 1.0, -180.0, 180.0)


def _tilt() -> AxisMap:
    return AxisMap(-1.0, 1.0, -90.0, 0.0)


def _zoom() -> AxisMap:
    return AxisMap(0.0, 1.0, 1.0, 30.0)


@dataclass(frozen=True)
class PtzMapping:
    """How a head's reported PTZ becomes native readings (stored with a calibration version)."""

    space: Annotated[
        Literal["onvif", "degrees"], doc("onvif: normalised spaces mapped per axis; degrees: as is")
    ] = "onvif"
    pan: AxisMap = field(default_factory=_pan)
    tilt: AxisMap = field(default_factory=_tilt)
    zoom: AxisMap = field(default_factory=_zoom)

    def __post_init__(self) -> None:
        z = self.zoom
        if min(z.min, z.max, *(p.value for p in z.table)) <= 0:
            raise ValueError("zoom values must be positive (a zoom of 1 is the widest angle)")
        for name, limit in (("pan", 3600.0), ("tilt", 360.0)):
            ax = getattr(self, name)
            if max(abs(ax.min), abs(ax.max), *(abs(p.value) for p in ax.table)) > limit:
                raise ValueError(f"{name} values must be within ±{limit:g} degrees")

    def to_native(self, pan: float, tilt: float, zoom: float) -> tuple[float, float, float]:
        """Native (pan°, tilt°, zoom×) of a reported reading."""
        if self.space == "degrees":
            return pan, tilt, zoom
        return (
            self.pan.apply(pan, "pan"),
            self.tilt.apply(tilt, "tilt"),
            self.zoom.apply(zoom, "zoom"),
        )

    def to_raw(self, pan: float, tilt: float, zoom: float) -> tuple[float, float, float]:
        """The reported values of native readings (pan wrapped into the declared range)."""
        if self.space == "degrees":
            return pan, tilt, zoom
        lo, hi = sorted((self.pan.min, self.pan.max))
        if hi - lo >= 359.999:  # a full turn: choose the equivalent pan inside the range
            pan = lo + (pan - lo) % 360.0
        else:  # a head that turns less than a full turn: the equivalent pan it can reach
            inside = lo + (pan - lo) % 360.0
            if inside <= hi + 1e-9:
                pan = inside
        return self.pan.invert(pan), self.tilt.invert(tilt), self.zoom.invert(zoom)

    def out_of_reach(self, pan: float, tilt: float, zoom: float) -> str | None:
        """The first axis (pan, tilt, zoom) whose reported value for these native readings
        would be outside the head's declared range, or None when the head can go there."""
        if self.space == "degrees":
            return None
        raw = self.to_raw(pan, tilt, zoom)
        for name, value in zip(("pan", "tilt", "zoom"), raw, strict=True):
            ax = getattr(self, name)
            lo, hi = sorted((ax.raw_min, ax.raw_max))
            span = (hi - lo) * TOLERANCE
            if not lo - span <= value <= hi + span:
                return name
        return None

    @staticmethod
    def from_spaces(
        pan_range: tuple[float, float] = (-1.0, 1.0),
        tilt_range: tuple[float, float] = (-1.0, 1.0),
        zoom_range: tuple[float, float] = (0.0, 1.0),
        pan_deg: tuple[float, float] = (-180.0, 180.0),
        tilt_deg: tuple[float, float] = (-90.0, 0.0),
        zoom_x: tuple[float, float] = (1.0, 30.0),
    ) -> PtzMapping:
        """The linear mapping of a head's declared ranges onto the vendor's degree ranges."""
        return PtzMapping(
            "onvif",
            AxisMap(*pan_range, *pan_deg),
            AxisMap(*tilt_range, *tilt_deg),
            AxisMap(*zoom_range, *zoom_x),
        )


def fit_axis(
    raw: np.ndarray, native: np.ndarray, raw_range: tuple[float, float], table: bool = False
) -> AxisMap:
    """An axis fitted to (reported, native) pairs: least squares on value = a + s·raw (the
    sign of s is the axis direction, a the offset, |s| the scale), or with `table` and at
    least three distinct raw values, the points themselves as a table (sorted by raw)."""
    raw, native = np.asarray(raw, float), np.asarray(native, float)
    if len(raw) < 2 or np.ptp(raw) <= 0:
        raise GeoError("an axis fit needs two or more different reported values", "points")
    if table and len(np.unique(raw)) >= 3:
        order = np.argsort(raw)
        xs, inv = np.unique(raw[order], return_inverse=True)
        ys = np.bincount(inv, native[order]) / np.bincount(inv)
        pts = tuple(TablePoint(float(x), float(y)) for x, y in zip(xs, ys, strict=True))
        try:
            return AxisMap(*raw_range, float(ys[0]), float(ys[-1]), pts)
        except ValueError as exc:
            raise GeoError(f"the fitted table is not monotonic: {exc}", "points") from exc
    s, a = np.polyfit(raw, native, 1)
    if s == 0:
        raise GeoError("the fit found no change of angle with the reported value", "points")
    lo, hi = raw_range
    return AxisMap(lo, hi, float(a + s * lo), float(a + s * hi))
