"""The drift and obscured rules of the camera checks: K distinct frames over the threshold
make drift, K at most 0.8 of it end it, a frame checked twice counts once."""

from __future__ import annotations

from app.db.pose_models import CameraCheck
from app.services.camera_health import Policy, drift_of, obscured_of

P = Policy(threshold_deg=0.1, checks=3)


def _checks(errors: list[float | None], frames: list[str] | None = None) -> list[CameraCheck]:
    """Checks newest first with these pan errors (None: not measured)."""
    frames = frames or [f"f{i}" for i in range(len(errors))]
    return [
        CameraCheck(
            frame_id=f,
            calibration_version=1,
            verdict="ok",
            pose_ok=e is not None,
            pan_error_deg=e,
            tilt_error_deg=0.0 if e is not None else None,
            roll_error_deg=0.0 if e is not None else None,
        )
        for e, f in zip(errors, frames, strict=True)
    ]


def test_drift_needs_k_distinct_frames_over_the_threshold() -> None:
    assert drift_of(_checks([0.3, 0.3, 0.3]), P) == (True, 0.3)
    assert drift_of(_checks([0.3, 0.3]), P)[0] is None  # too few to say
    assert drift_of(_checks([0.3, 0.3, 0.05, 0.3]), P)[0] is None
    # one frame checked three times (the "check now" button pressed thrice) is one check
    assert drift_of(_checks([0.3, 0.3, 0.3], ["a", "a", "a"]), P)[0] is None
    assert drift_of(_checks([0.3, None, 0.3, 0.3]), P)[0] is True  # unmeasured ones skipped
    # another calibration version's checks do not count
    old = _checks([0.3, 0.3, 0.3])
    assert drift_of(old, P, version=2) == (None, None)


def test_drift_ends_only_after_k_checks_well_under_the_threshold() -> None:
    assert drift_of(_checks([0.09, 0.3, 0.3]), P)[0] is None  # hovering: no flapping
    assert drift_of(_checks([0.09, 0.09, 0.09]), P)[0] is None  # under, but not by enough
    assert drift_of(_checks([0.05, 0.07, 0.02]), P) == (False, 0.05)


def test_obscured_needs_two_distinct_frames() -> None:
    bad = _checks([None, None])
    for c in bad:
        c.verdict = "low_contrast"
    assert obscured_of(bad) == "low_contrast"
    assert obscured_of(bad[:1]) is None
    same = _checks([None, None], ["x", "x"])
    for c in same:
        c.verdict = "dark"
    assert obscured_of(same) is None
