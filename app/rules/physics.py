"""Is a detection physically a machine of its class? Per-class priors on metric size and
speed, the verdict of one detection, and the re-labelling hint of a track (pure)."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from enum import StrEnum
from typing import Any


class Plausibility(StrEnum):
    """The physics verdict of a detection; anything but PLAUSIBLE raises no alarm."""

    PLAUSIBLE = "plausible"
    TOO_SMALL = "too_small"
    TOO_LARGE = "too_large"
    TOO_FAST = "too_fast"
    AIRBORNE = "airborne"


SUSPECTED_EXCAVATOR = "suspected_excavator"
HINT_CLASSES = frozenset({"truck", "dump_truck"})  # the classes a suspected excavator hides in


@dataclass(frozen=True)
class Prior:
    """What a machine of a class measures: the box's horizontal extent (from end-on width
    to side-on length), its height, and its top ground speed."""

    across_m: tuple[float, float]
    up_m: tuple[float, float]
    max_speed_mps: float


# defaults from the equipment (20-40 t excavators, 25-90 t dump trucks on site roads ...)
PRIORS: dict[str, Prior] = {
    "excavator": Prior((2.5, 11.0), (2.5, 4.5), 3.0),  # 2.5-4 m wide, arm out: ~10 m long
    "truck": Prior((2.5, 11.0), (2.5, 5.0), 15.0),
    "dump_truck": Prior((2.5, 11.0), (2.5, 5.0), 15.0),
    "bulldozer": Prior((2.5, 8.0), (2.5, 4.0), 3.5),
    "loader": Prior((2.5, 10.0), (2.5, 4.5), 10.0),
    "drill": Prior((2.0, 12.0), (3.0, 15.0), 2.0),  # drill rigs: the mast stands up
    "person": Prior((0.3, 1.2), (1.0, 2.1), 4.0),
    "car": Prior((1.5, 5.5), (1.2, 2.2), 45.0),
    # a blob a classifier could not name (pitwatch detect's motion backend): some ground
    # object, not rain on the lens nor a speck
    "unknown": Prior((0.5, 40.0), (0.3, 30.0), 70.0),
}
CLASS_NAME = re.compile(r"[a-z][a-z0-9_-]{0,39}")  # as POST /detections takes a class
ANY_MAX_SPEED_MPS = 70.0  # no ground vehicle of a site: a class without a prior
SLACK = 0.25  # a loose box, a machine half behind a bench: measured sizes 25 % off pass
SIGMAS = 2.0  # a verdict needs the value this many sigmas past the limit
MIN_SPEED_UPDATES = 4  # sightings before the speed is trusted
SUSPECT_AFTER_S = 600.0  # standing this long inside a licence: a suspected excavator
# the words a plausibility filter takes beside the verdicts: any verdict but plausible, and
# no verdict at all (off the DEM or on no data, or stored before the physics)
IMPLAUSIBLE = "implausible"
UNJUDGED = "unjudged"


def priors_from(text: str | None) -> dict[str, Prior]:
    """The defaults with a JSON override {"class": {"across_m": [a, b], "up_m": [a, b],
    "max_speed_mps": v}, ...} (an override replaces the fields it names)."""
    out = dict(PRIORS)
    if not text:
        return out
    raw = json.loads(text)
    if not isinstance(raw, dict):
        raise ValueError("physics priors must be a JSON object of classes")
    for cls, p in raw.items():
        if not CLASS_NAME.fullmatch(cls):
            raise ValueError(
                f"physics prior class {cls!r} is not a detection class ({CLASS_NAME.pattern})"
            )
        if not isinstance(p, dict):
            raise ValueError(f"physics prior of {cls!r} must be an object")
        for name, v in p.items():
            vals = v if isinstance(v, list) else [v]
            if name != "max_speed_mps" and not isinstance(v, list):
                raise ValueError(f"physics prior {cls}.{name} must be a list [min, max]")
            if any(isinstance(x, bool) or not isinstance(x, int | float) for x in vals) or not all(
                math.isfinite(x) for x in vals
            ):
                raise ValueError(f"physics prior {cls}.{name} must be finite numbers")
        unknown = set(p) - {"across_m", "up_m", "max_speed_mps"}
        if unknown:
            raise ValueError(f"physics prior of {cls!r} has unknown fields {sorted(unknown)}")
        base = out.get(cls, Prior((0.0, 1e9), (0.0, 1e9), ANY_MAX_SPEED_MPS))
        across = tuple(float(v) for v in p.get("across_m", base.across_m))
        up = tuple(float(v) for v in p.get("up_m", base.up_m))
        speed = float(p.get("max_speed_mps", base.max_speed_mps))
        for name, pair in (("across_m", across), ("up_m", up)):
            if len(pair) != 2 or not 0 <= pair[0] <= pair[1]:
                raise ValueError(f"physics prior {cls}.{name} must be [min, max], 0 <= min <= max")
        if speed <= 0:
            raise ValueError(f"physics prior {cls}.max_speed_mps must be positive")
        out[cls] = Prior((across[0], across[1]), (up[0], up[1]), speed)
    return out


@dataclass(frozen=True)
class Measured:
    """What was measured of one detection (None: not measured)."""

    width_m: float | None = None
    height_m: float | None = None
    size_sigma_m: float | None = None
    speed_mps: float | None = None
    speed_sigma_mps: float | None = None
    speed_updates: int = 0
    airborne: bool = False


def _beyond(value: float | None, sigma: float | None, lo: float, hi: float) -> int:
    """-1 below lo, +1 above hi (beyond the slack and SIGMAS sigmas), else 0."""
    if value is None:
        return 0
    s = SIGMAS * (sigma or 0.0)
    # far away a pixel is metres: the sigma may not excuse a speck of under half the limit
    if value + min(s, lo * (1 - SLACK) / 2) < lo * (1 - SLACK):
        return -1
    if value - s > hi * (1 + SLACK):
        return 1
    return 0


def _a(cls: str) -> str:
    """'an excavator', 'a truck'."""
    return f"an {cls}" if cls[:1].lower() in "aeiou" else f"a {cls}"


def verdict(cls: str, m: Measured, priors: dict[str, Prior]) -> tuple[Plausibility, str | None]:
    """The verdict and, when implausible, why (naming the measured value and the limit)."""
    if m.airborne:
        return Plausibility.AIRBORNE, "the box bottom is above the terrain (sky behind it)"
    p = priors.get(cls)
    top = p.max_speed_mps if p else ANY_MAX_SPEED_MPS
    trusted = m.speed_mps is not None and m.speed_updates >= MIN_SPEED_UPDATES
    if trusted and _beyond(m.speed_mps, m.speed_sigma_mps, 0.0, top) > 0:
        return Plausibility.TOO_FAST, (
            f"{m.speed_mps:.1f} ± {m.speed_sigma_mps or 0:.1f} m/s, {_a(cls)} does at most "
            f"{top:g} m/s"
        )
    if p is None:
        return Plausibility.PLAUSIBLE, None
    checks = (
        ("wide", m.width_m, p.across_m),
        ("high", m.height_m, p.up_m),
    )
    for word, value, (lo, hi) in checks:
        side = _beyond(value, m.size_sigma_m, lo, hi)
        if side:
            kind = Plausibility.TOO_LARGE if side > 0 else Plausibility.TOO_SMALL
            return kind, (
                f"{value:.1f} ± {m.size_sigma_m or 0:.1f} m {word}, {_a(cls)} is {lo:g}-{hi:g} m"
            )
    return Plausibility.PLAUSIBLE, None


def measured_json(m: Measured, accel: tuple[float, float] | None) -> dict[str, Any]:
    """The measured values as stored and answered (rounded; None where not measured)."""

    def r(x: float | None, nd: int = 2) -> float | None:
        return None if x is None else round(float(x), nd)

    return {
        "width_m": r(m.width_m),
        "height_m": r(m.height_m),
        "size_sigma_m": r(m.size_sigma_m),
        "speed_mps": r(m.speed_mps),
        "speed_sigma_mps": r(m.speed_sigma_mps),
        "accel_mps2": r(accel[0]) if accel else None,
        "accel_sigma_mps2": r(accel[1]) if accel else None,
        "speed_updates": m.speed_updates,
    }


def hint(cls: str, still_since_s: float | None, now_s: float, in_licence: bool) -> str | None:
    """`suspected_excavator` for a truck standing SUSPECT_AFTER_S inside a licence."""
    if cls not in HINT_CLASSES or not in_licence or still_since_s is None:
        return None
    return SUSPECTED_EXCAVATOR if now_s - still_since_s >= SUSPECT_AFTER_S else None
