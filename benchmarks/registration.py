"""Pose-error recovery from the picture: app/geo/registration.py against a plain baseline.

Run: python3 benchmarks/registration.py [--trials 50] [--runs 1] [--seed 0]

Two sets of `--trials` registrations each, per run (run i draws with seed + i):
(a) demo frames: a Tower preset of `pitwatch demo` (cycling over the four presets) drawn
    by the demo renderer with a random true mount error, each axis ±0.05-0.5° (pan, tilt,
    roll), against the reference drawn with no error; the error is pose_error() of the
    estimated rotation, compared with the injected one;
(b) the real photo 07861v.jpg (K from pose.kml's field of view) warped by a random
    rotation of 0.1-3° about a random axis (cv2.warpPerspective with K·R·K⁻¹), JPEG
    recompressed at quality 80 plus Gaussian noise σ 3; the error is the small-angle axis
    part of R_est·R_trueᵀ on the camera's x, y, z axes.
Printed per set: median and max |error| per axis (degrees) over the estimates given,
refusals (ok=False), the median time per registration; and the same for the baseline on
the same frames: the same CLAHE+ORB features and ratio-test matches, cv2.findHomography
(RANSAC, 3 px) and the nearest rotation to K⁻¹·H·K by SVD, no refinement - so the ratio
(baseline median error / PitWatch median error) is what the rotation-only RANSAC, least
squares and sub-pixel tracking add; "no track" is PitWatch with track=False (its LS on the
ORB keypoints alone). Times are wall-clock on whatever else the machine runs. With
--runs > 1 the summary gives median (min-max) over the runs.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.demo.render import background, view, world_for
from app.demo.scenario import CAMERAS
from app.geo.camera import Mount
from app.geo.pose_error import pose_error
from app.geo.registration import N_FEATURES, estimate_rotation

PHOTO = Path(__file__).resolve().parents[2] / "shared" / "data" / "photo-aletsch" / "07861v.jpg"
HALF_HFOV_DEG = 31.5386631717
KEYS = ("err", "ms", "notrack", "notrack_ms", "base", "base_ms", "refused")


def baseline(ref: np.ndarray, new: np.ndarray, k_ref: np.ndarray, k_new: np.ndarray):  # type: ignore[no-untyped-def]
    """CLAHE + ORB + ratio test, cv2.findHomography (RANSAC) and the nearest rotation."""
    clahe = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8))
    orb = cv2.ORB_create(N_FEATURES, fastThreshold=8)
    grey = [clahe.apply(cv2.cvtColor(i, cv2.COLOR_BGR2GRAY)) for i in (ref, new)]
    (k1, d1), (k2, d2) = (orb.detectAndCompute(g, None) for g in grey)
    if d1 is None or d2 is None:
        return None
    good = [
        p[0]
        for p in cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(d1, d2, k=2)
        if len(p) == 2 and p[0].distance < 0.8 * p[1].distance
    ]
    if len(good) < 40:
        return None
    a = np.float32([k1[m.queryIdx].pt for m in good])
    b = np.float32([k2[m.trainIdx].pt for m in good])
    h, mask = cv2.findHomography(a, b, cv2.RANSAC, 3.0)
    if h is None or mask.sum() < 40:
        return None
    m = np.linalg.inv(k_new) @ h @ k_ref
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    return r * np.sign(np.linalg.det(r))


def skew_deg(e: np.ndarray) -> np.ndarray:
    """Small-angle axis components (degrees) of a near-identity rotation."""
    return np.degrees([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]]) / 2


def timed(fn, *a):  # type: ignore[no-untyped-def]
    """(result, milliseconds)."""
    t0 = time.perf_counter()
    out = fn(*a)
    return out, (time.perf_counter() - t0) * 1000


NAN3 = np.full(3, np.nan)


def register_all(
    out: dict[str, list], ref: np.ndarray, new: np.ndarray, k: np.ndarray, error_of
) -> str:  # type: ignore[no-untyped-def]
    """Run the three estimators on one pair; append each one's error (NaN row when it gave
    none) and time; PitWatch's refusal reason ("" when ok)."""
    est, ms = timed(estimate_rotation, ref, new, k, k)
    out["ms"].append(ms)
    out["err"].append(error_of(est.r) if est.ok else NAN3)
    nt, ms = timed(lambda *a: estimate_rotation(*a, track=False), ref, new, k, k)
    out["notrack_ms"].append(ms)
    out["notrack"].append(error_of(nt.r) if nt.ok else NAN3)
    r, ms = timed(baseline, ref, new, k, k)
    out["base_ms"].append(ms)
    out["base"].append(error_of(r) if r is not None else NAN3)
    return est.reason


