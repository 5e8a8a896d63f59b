"""Cross-camera association: gate, class and skew rules, global vs greedy, crossing tracks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.geo.association import (
    GATE_CHI2_999,
    Obs,
    associate,
    associate_tracks,
    mahalanobis2,
    predict,
    predicted,
    track_distance2,
)

# two towers about 2.3 and 2.2 km from the crossing, ~100 degrees apart as seen from it
CAM_A = np.array([-1500.0, -1800.0])
CAM_B = np.array([1900.0, -1200.0])
DOWN_RANGE_M, CROSS_RANGE_M = 20.0, 2.3  # single-camera ellipse at ~2 km, low depression
SPEED = 3.0  # m/s
DELAY = 8.0  # machine 2 reaches the crossing 8 s after machine 1: closest approach 17 m


def _ellipse(cam: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Single-camera covariance: long along the line of sight, short across it."""
    u = (p - cam) / np.linalg.norm(p - cam)
    v = np.array([-u[1], u[0]])
    return DOWN_RANGE_M**2 * np.outer(u, u) + CROSS_RANGE_M**2 * np.outer(v, v)


def _truth(t: float) -> list[np.ndarray]:
    """Machine 1 drives east through the origin at t = 30, machine 2 north at t = 38."""
    return [np.array([SPEED * (t - 30), 0.0]), np.array([0.0, SPEED * (t - 30 - DELAY)])]


def _scenario(seed: int, cls_b: str = "truck", skew_b: float = 0.0) -> list[dict]:
    """60 s at 1 Hz; per step each camera's two observations (keys = (camera, machine)).

    Noise: half of each ellipse's variance is a calibration bias shared by everything the
    camera sees (the same unit draw through each point's own ellipse), half white.
    """
    rng = np.random.default_rng(seed)
    bias = {c: rng.normal(size=2) for c in "AB"}
    steps = []
    for t in range(60):
        step: dict[str, list[Obs]] = {}
        for name, cam in (("A", CAM_A), ("B", CAM_B)):
            obs = []
            for m, p in enumerate(_truth(t)):
                cov = _ellipse(cam, p)
                z = math.sqrt(0.5) * bias[name] + math.sqrt(0.5) * rng.normal(size=2)
                cls, tt = ("truck", float(t)) if name == "A" else (cls_b, t + skew_b)
                obs.append(Obs((name, m), cls, tt, p + np.linalg.cholesky(cov) @ z, cov))
            if name == "B":
                obs = [obs[k] for k in rng.permutation(2)]  # no help from the order
            step[name] = obs
        steps.append(step)
    return steps


def _greedy_nn(left: list[Obs], right: list[Obs]) -> list[tuple[int, int]]:
    """Baseline: repeatedly pair the two closest remaining observations (Euclidean)."""
    d = np.array([[np.linalg.norm(a.en - b.en) for b in right] for a in left])
    pairs = []
    while np.isfinite(d).any():
        i, j = np.unravel_index(np.argmin(d), d.shape)
        pairs.append((int(i), int(j)))
        d[i, :], d[:, j] = np.inf, np.inf
    return pairs


def _swaps(left: list, right: list, pairs: list[tuple[int, int]], key) -> int:  # type: ignore[no-untyped-def]
    return sum(key(left[i]) != key(right[j]) for i, j in pairs)


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_crossing_machines_are_never_swapped(seed: int) -> None:
    steps = _scenario(seed)
    hist: dict[str, dict[int, list[Obs]]] = {"A": {0: [], 1: []}, "B": {0: [], 1: []}}
    greedy = single = track_swaps = ambiguous = 0
    for step in steps:
        a, b = step["A"], step["B"]
        for name in "AB":
            for o in step[name]:
                hist[name][o.key[1]].append(o)
        greedy += _swaps(a, b, _greedy_nn(a, b), lambda o: o.key[1])
        single += _swaps(a, b, associate(a, b), lambda o: o.key[1])
        d2 = np.array([[mahalanobis2(x, y) for y in b] for x in a])
        ambiguous += int((d2 <= GATE_CHI2_999).sum() > 2)  # a cross pair passes the gate
        # the other camera's tracks in the order its observations came in this step
        left = [hist["A"][0], hist["A"][1]]
        right = [hist["B"][o.key[1]] for o in b]
        pairs = associate_tracks(left, right)
        assert len(pairs) == 2
        track_swaps += _swaps(left, right, pairs, lambda h: h[-1].key[1])
    assert track_swaps == 0
    # not a trivial case: the gate admits cross pairs and frame-by-frame matching swaps
    assert ambiguous >= 10
    assert greedy >= 1
    print(f"seed {seed}: greedy {greedy}, single-frame Hungarian {single}, track 0 swaps")


