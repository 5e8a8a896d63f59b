"""A simulated PTZ head in ONVIF's generic spaces (pan and tilt -1..1, zoom 0..1).

Moves take time: an AbsoluteMove slews each axis towards its target at a finite speed, a
ContinuousMove runs at a velocity until Stop or its timeout, and every reading is computed
from the clock, so a reading taken during a move lies between start and target and says
`moving`. With `reversed_tilt` the head counts tilt the other way round from the physical
head (some vendors do): what it reports and what it accepts are both negated, while
`physical()` gives the true position (for tests and the demo's renderer).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

# units per second per axis: 90° of pan (0.5 units when 1 unit = 180°) in 3 s
DEFAULT_SPEED = (1 / 6, 1 / 6, 0.25)


@dataclass(frozen=True)
class Ranges:
    """The declared ranges of the head's absolute spaces (as reported)."""

    pan: tuple[float, float] = (-1.0, 1.0)
    tilt: tuple[float, float] = (-1.0, 1.0)
    zoom: tuple[float, float] = (0.0, 1.0)


GENERIC = Ranges()


class HeadStatus(NamedTuple):
    """A reading: normalised pan, tilt, zoom and whether any axis is moving."""

    pan: float
    tilt: float
    zoom: float
    moving: bool


class _Axis:
    """One axis: a position at t0 and what it is doing since (slewing, or a velocity)."""

    def __init__(self, p: float, lo: float, hi: float, max_speed: float, t0: float) -> None:
        if not max_speed > 0:
            raise ValueError("an axis speed must be positive")
        self.lo, self.hi, self.max_speed = lo, hi, max_speed
        self.p0, self.t0 = min(max(p, lo), hi), t0
        self.target: float | None = None
        self.rate = 0.0
        self.vel = 0.0
        self.until: float | None = None

    def at(self, now: float) -> tuple[float, bool]:
        """Position and moving flag at `now`."""
        dt = max(0.0, now - self.t0)
        if self.target is not None:
            d = self.target - self.p0
            step = self.rate * dt
            if abs(d) <= step:
                return self.target, False
            return self.p0 + math.copysign(step, d), True
        if self.vel:
            end = now if self.until is None else min(now, self.until)
            p = self.p0 + self.vel * max(0.0, end - self.t0)
            clamped = min(max(p, self.lo), self.hi)
            running = self.until is None or now < self.until
            return clamped, running and clamped == p  # at a limit the head stops
        return self.p0, False

    def rebase(self, now: float) -> None:
        """Freeze the axis where it is at `now`."""
        self.p0, _ = self.at(now)
        self.t0 = now
        self.target, self.rate, self.vel, self.until = None, 0.0, 0.0, None

    def slew(self, target: float, fraction: float, now: float) -> None:
        """Move to `target` at `fraction` (0..1] of full speed."""
        self.rebase(now)
        self.target = target
        self.rate = self.max_speed * fraction

    def run(self, velocity: float, until: float | None, now: float) -> None:
        """Move at `velocity` (-1..1 of full speed) until `until` (None: until stopped)."""
        self.rebase(now)
        self.vel = velocity * self.max_speed
        self.until = until


def _check(name: str, v: float, lo: float, hi: float) -> float:
    if not (math.isfinite(v) and lo - 1e-9 <= v <= hi + 1e-9):
        raise ValueError(f"{name} {v} is outside [{lo:g}, {hi:g}]")
    return min(max(v, lo), hi)


class SimulatedHead:
    """A thread-safe simulated PTZ head: `SimulatedHead(pan, tilt, zoom)` starts at rest at
    that physical position; `speed` is full speed in units/s per axis (pan, tilt, zoom);
    `ranges` are the declared (reported) ranges; `clock` is a monotonic clock in seconds."""

    def __init__(
        self,
        pan: float = 0.0,
        tilt: float = 0.0,
        zoom: float = 0.0,
        *,
        speed: tuple[float, float, float] = DEFAULT_SPEED,
        ranges: Ranges = GENERIC,
        reversed_tilt: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.ranges = ranges
        self.reversed_tilt = reversed_tilt
        self.clock = clock
        self._lock = threading.Lock()
        t_lo, t_hi = ranges.tilt
        phys_tilt = (-t_hi, -t_lo) if reversed_tilt else (t_lo, t_hi)
        now = clock()
        self._axes = (
            _Axis(pan, *ranges.pan, speed[0], now),
            _Axis(tilt, *phys_tilt, speed[1], now),
            _Axis(zoom, *ranges.zoom, speed[2], now),
        )

    def _now(self, now: float | None) -> float:
        return self.clock() if now is None else now

    def _sign(self) -> float:
        return -1.0 if self.reversed_tilt else 1.0

    def physical(self, now: float | None = None) -> HeadStatus:
        """The true normalised position of the head (tilt never reversed)."""
        with self._lock:
            t = self._now(now)
            (p, mp), (q, mq), (z, mz) = (a.at(t) for a in self._axes)
        return HeadStatus(p, q, z, mp or mq or mz)

    def status(self, now: float | None = None) -> HeadStatus:
        """What the camera reports: (pan, tilt, zoom, moving)."""
        s = self.physical(now)
        return HeadStatus(s.pan, self._sign() * s.tilt, s.zoom, s.moving)

    def absolute_move(
        self,
        pan: float | None,
        tilt: float | None,
        zoom: float | None = None,
        speed: tuple[float | None, float | None, float | None] = (None, None, None),
        now: float | None = None,
    ) -> None:
        """Slew to reported (pan, tilt, zoom); None leaves an axis alone; `speed` is a
        fraction (0..1] of full speed per axis (None: full speed). ValueError if out of range."""
        r = self.ranges
        goals = [
            None if pan is None else _check("pan", pan, *r.pan),
            None if tilt is None else self._sign() * _check("tilt", tilt, *r.tilt),
            None if zoom is None else _check("zoom", zoom, *r.zoom),
        ]
        fracs = [1.0 if s is None else s for s in speed]
        for f in fracs:
            if not (math.isfinite(f) and 0 < f <= 1):
                raise ValueError(f"speed {f} is outside (0, 1]")
        with self._lock:
            t = self._now(now)
            for axis, goal, f in zip(self._axes, goals, fracs, strict=True):
                if goal is not None:
                    axis.slew(goal, f, t)

    def continuous_move(
        self,
        vpan: float | None,
        vtilt: float | None,
        vzoom: float | None = None,
        timeout_s: float | None = None,
        now: float | None = None,
    ) -> None:
        """Move at velocities in -1..1 of full speed (reported sense) for `timeout_s` seconds
        (None: until Stop); an axis given None goes on with what it was doing."""
        vs = [
            None if v is None else _check(n, v, -1.0, 1.0)
            for n, v in (("vpan", vpan), ("vtilt", vtilt), ("vzoom", vzoom))
        ]
        if vs[1] is not None:
            vs[1] *= self._sign()
        if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s >= 0):
            raise ValueError(f"timeout {timeout_s} must be a non-negative number")
        with self._lock:
            t = self._now(now)
            until = None if timeout_s is None else t + timeout_s
            for axis, v in zip(self._axes, vs, strict=True):
                if v is not None:
                    axis.run(v, until, t)

    def stop(self, pan_tilt: bool = True, zoom: bool = True, now: float | None = None) -> None:
        """Stop pan and tilt and/or zoom where they are."""
        with self._lock:
            t = self._now(now)
            for axis, chosen in zip(self._axes, (pan_tilt, pan_tilt, zoom), strict=True):
                if chosen:
                    axis.rebase(t)
