"""An hour of `pitwatch demo` watched for drift: false "drifted" events with no drift, and
how soon a real drift is caught.

Both towers of the demo run their scripted presets (Tower B cycles three, with slews in
between) with the machines moving. Every `--every` seconds of script time each camera's
still frame (JPEG quality 82, as the simulator posts it) is registered against the first
frame of its preset (the reference view, app/geo/registration.py), turned into a pose error
(app/geo/pose_error.py) and judged by the server's drift rule (app/services/camera_health
drift_of: the error above 0.1° for 3 checks in a row). Run once with no drift, and once with
a drift that grows in steps to (0.3°, -0.2°, 0.1°) over the hour.

Printed: checks made, estimates refused, the largest error measured with no drift, false
"drifted" events (goal 0), the first drifted event's time and error with drift, and the
median time per registration.

Run: python3 benchmarks/drift_watch.py [--minutes 60] [--every 30]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np

from app.db.pose_models import CameraCheck
from app.demo.render import background, draw, view, world_for
from app.demo.scenario import CAMERAS, machines
from app.demo.simulator import SimCamera
from app.geo.camera import Mount
from app.geo.pose_error import pose_error
from app.geo.registration import estimate_rotation
from app.services.camera_health import Policy, drift_of

FINAL = np.array([0.3, -0.2, 0.1])


def _jpeg(img: np.ndarray) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 82])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def run(minutes: float, every_s: float, drift: bool, world, recall: float) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """One watched hour; its figures (`recall`: sigma of a head's preset recall, degrees)."""
    policy = Policy()
    rng = np.random.default_rng(1)
    visit: dict[int, tuple[int, int]] = {}  # camera -> (preset, visit number)
    offset: dict[int, np.ndarray] = {}
    fleet = machines()
    cams = [SimCamera(s, i + 1) for i, s in enumerate(CAMERAS)]
    refs: dict[tuple[int, int], tuple[np.ndarray, object]] = {}
    checks: dict[int, list[CameraCheck]] = {c.camera_id: [] for c in cams}
    drifted = {c.camera_id: False for c in cams}
    out = {"checks": 0, "refused": 0, "max_err": 0.0, "events": 0, "first_s": float("nan")}
    times: list[float] = []
    steps = int(minutes * 60 / every_s)
    for k in range(1, steps + 1):
        t = k * every_s
        err = FINAL * min(1.0, round(t / (minutes * 60) * 6) / 6) if drift else np.zeros(3)
        for cam in cams:
            if cam.moving(t) is not None:
                continue
            i, _ = cam.preset_index(t)
            n = int(t // sum(p.dwell_s for p in cam.spec.presets))
            if visit.get(cam.camera_id) != (i, n):  # the head came back to the preset
                visit[cam.camera_id] = (i, n)
                first = (cam.camera_id, i) not in refs
                noise = rng.normal(0, recall, 2) if recall and not first else np.zeros(2)
                offset[cam.camera_id] = np.array([noise[0], noise[1], 0.0])
            true = err + offset[cam.camera_id]
            v = view(world, cam.spec, cam.spec.presets[i], pose_error=tuple(true))
            img = background(world, v)
            draw(world, v, img, [(m, *m.at(t)) for m in fleet])
            img = _jpeg(img)
            key = (cam.camera_id, i)
            if key not in refs:
                refs[key] = (img, v)  # the first still frame of a preset: the reference
                continue
            ref_img, ref_v = refs[key]
            t0 = time.perf_counter()
            est = estimate_rotation(ref_img, img, ref_v.model.k, v.model.k)  # type: ignore[attr-defined]
            times.append(time.perf_counter() - t0)
            out["checks"] += 1
            p = cam.spec.presets[i]
            row = CameraCheck(
                frame_id=f"{cam.camera_id}-{k}", calibration_version=1, pose_ok=est.ok, verdict="ok"
            )
            if est.ok:
                e = pose_error(Mount(), (p.pan, p.tilt), (p.pan, p.tilt), est.r)
                row.pan_error_deg, row.tilt_error_deg, row.roll_error_deg = (
                    e.pan_deg,
                    e.tilt_deg,
                    e.roll_deg,
                )
                if not drift:
                    out["max_err"] = max(
                        out["max_err"], abs(e.pan_deg), abs(e.tilt_deg), abs(e.roll_deg)
                    )
            else:
                out["refused"] += 1
            checks[cam.camera_id].insert(0, row)
            now, _ = drift_of(checks[cam.camera_id], policy)
            if now and not drifted[cam.camera_id]:
                out["events"] += 1
                if not np.isfinite(out["first_s"]):
                    out["first_s"] = t
                    out["first_err"] = float(np.abs(err).max())
            if now is not None:
                drifted[cam.camera_id] = bool(now)
    out["ms"] = statistics.median(times) * 1000 if times else float("nan")
    return out


def main() -> None:
    """Print the figures of both runs."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--every", type=float, default=30.0, help="seconds between checks")
    ap.add_argument(
        "--recall-sigma",
        type=float,
        default=0.02,
        help="a head's preset recall error, degrees (1 sigma, pan and tilt, each visit)",
    )
    a = ap.parse_args()
    world = world_for()
    calm = run(a.minutes, a.every, False, world, a.recall_sigma)
    print(
        f"no drift (preset recall sigma {a.recall_sigma:g}°), {a.minutes:g} min, "
        f"a check every {a.every:g} s per camera: "
        f"{calm['checks']} checks, {calm['refused']} refused, largest error "
        f"{calm['max_err']:.4f}°, false drifted events: {calm['events']}, "
        f"registration median {calm['ms']:.0f} ms"
    )
    moving = run(a.minutes, a.every, True, world, a.recall_sigma)
    print(
        f"drift growing to (0.3, -0.2, 0.1)° in steps: {moving['events']} drifted events, "
        f"the first at {moving['first_s']:.0f} s with the error at "
        f"{moving.get('first_err', float('nan')):.3f}°"
    )


if __name__ == "__main__":
    main()