def test_global_assignment_beats_greedy_on_a_constructed_case() -> None:
    """a0 is nearest to b0, but taking that pair leaves a1 with a bad match."""
    cov = 0.5 * np.eye(2)  # + the 1 m² floor: d² = distance² / 2

    def o(k: str, x: float) -> Obs:
        return Obs(k, "excavator", 0.0, np.array([x, 0.0]), cov)

    left = [o("a0", 0.0), o("a1", 1.0 + math.sqrt(3.0))]
    right = [o("b0", 1.0), o("b1", -math.sqrt(2.0))]
    assert _greedy_nn(left, right)[0] == (0, 0)
    assert sorted(associate(left, right)) == [(0, 1), (1, 0)]


def test_mahalanobis_uses_both_ellipses_and_the_floor() -> None:
    a = Obs(1, "truck", 0.0, np.array([0.0, 0.0]), np.diag([100.0, 1.0]))
    b = Obs(2, "truck", 0.0, np.array([10.0, 3.0]), np.diag([44.0, 2.0]))
    # independent: d² = 10²/(100 + 44 + 1) + 3²/(1 + 2 + 1)
    assert mahalanobis2(a, b) == pytest.approx(100 / 145 + 9 / 4)
    tiny = np.diag([1e-6, 1e-6])
    p = Obs(1, "truck", 0.0, np.array([0.0, 0.0]), tiny)
    q = Obs(2, "truck", 0.0, np.array([1.0, 1.0]), tiny)
    assert associate([p], [q]) == [(0, 0)]  # the floor: a metre of disagreement is fine
    assert associate([p], [q], floor_m2=0.0) == []


def test_class_mismatch_never_associates() -> None:
    steps = _scenario(7, cls_b="excavator")
    hist_a: list[list[Obs]] = [[], []]
    hist_b: list[list[Obs]] = [[], []]
    for step in steps:
        assert associate(step["A"], step["B"]) == []
        for o in step["A"]:
            hist_a[o.key[1]].append(o)
        for o in step["B"]:
            hist_b[o.key[1]].append(o)
        assert associate_tracks(hist_a, hist_b) == []


def test_skew_beyond_the_limit_never_associates() -> None:
    late = _scenario(8, skew_b=2.5)
    ok = _scenario(8, skew_b=1.5)
    for step_late, step_ok in zip(late, ok, strict=True):
        assert associate(step_late["A"], step_late["B"], max_skew_s=2.0) == []
        assert len(associate(step_ok["A"], step_ok["B"], max_skew_s=2.0)) >= 1
    # tracks: a B track that ended 3.5 s before the A track began shares no time with it
    a = [o for s in ok[25:45] for o in s["A"] if o.key[1] == 0]
    b = [o for s in ok[0:21] for o in s["B"] if o.key[1] == 0]  # B's last at 20 + 1.5 s
    assert track_distance2(a, b, max_skew_s=2.0)[2] == 0
    assert associate_tracks([a], [b], max_skew_s=2.0) == []
    assert track_distance2(a, b, max_skew_s=4.0, window_s=60.0)[2] == 1


def test_track_distance_interpolates_in_time() -> None:
    cov = np.eye(2)
    b = [Obs("b", "truck", float(t), np.array([3.0 * t, 0.0]), cov) for t in range(10)]
    a = [Obs("a", "truck", t + 0.5, np.array([3.0 * (t + 0.5), 0.0]), cov) for t in range(9)]
    mean, last, n = track_distance2(a, b, max_skew_s=1.0)
    assert n == 9 and mean == pytest.approx(0.0, abs=1e-12) and last == pytest.approx(0.0)


def test_prediction() -> None:
    assert np.allclose(predict(np.array([1.0, 2.0]), np.array([3.0, -1.0]), 2.0), [7.0, 0.0])
    o = Obs("t", "truck", 10.0, np.array([0.0, 0.0]), np.diag([4.0, 1.0]))
    p = predicted(o, np.array([3.0, 0.0]), 12.0, speed_sigma_mps=1.0)
    assert p.t == 12.0 and np.allclose(p.en, [6.0, 0.0])
    assert np.allclose(p.cov, np.diag([8.0, 5.0]))
