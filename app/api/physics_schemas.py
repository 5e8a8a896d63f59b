"""The physics of a detection as the API answers it: the verdict and what was measured
(app/rules/physics.py, issue 21)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

# the physics verdict of a detection (tests/test_physics_api.py checks it is the enum's)
PlausibilityName = Literal["plausible", "too_small", "too_large", "too_fast", "airborne"]
# what GET /detections?plausibility= takes: a verdict, `implausible` for any but plausible,
# `unjudged` for those without a verdict (off the DEM or no data, or stored before it)
PlausibilityFilter = Literal[
    "plausible", "too_small", "too_large", "too_fast", "airborne", "implausible", "unjudged"
]
# a track's re-labelling hint (app/rules/physics.py `hint`)
HintName = Literal["suspected_excavator"]
HINT_DOC = (
    "a re-labelling hint for the supervisor: suspected_excavator is a truck that has stood "
    "for 10 minutes within 3 sigma of where it stopped (5 m of body movement plus the "
    "position jitter; unseen no longer than 180 s) where digging is watched (where mining "
    "equipment would be judged inside, near the boundary, with an expired licence, below "
    "the floor or above the ceiling, cross border, illegal mining or in a restricted "
    "zone), digging perhaps; it changes the "
    "alarm rule only where the mine's suspected_excavator_alarms is on"
)
PLAUSIBILITY_DOC = (
    "the physics verdict: plausible, or why not (too_small, too_large, too_fast, airborne); "
    "an implausible detection raises no alarm; null: not judged (unlocated)"
)


class PhysicsOut(BaseModel):
    """What was measured of a detection and why it is implausible (null: not measured)."""

    width_m: float | None = Field(
        description="the box's horizontal extent in metres at its range, on the upright "
        "plane through the terrain hit facing the camera"
    )
    height_m: float | None = Field(description="the box's height in metres on that plane")
    size_sigma_m: float | None = Field(description="1-sigma of width_m and height_m")
    speed_mps: float | None = Field(
        description="the track's ground speed, m/s (constant-acceleration Kalman filter)"
    )
    speed_sigma_mps: float | None = Field(description="1-sigma of speed_mps")
    accel_mps2: float | None = Field(description="the track's ground acceleration, m/s²")
    accel_sigma_mps2: float | None = Field(description="1-sigma of accel_mps2")
    speed_updates: int = Field(
        description="sightings of the track so far (the speed is judged from the 4th)"
    )
    metres_per_px: float | None = Field(
        default=None, description="metres per pixel across the box at its range"
    )
    reason: str | None = Field(
        description="why the verdict is not plausible, naming the measured value and the "
        "class's limit"
    )
    hint: str | None = Field(
        default=None,
        description="the track's re-labelling hint at this sighting, e.g. suspected_excavator "
        "(a truck standing 10 minutes inside a licence)",
    )
