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
from app.geo.georef import Located, Site
from app.geo.raycast import STATUS_NAMES
from app.rules.physics import Measured, Plausibility, Prior, hint, measured_json, verdict

SKY = "sky"


@dataclass(frozen=True)
class Judged:
    """The verdict of one detection, why, and what was measured (None: not judged)."""

    plausibility: str | None
    reason: str | None
    physics: dict[str, Any] | None


NOT_JUDGED = Judged(None, None, None)


JITTER_PX = 1.5  # a detector's box bottom from frame to frame (1-sigma)


def sighting_cov(
    east: float, north: float, metres_per_px: float, incidence_deg: float
) -> np.ndarray:
    """East/north covariance of one sighting relative to the last: the box's pixel jitter
    only, across the line of sight and (stretched by the grazing look) along it. The
    calibration's and the DEM's errors are the same from one sighting to the next at one
    PTZ, so they move the whole path, not its speed."""
    d = np.array([east, north]) / max(float(np.hypot(east, north)), 1e-9)
    across = JITTER_PX * metres_per_px
    sin_inc = (
        max(float(np.sin(np.radians(incidence_deg))), 0.05) if np.isfinite(incidence_deg) else 0.05
    )
    along = across / sin_inc
    rot = np.array([[d[0], -d[1]], [d[1], d[0]]])  # columns: along, across
    return rot @ np.diag([along**2, across**2]) @ rot.T


def _motion(
    track: Track | None, t_s: float, path: Located, i: int, cov: np.ndarray
) -> motion.Motion | None:
    """Feed the track's motion filter with this sighting; its speed and acceleration."""
    if track is None:
        return None
    state = track.motion or None
    filt = {k: state[k] for k in ("t", "x", "P", "n")} if state else None
    here = np.array([float(path.east[i]), float(path.north[i])])
    new = motion.update(filt, t_s, here[0], here[1], cov)
    new["still_at"], new["still_since"] = _stillness(state, here, cov, t_s)
    track.motion = new
    return motion.summary(new)


STILL_M = 5.0  # a machine digging in place moves its body about this much
STILL_GAP_S = 180.0  # unseen longer than this: standing is counted again from the next sighting


def _stillness(
    state: dict[str, Any] | None, here: np.ndarray, cov: np.ndarray, t_s: float
) -> tuple[list[float], float]:
    """Where and since when the track has stood (within STILL_M and 3 sigma of the jitter
    of where it stopped), whatever the gaps between sightings; a move restarts it."""
    if not state or state.get("still_at") is None or state.get("still_since") is None:
        return here.tolist(), t_s
    if t_s - float(state.get("t", t_s)) > STILL_GAP_S:  # unseen a while: another machine?
        return here.tolist(), t_s
    d = here - np.asarray(state["still_at"], float)
    spread = 2 * cov + np.eye(2) * STILL_M**2
    if float(d @ np.linalg.solve(spread, d)) <= 9.0 and t_s >= state["still_since"]:
        return list(state["still_at"]), float(state["still_since"])
    return here.tolist(), t_s


GROUND_OFF_BOX_PX = 2.0  # a ground point this far (or a quarter box) off the box's bottom


def _sky_under(site: Site, model: Any, objs: list[dict[str, Any]], uv: np.ndarray) -> set[int]:
    """Objects whose given ground point is off their box and whose box bottom is sky: a
    bird with a ground point set under it is still airborne."""
    idx = []
    for i, o in enumerate(objs):
        x1, y1, x2, y2 = o["bbox"]
        tol = max(GROUND_OFF_BOX_PX, 0.25 * (y2 - y1))
        if o.get("ground_point") is not None and (
            abs(uv[i][1] - y2) > tol or not x1 - tol <= uv[i][0] <= x2 + tol
        ):
            idx.append(i)
    if not idx:
        return set()
    bottoms = np.array(
        [[(objs[i]["bbox"][0] + objs[i]["bbox"][2]) / 2, objs[i]["bbox"][3]] for i in idx]
    )
    res = site.cast(model.pixels_to_rays(bottoms))
    return {i for i, st in zip(idx, res.status, strict=True) if STATUS_NAMES[st] == SKY}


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
    site: Site | None = None,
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
    sky = _sky_under(site, model, objs, uv) if site is not None else set()
    for i, o in enumerate(objs):
        if loc.status[i] == SKY or i in sky:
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
            cov = sighting_cov(
                float(loc.east[i]),
                float(loc.north[i]),
                float(sizes.metres_per_px[i]),
                float(loc.incidence_deg[i]),
            )
            mo = _motion(tr, t_s, path, i, cov)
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
            _hint(tr, o["class"], t, inside[i])
    return out


def _hint(tr: Track, cls: str, t: datetime, in_licence: bool) -> None:
    """Set or clear the track's re-labelling hint."""
    still = (tr.motion or {}).get("still_since")
    h = hint(cls, still, t.timestamp(), in_licence)
    if h != tr.hint:
        tr.hint, tr.hint_since = h, (t if h else None)


def raises_alarms(plausibility: str | None) -> bool:
    """An unjudged or plausible detection may raise an alarm; an implausible one never."""
    return plausibility in (None, Plausibility.PLAUSIBLE.value)
