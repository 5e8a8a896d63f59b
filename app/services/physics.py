"""The physics of a batch: each detection's metric size, its track's speed, the verdict,
and the suspected-excavator hint (DESIGN.md §6; the priors in app/rules/physics.py)."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np

from app.db.detection_models import Track
from app.geo import motion
from app.geo.box_size import box_sizes
from app.geo.georef import Located
from app.rules.physics import Measured, Plausibility, Prior, hint, measured_json, verdict

SKY = "sky"


@dataclass(frozen=True)
class Judged:
    """The verdict of one detection, why, and what was measured (None: not judged)."""

    plausibility: str | None
    reason: str | None
    physics: dict[str, Any] | None


NOT_JUDGED = Judged(None, None, None)


def _motion(track: Track | None, t_s: float, loc: Located, i: int) -> motion.Motion | None:
    """Feed the track's motion filter with this sighting; its speed and acceleration."""
    if track is None:
        return None
    state = track.motion or None
    filt = {k: state[k] for k in ("t", "x", "P", "n")} if state else None
    new = motion.update(filt, t_s, float(loc.east[i]), float(loc.north[i]), loc.cov[i])
    m = motion.summary(new)
    still = state.get("still_since") if state and new["n"] > 1 else None
    if m.updates >= 2 and m.speed_mps <= 0.3:
        new["still_since"] = still if still is not None else t_s
    else:
        new["still_since"] = None
    track.motion = new
    return m


def judge(
    model: Any,
    objs: list[dict[str, Any]],
    uv: np.ndarray,
    loc: Located | None,
    floc: Located | None,
    tracks: list[Track | None],
    inside: list[bool],
    t: datetime,
    priors: dict[str, Prior],
    sigma_px: float,
) -> list[Judged]:
    """Judge each object of a batch; updates the tracks' motion filters and hints.
    `loc` is this camera's terrain hits (the range the box is measured at), `floc` the
    positions the rule judges (fused where several cameras saw it): the speed's path."""
    out = [NOT_JUDGED] * len(objs)
    if loc is None or model is None:
        return out
    ok = np.array([s == "located" for s in loc.status])
    sizes = box_sizes(
        model,
        np.array([o["bbox"] for o in objs], float),
        uv,
        np.where(ok, loc.range_m, np.nan),
        sigma_px,
    )
    t_s = t.timestamp()
    path = floc if floc is not None else loc
    seen: set[int] = set()
    for i, o in enumerate(objs):
        if loc.status[i] == SKY:
            m = Measured(airborne=True)
            kind, why = verdict(o["class"], m, priors)
            out[i] = Judged(kind.value, why, measured_json(m, None))
            continue
        if not ok[i]:
            continue
        tr = tracks[i]
        mo = None
        if tr is not None and tr.id not in seen:  # one sighting per track and batch
            seen.add(tr.id)
            mo = _motion(tr, t_s, path, i)
        m = Measured(
            width_m=float(sizes.width_m[i]),
            height_m=float(sizes.height_m[i]),
            size_sigma_m=float(sizes.width_sigma_m[i]),
            speed_mps=mo.speed_mps if mo else None,
            speed_sigma_mps=mo.speed_sigma_mps if mo else None,
            speed_updates=mo.updates if mo else 0,
        )
        kind, why = verdict(o["class"], m, priors)
        phys = measured_json(m, (mo.accel_mps2, mo.accel_sigma_mps2) if mo else None)
        phys["metres_per_px"] = round(float(sizes.metres_per_px[i]), 4)
        out[i] = Judged(kind.value, why, phys)
        if tr is not None and mo is not None:
            _hint(tr, o["class"], mo, t, inside[i])
    return out


def _hint(tr: Track, cls: str, mo: motion.Motion, t: datetime, in_licence: bool) -> None:
    """Set or clear the track's re-labelling hint."""
    still = (tr.motion or {}).get("still_since")
    h = hint(cls, mo.speed_mps, still, t.timestamp(), in_licence)
    if h != tr.hint:
        tr.hint, tr.hint_since = h, (t if h else None)


def raises_alarms(plausibility: str | None) -> bool:
    """An unjudged or plausible detection may raise an alarm; an implausible one never."""
    return plausibility in (None, Plausibility.PLAUSIBLE.value)
