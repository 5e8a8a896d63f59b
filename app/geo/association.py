"""Cross-camera association: Mahalanobis gate on two ground ellipses, global assignment.

Two located observations (one per camera) are the same machine when they have the same
class, were captured within the cameras' capture skew, and their east-north positions
agree within the sum of their covariances (d² under a chi-square gate, 13.8 = 99.9 % for
2 degrees of freedom). When several machines are close, the pairs are chosen together
by a global assignment (Hungarian, scipy's linear_sum_assignment) minimising the sum of
d², never greedily. A floor is added to the summed covariance so that two very precise
observations (decimetres) are not refused for a metre of disagreement in the frames' own
georeferencing.

Positions are offsets (metres) in one common east-north frame for the whole batch: the
caller projects every camera's located points into it (e.g. one camera's `LocalFrame`).
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

GATE_CHI2_999 = 13.8155  # chi-square, 2 dof, 99.9 %
FLOOR_M2 = 1.0
_FORBIDDEN = 1e12


@dataclass(frozen=True, eq=False)
class Obs:
    """A located observation: key, class, capture time (s), east-north (m), 2x2 cov (m²)."""

    key: Hashable
    cls: str
    t: float
    en: np.ndarray
    cov: np.ndarray


def mahalanobis2(a: Obs, b: Obs, floor_m2: float = FLOOR_M2) -> float:
    """d² of the difference of two positions under cov_a + cov_b + floor·I."""
    d = np.asarray(a.en, float) - np.asarray(b.en, float)
    s = np.asarray(a.cov, float) + np.asarray(b.cov, float) + floor_m2 * np.eye(2)
    try:
        return float(d @ np.linalg.solve(s, d))
    except np.linalg.LinAlgError:
        return float("inf")


def cost_matrix(
    left: list[Obs],
    right: list[Obs],
    gate_chi2: float = GATE_CHI2_999,
    max_skew_s: float = 2.0,
    floor_m2: float = FLOOR_M2,
) -> np.ndarray:
    """(len(left), len(right)) d², +inf where class, time skew or gate forbid the pair."""
    out = np.full((len(left), len(right)), np.inf)
    for i, a in enumerate(left):
        for j, b in enumerate(right):
            if a.cls != b.cls or abs(a.t - b.t) > max_skew_s:
                continue
            d2 = mahalanobis2(a, b, floor_m2)
            if np.isfinite(d2) and d2 <= gate_chi2:
                out[i, j] = d2
    return out


def associate(
    left: list[Obs],
    right: list[Obs],
    gate_chi2: float = GATE_CHI2_999,
    max_skew_s: float = 2.0,
    floor_m2: float = FLOOR_M2,
) -> list[tuple[int, int]]:
    """Index pairs (i into left, j into right) of the globally best gated assignment."""
    if not left or not right:
        return []
    return assign(cost_matrix(left, right, gate_chi2, max_skew_s, floor_m2))


def assign(cost: np.ndarray) -> list[tuple[int, int]]:
    """Index pairs of the globally cheapest assignment of a cost matrix (+inf: forbidden)."""
    allowed = np.isfinite(cost)
    if cost.size == 0 or not allowed.any():
        return []
    rows, cols = linear_sum_assignment(np.where(allowed, cost, _FORBIDDEN))
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if allowed[i, j]]


def _at(track: list[Obs], t: float, max_skew_s: float) -> tuple[np.ndarray, np.ndarray] | None:
    """A track's position and covariance at time t: interpolated between the observations
    around t (each within max_skew_s), else the nearest one within max_skew_s."""
    times = np.array([o.t for o in track])
    k = int(np.searchsorted(times, t))
    before = track[k - 1] if k > 0 else None
    after = track[k] if k < len(track) else None
    if (
        before is not None
        and after is not None
        and after.t > before.t
        and t - before.t <= max_skew_s
        and after.t - t <= max_skew_s
    ):
        w = (t - before.t) / (after.t - before.t)
        en = (1 - w) * np.asarray(before.en, float) + w * np.asarray(after.en, float)
        cov = (1 - w) * np.asarray(before.cov, float) + w * np.asarray(after.cov, float)
        return en, cov
    near = min((o for o in (before, after) if o is not None), key=lambda o: abs(o.t - t))
    if abs(near.t - t) > max_skew_s:
        return None
    return np.asarray(near.en, float), np.asarray(near.cov, float)


def _track_class(track: list[Obs]) -> str:
    """The class a track was seen as most often (the newest on ties)."""
    counts: dict[str, int] = {}
    for o in track:
        counts[o.cls] = counts.get(o.cls, 0) + 1
    best = max(counts.values())
    return next(o.cls for o in reversed(track) if counts[o.cls] == best)


def track_distance2(
    a: list[Obs],
    b: list[Obs],
    max_skew_s: float = 2.0,
    window_s: float = 20.0,
    floor_m2: float = FLOOR_M2,
) -> tuple[float, float, int]:
    """(mean d², newest d², samples) of two tracks over a's last `window_s` seconds.

    Each of a's observations is compared with b at the same time (interpolated); the
    tracks' histories must be sorted by time. No common time: (inf, inf, 0).
    """
    if not a or not b:
        return float("inf"), float("inf"), 0
    t_end = a[-1].t
    d2s = []
    for o in a:
        if o.t < t_end - window_s:
            continue
        got = _at(b, o.t, max_skew_s)
        if got is None:
            continue
        d2s.append(mahalanobis2(o, Obs(None, o.cls, o.t, got[0], got[1]), floor_m2))
    if not d2s:
        return float("inf"), float("inf"), 0
    return float(np.mean(d2s)), float(d2s[-1]), len(d2s)


def associate_tracks(
    left: list[list[Obs]],
    right: list[list[Obs]],
    gate_chi2: float = GATE_CHI2_999,
    max_skew_s: float = 2.0,
    window_s: float = 20.0,
    floor_m2: float = FLOOR_M2,
) -> list[tuple[int, int]]:
    """Track-to-track pairs by a global assignment on the mean d² over a recent window.

    Two machines passing closer than their ellipses are long cannot be told apart from
    one frame; their recent paths can. A pair is allowed when the tracks' classes agree
    and the window's mean d² is under the gate (a mean rather than a sum: a calibration
    bias repeats frame after frame and must not accumulate). Histories are lists of Obs
    sorted by time.
    """
    if not left or not right:
        return []
    cost = np.full((len(left), len(right)), np.inf)
    for i, a in enumerate(left):
        for j, b in enumerate(right):
            if not a or not b or _track_class(a) != _track_class(b):
                continue
            mean, _, n = track_distance2(a, b, max_skew_s, window_s, floor_m2)
            if n and mean <= gate_chi2:
                cost[i, j] = mean
    allowed = np.isfinite(cost)
    if not allowed.any():
        return []
    rows, cols = linear_sum_assignment(np.where(allowed, cost, _FORBIDDEN))
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if allowed[i, j]]


def predict(en: np.ndarray, vel: np.ndarray, dt: float) -> np.ndarray:
    """Constant-velocity east-north position dt seconds later."""
    return np.asarray(en, float) + np.asarray(vel, float) * float(dt)


def predicted(obs: Obs, vel: np.ndarray, t: float, speed_sigma_mps: float = 1.0) -> Obs:
    """A track's last observation carried to time t: moved by its velocity, its covariance
    grown by (speed_sigma·dt)² per axis for the unknown change of velocity."""
    dt = float(t) - obs.t
    grow = (speed_sigma_mps * dt) ** 2 * np.eye(2)
    return Obs(obs.key, obs.cls, float(t), predict(obs.en, vel, dt), np.asarray(obs.cov) + grow)
