"""A site track's ground speed and acceleration and its re-labelling hint, from its member
camera tracks' motion filters (app/geo/motion.py) and hints (app/rules/physics.py)."""

from __future__ import annotations

from typing import Any

from app.db.detection_models import Track
from app.geo import motion

EMPTY: dict[str, Any] = {
    "speed_mps": None,
    "speed_sigma_mps": None,
    "accel_mps2": None,
    "accel_sigma_mps2": None,
    "speed_updates": 0,
    "hint": None,
    "hint_since": None,
}


def _r(x: float) -> float:
    """Rounded as the detections' physics are."""
    return round(float(x), 2)


def motion_facts(members: list[Track]) -> dict[str, Any]:
    """Speed and acceleration (with 1-sigma) of the member whose filter has the newest
    sighting; the hint of the member that got one last (none when no member has one)."""
    out = dict(EMPTY)
    filt = [m for m in members if isinstance(m.motion, dict) and "x" in m.motion]
    if filt:
        newest = max(filt, key=lambda m: (float(m.motion["t"]), m.id))  # type: ignore[index]
        mo = motion.summary(newest.motion)  # type: ignore[arg-type]
        out |= {
            "speed_mps": _r(mo.speed_mps),
            "speed_sigma_mps": _r(mo.speed_sigma_mps),
            "accel_mps2": _r(mo.accel_mps2),
            "accel_sigma_mps2": _r(mo.accel_sigma_mps2),
            "speed_updates": mo.updates,
        }
    hinted = [m for m in members if m.hint is not None and m.hint_since is not None]
    if hinted:
        last = max(hinted, key=lambda m: (m.hint_since, m.id))
        out |= {"hint": last.hint, "hint_since": last.hint_since}
    return out
