"""A track's ground speed and acceleration from its located path: a constant-acceleration
Kalman filter on east/north (metres, the site's local frame), its state kept as JSON."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

JERK_PSD = 0.05  # m²/s⁵: white-noise jerk (machines change speed over some seconds)
# before a second sighting: a site machine's speed (a car's 20 m/s is 4 sigma, still taken);
# a first jump much faster than that is another object under the same id (a restart)
START_SPEED_SIGMA = 5.0  # m/s
START_ACCEL_SIGMA = 2.0  # m/s²
# a gap this long: the filter starts again at the new sighting. Speed is judged on dense
# paths only (detectors send a sighting every 0.2-2 s); across a longer gap (a patrol's next
# visit, a machine behind a bench) which box is which machine is a guess
RESTART_S = 10.0
# a sighting this far off the prediction (squared Mahalanobis, ~5.5 sigma) is another object
# under the same track id (a detector's id switch, a test's jump): start again from it
# rather than carry a speed no machine has for the next minutes
RESTART_CHI2 = 30.0


@dataclass(frozen=True)
class Motion:
    """Speed and acceleration estimates (m/s, m/s²) with 1-sigma, after `updates` sightings."""

    speed_mps: float
    speed_sigma_mps: float
    accel_mps2: float
    accel_sigma_mps2: float
    updates: int


def _transition(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """F and Q of the constant-acceleration model over dt for [e, n, ve, vn, ae, an]."""
    f1 = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    q1 = JERK_PSD * np.array(
        [
            [dt**5 / 20, dt**4 / 8, dt**3 / 6],
            [dt**4 / 8, dt**3 / 3, dt**2 / 2],
            [dt**3 / 6, dt**2 / 2, dt],
        ]
    )
    return np.kron(f1, np.eye(2)), np.kron(q1, np.eye(2))  # index = 2 * order + axis


def _norm_sigma(vec: np.ndarray, cov: np.ndarray) -> tuple[float, float]:
    """|vec| and its 1-sigma (first order; the mean sigma of the axes near zero)."""
    mag = float(np.hypot(vec[0], vec[1]))
    if mag < 1e-6:
        return mag, float(math.sqrt(max(np.trace(cov) / 2, 0.0)))
    j = vec / mag
    return mag, float(math.sqrt(max(float(j @ cov @ j), 0.0)))


def summary(state: dict[str, Any]) -> Motion:
    """The speed and acceleration of a stored filter state."""
    x, p = np.asarray(state["x"], float), np.asarray(state["P"], float).reshape(6, 6)
    speed, s_sig = _norm_sigma(x[2:4], p[2:4, 2:4])
    accel, a_sig = _norm_sigma(x[4:6], p[4:6, 4:6])
    return Motion(speed, s_sig, accel, a_sig, int(state["n"]))


def _start(t_s: float, z: np.ndarray, r: np.ndarray) -> dict[str, Any]:
    """A filter at its first sighting: position known, speed and acceleration not."""
    x = np.array([z[0], z[1], 0.0, 0.0, 0.0, 0.0])
    p = np.zeros((6, 6))
    p[:2, :2] = r
    p[2:4, 2:4] = np.eye(2) * START_SPEED_SIGMA**2
    p[4:6, 4:6] = np.eye(2) * START_ACCEL_SIGMA**2
    return {"t": t_s, "x": x.tolist(), "P": p.ravel().tolist(), "n": 1}


def update(
    state: dict[str, Any] | None, t_s: float, east: float, north: float, cov: np.ndarray
) -> dict[str, Any]:
    """The filter state after a sighting at time `t_s` (s) and position with covariance
    `cov` (2x2, m²); a first sighting, a gap over RESTART_S, time going back or a sighting
    RESTART_CHI2 off the prediction restarts it."""
    r = np.asarray(cov, float).reshape(2, 2)
    if not np.isfinite(r).all():
        r = np.eye(2) * 25.0
    z = np.array([east, north])
    dt = t_s - state["t"] if state else -1.0
    if state is None or dt < 0 or dt > RESTART_S:
        return _start(t_s, z, r)
    x, p = np.asarray(state["x"], float), np.asarray(state["P"], float).reshape(6, 6)
    if dt > 0:
        f, q = _transition(dt)
        x, p = f @ x, f @ p @ f.T + q
    h = np.zeros((2, 6))
    h[0, 0] = h[1, 1] = 1.0
    s = h @ p @ h.T + r
    s_inv = np.linalg.inv(s)
    y = z - h @ x
    if float(y @ s_inv @ y) > RESTART_CHI2:
        return _start(t_s, z, r)
    k = p @ h.T @ s_inv
    x = x + k @ y
    ikh = np.eye(6) - k @ h
    p = ikh @ p @ ikh.T + k @ r @ k.T  # Joseph form: stays symmetric positive
    return {"t": t_s, "x": x.tolist(), "P": p.ravel().tolist(), "n": int(state["n"]) + 1}