def demo_set(trials: int, rng: np.random.Generator) -> dict[str, list]:
    """(a): errors (pan, tilt, roll) of the three estimators, times, refusals."""
    world = world_for()
    presets = [(s, p) for s in CAMERAS for p in s.presets]
    refs = {i: background(world, view(world, s, p)) for i, (s, p) in enumerate(presets)}
    out: dict[str, list] = {k: [] for k in KEYS}
    for t in range(trials):
        i = t % len(presets)
        spec, p = presets[i]
        err = rng.uniform(0.05, 0.5, 3) * rng.choice([-1, 1], 3)
        v = view(world, spec, p, pose_error=tuple(err))

        def error_of(r: np.ndarray, p=p, err=err) -> np.ndarray:  # type: ignore[no-untyped-def]
            pe = pose_error(Mount(), (p.pan, p.tilt), (p.pan, p.tilt), r)
            return np.array([pe.pan_deg, pe.tilt_deg, pe.roll_deg]) - err

        reason = register_all(out, refs[i], background(world, v), v.model.k, error_of)
        if reason:
            which = f"{spec.name.split(' (')[0]} preset {spec.presets.index(p) + 1}"
            out["refused"].append(f"{which}: {reason}")
    return out


def photo_set(trials: int, rng: np.random.Generator) -> dict[str, list]:
    """(b): axis errors (camera x, y, z) of the three estimators, times, refusals."""
    img = cv2.imread(str(PHOTO))
    h, w = img.shape[:2]
    f = (w / 2) / math.tan(math.radians(HALF_HFOV_DEG))
    k = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    out: dict[str, list] = {k: [] for k in KEYS}
    for _ in range(trials):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        r_true, _ = cv2.Rodrigues(axis * math.radians(rng.uniform(0.1, 3.0)))
        new = cv2.warpPerspective(img, k @ r_true @ np.linalg.inv(k), (w, h))
        new = cv2.imdecode(cv2.imencode(".jpg", new, [cv2.IMWRITE_JPEG_QUALITY, 80])[1], 1)
        new = np.clip(new + rng.normal(0, 3.0, new.shape), 0, 255).astype(np.uint8)
        reason = register_all(out, img, new, k, lambda r, t=r_true: skew_deg(r @ t.T))
        if reason:
            out["refused"].append(reason)
    return out


def summary(name: str, axes: tuple[str, ...], res: dict[str, list]) -> dict[str, float]:
    """Print one set's figures; the headline numbers."""
    e, nt, b = (np.abs(np.array(res[key])) for key in ("err", "notrack", "base"))
    given = [int(np.isfinite(x[:, 0]).sum()) for x in (e, nt, b)]
    print(f"{name}: {len(e)} trials, {given[0]} estimates, {len(res['refused'])} refused")
    for r in sorted(set(res["refused"])):
        print(f"   refused x{res['refused'].count(r)}: {r}")
    print(f"   estimates given: PitWatch {given[0]}, no track {given[1]}, baseline {given[2]}")
    for label, x, ms in (
        ("PitWatch", e, res["ms"]),
        ("no track", nt, res["notrack_ms"]),
        ("baseline", b, res["base_ms"]),
    ):
        cells = "  ".join(
            f"{a} {np.nanmedian(x[:, j]):.4f} / {np.nanmax(x[:, j]):.4f}"
            for j, a in enumerate(axes)
        )
        print(f"  {label:8s} |error| median / max (deg): {cells}   {np.median(ms):5.0f} ms")
    both = np.isfinite(e[:, 0]) & np.isfinite(b[:, 0])  # the same trials for the ratio
    worst_e, worst_b = np.median(e[both].max(axis=1)), np.median(b[both].max(axis=1))
    print(
        f"  worst axis per trial, median over the {int(both.sum())} trials both estimated: "
        f"PitWatch {worst_e:.4f}°, baseline {worst_b:.4f}° -> baseline / PitWatch = "
        f"{worst_b / worst_e:.0f}x"
    )
    return {
        "median": float(np.nanmedian(e.max(axis=1))),
        "max": float(np.nanmax(e)),
        "ratio": float(worst_b / worst_e),
        "ms": float(np.median(res["ms"])),
        "refused": float(len(res["refused"])),
    }


def main() -> None:
    """Run the sets and print the figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(f"OpenCV {cv2.__version__}; default method ORB")
    runs: dict[str, list[dict[str, float]]] = {"demo": [], "photo": []}
    for i in range(args.runs):
        print(f"--- run {i + 1} (seed {args.seed + i})")
        rng = np.random.default_rng(args.seed + i)
        runs["demo"].append(
            summary(
                "(a) demo frames, pose error ±0.05-0.5°",
                ("pan", "tilt", "roll"),
                demo_set(args.trials, rng),
            )
        )
        runs["photo"].append(
            summary(
                "(b) real photo, rotation 0.1-3°, JPEG 80 + noise 3",
                ("x", "y", "z"),
                photo_set(args.trials, rng),
            )
        )
    if args.runs > 1:
        print(f"--- over {args.runs} runs: median (min-max)")
        for name, rs in runs.items():
            cells = []
            for key in ("median", "max", "ratio", "ms", "refused"):
                xs = [r[key] for r in rs]
                cells.append(f"{key} {statistics.median(xs):.4g} ({min(xs):.4g}-{max(xs):.4g})")
            print(f"{name}: " + ", ".join(cells))


if __name__ == "__main__":
    main()
