"""The rotation between a reference frame and a new frame of the same camera, from features.

A camera that only turns (a PTZ head: pan, tilt, roll about its centre) maps a reference
pixel to the new one by the rotation-only homography H = K_new · R · K_ref⁻¹. Here:

1. grey images, CLAHE (the demo's grass has gradients of a grey level or two), features
   spread over a grid of cells (ORB by default: as accurate as SIFT on the benchmark once
   tracked, at under a third of the time; SIFT, or AKAZE where the OpenCV build has it -
   5.x has not), ratio-test matching;
2. the matched points undistorted to normalised coordinates, as unit bearing vectors;
3. RANSAC over minimal samples of two bearing pairs (a rotation has 3 degrees of freedom:
   far fewer wrong models than an 8-parameter homography on pixels), each the Kabsch/SVD
   rotation of its pair, scored by a truncated quadratic (MSAC) on |b_new − R·b_ref|, the
   best re-fitted (SVD, the nearest rotation) to its inliers;
4. R refined by least squares (scipy, soft-L1) on a rotation vector ω, R = exp(ω)·R₀, over
   the inliers' reprojection errors in the new image (pixels, distortion removed);
5. the inliers and Shi-Tomasi corners of the reference tracked into the new frame by
   Lucas-Kanade from where R puts them, kept when tracked back to within 0.1 px (keypoints
   are only as precise as their pyramid level: this takes the error on the real photo from
   ~0.01° to ~0.001°), and step 4 again on those, twice, the second time with an inlier
   threshold of 5x their median error. The per-axis sigma is the larger of the fit's
   (s²·(JᵀJ)⁻¹, s² the residual variance) and a delete-a-block jackknife over a 4 x 3 grid
   of the image (errors that differ between parts of the picture; on the demo's aliased
   skyline it still reads up to 2x under the roll error).

The estimate is refused (ok=False, r all NaN) rather than wrong. Reasons: "low texture"
(fog, a covered lens: the Laplacian's std under LOW_TEXTURE), "too few features", "too few
matches", "too few inliers" (under min_inliers, or under MIN_RATIO of the matches or of the
tracked points), "inliers too clustered" (their convex hull under MIN_SPREAD of the image),
"fit too poor" (RMS over MAX_RMS_PX or a sigma over MAX_SIGMA_DEG).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

LOW_TEXTURE = 0.25  # std of the Laplacian of the grey image (0..255) below which: fog
RATIO = 0.8  # Lowe's ratio test
RANSAC_PX = 3.0  # inlier threshold (pixels in the new image)
RANSAC_ITERS = 1500
MIN_RATIO = 0.2  # inliers / matches
MIN_SPREAD = 0.15  # convex hull of the inliers / image area
MAX_RMS_PX = 2.0
MAX_SIGMA_DEG = 0.2
N_FEATURES = 3000
GRID = (8, 6)  # cells across, down, over which the features are spread
MAX_CORNERS = 1500  # Shi-Tomasi corners tracked, besides at most as many matched inliers


@dataclass(frozen=True)
class RotationEstimate:
    """camera_ref → camera_new rotation: b_new = r @ b_ref; all NaN when not ok."""

    ok: bool
    reason: str  # "" when ok
    r: np.ndarray  # 3x3
    inliers: int
    matches: int
    rms_px: float  # RMS of the inliers' 2-D reprojection errors in the new image
    sigma_deg: float  # the largest per-axis sigma
    sigma_axes_deg: tuple[float, float, float]  # about the camera's x, y, z axes
    # the rotation vector of r in degrees on the camera axes x right, y down, z forward;
    # the bearings turn opposite to the camera: the camera turning right by δ gives
    # y ≈ −δ, looking up by δ gives x ≈ −δ, a roll ρ (camera.py's sign) gives z ≈ −ρ
    angles_deg: tuple[float, float, float]
    spread: float = math.nan  # inliers' convex hull / image area


def _refused(reason: str, matches: int = 0, inliers: int = 0, **kw: float) -> RotationEstimate:
    """A 'no estimate' answer."""
    nan = math.nan
    return RotationEstimate(
        False,
        reason,
        np.full((3, 3), nan),
        inliers,
        matches,
        kw.get("rms_px", nan),
        kw.get("sigma_deg", nan),
        (nan, nan, nan),
        (nan, nan, nan),
        kw.get("spread", nan),
    )


def _grey(img: np.ndarray) -> np.ndarray:
    """8-bit grey image."""
    g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if g.dtype != np.uint8:
        g = np.clip(g, 0, 255).astype(np.uint8)
    return g


def texture(img: np.ndarray) -> float:
    """Standard deviation of the Laplacian of the grey image: ~0 for fog or a black frame."""
    return float(cv2.Laplacian(_grey(img).astype(np.float32), cv2.CV_32F).std())


def _detector(method: str) -> tuple[cv2.Feature2D, int]:
    """The feature detector/descriptor and its matching norm."""
    if method == "orb":
        return cv2.ORB_create(3 * N_FEATURES, fastThreshold=8), cv2.NORM_HAMMING
    if method == "sift":
        return cv2.SIFT_create(3 * N_FEATURES), cv2.NORM_L2
    if method == "akaze":
        if not hasattr(cv2, "AKAZE_create"):
            raise ValueError(f"AKAZE is not in this OpenCV build ({cv2.__version__})")
        return cv2.AKAZE_create(threshold=1e-4), cv2.NORM_HAMMING
    raise ValueError(f"unknown feature method {method!r} (orb, sift, akaze)")


def _features(
    grey: np.ndarray, det: cv2.Feature2D, mask: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Keypoint pixels (n, 2) and descriptors of a CLAHE-equalised grey image: N_FEATURES
    of them, spread over a GRID of cells (the strongest of each cell first), so that one
    busy part of the picture does not take them all."""
    eq = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(grey)
    kps = det.detect(eq, mask)
    if len(kps) > N_FEATURES:
        h, w = grey.shape
        xy = np.array([k.pt for k in kps])
        resp = -np.array([k.response for k in kps])
        cell = (xy[:, 1] * GRID[1] // h) * GRID[0] + (xy[:, 0] * GRID[0] // w)
        order = np.lexsort((resp, cell))  # by cell, the strongest first in each
        rank = np.arange(len(kps)) - np.searchsorted(cell[order], cell[order])
        keep = order[np.lexsort((resp[order], rank))][:N_FEATURES]  # every cell's best first
        kps = [kps[i] for i in keep]
    kps, desc = det.compute(eq, kps)
    pts = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
    return pts, desc


def _match(d1: np.ndarray, d2: np.ndarray, norm: int) -> np.ndarray:
    """(m, 2) index pairs passing the ratio test, one per new-image feature."""
    pairs = cv2.BFMatcher(norm).knnMatch(d1, d2, k=2)
    best: dict[int, tuple[float, int]] = {}
    for p in pairs:
        if len(p) < 2 or p[0].distance >= RATIO * p[1].distance:
            continue
        m = p[0]
        if m.trainIdx not in best or m.distance < best[m.trainIdx][0]:
            best[m.trainIdx] = (m.distance, m.queryIdx)
    return np.array([(q, t) for t, (_, q) in best.items()], int).reshape(-1, 2)


def bearings(pts: np.ndarray, k: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Unit bearing vectors (camera frame) of pixels, distortion removed."""
    p = np.asarray(pts, np.float64).reshape(-1, 1, 2)
    if dist is not None and np.any(np.asarray(dist)):
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        n = cv2.undistortPoints(p, k, np.asarray(dist, float), None, None, None, crit)
        n = n.reshape(-1, 2)
    else:
        n = (p.reshape(-1, 2) - k[:2, 2]) / np.diag(k)[:2]
    b = np.column_stack([n, np.ones(len(n))])
    return b / np.linalg.norm(b, axis=1, keepdims=True)


def kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation(s) R minimising Σ|b − R a|²; a, b (..., n, 3); the nearest rotation by SVD."""
    m = np.swapaxes(b, -1, -2) @ a  # Σ b aᵀ
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def ransac_rotation(
    a: np.ndarray, b: np.ndarray, thr: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """2-point rotation RANSAC (MSAC score) on bearings; (R, inlier mask); thr in radians."""
    n = len(a)
    i = rng.integers(0, n, RANSAC_ITERS)
    j = rng.integers(0, n, RANSAC_ITERS)
    sep = np.einsum("ij,ij->i", a[i], a[j])
    keep = (i != j) & (sep < math.cos(20 * thr))  # well separated pairs only
    i, j = i[keep], j[keep]
    if len(i) == 0:
        return np.eye(3), np.zeros(n, bool)
    hyp = kabsch(np.stack([a[i], a[j]], 1), np.stack([b[i], b[j]], 1))
    t2 = thr * thr
    outer = (b[:, :, None] * a[:, None, :]).reshape(n, 9).T  # b·(R a) = vec(R)·vec(b aᵀ)
    best, best_cost = np.eye(3), math.inf
    for s in range(0, len(hyp), 128):
        e2 = 2.0 - 2.0 * (hyp[s : s + 128].reshape(-1, 9) @ outer)  # |b − R a|²
        cost = np.minimum(e2, t2).sum(1)
        h = int(np.argmin(cost))
        if cost[h] < best_cost:
            best, best_cost = hyp[s + h], float(cost[h])
            w = float((e2[h] < t2).mean())  # inlier ratio: stop when a clean pair was
            if (1.0 - w * w) ** (s + 128) < 1e-4:  # drawn with odds above 1 - 1e-4
                break
    inl = ((a @ best.T - b) ** 2).sum(1) < t2
    for _ in range(4):  # local optimisation: re-fit to the inliers
        if inl.sum() < 3:
            break
        best = kabsch(a[inl], b[inl])
        new = ((a @ best.T - b) ** 2).sum(1) < t2
        if (new == inl).all():
            break
        inl = new
    return best, inl


def _project(r: np.ndarray, a: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Undistorted pixel offsets (from the principal point) of r·a in the new camera."""
    p = a @ r.T
    return p[:, :2] / p[:, 2:3] * f


def refine(
    r0: np.ndarray, a: np.ndarray, b: np.ndarray, f: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares R = exp(ω)·r0 on pixel errors; (R, residuals (n, 2), covariance of ω)."""
    obs = b[:, :2] / b[:, 2:3] * f

    def fun(w: np.ndarray) -> np.ndarray:
        r = Rotation.from_rotvec(w).as_matrix() @ r0
        return (_project(r, a, f) - obs).ravel()

    sol = least_squares(fun, np.zeros(3), loss="soft_l1", f_scale=1.0, x_scale=1e-3)
    r = Rotation.from_rotvec(sol.x).as_matrix() @ r0
    res = sol.fun.reshape(-1, 2)
    # the covariance from the plain (unweighted) Jacobian at the solution
    eps = 1e-7
    jac = np.column_stack([(fun(sol.x + eps * e) - sol.fun) / eps for e in np.eye(3)])
    dof = max(res.size - 3, 1)
    s2 = float((res**2).sum() / dof)
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    return r, res, cov


def _corners(grey: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Up to MAX_CORNERS Shi-Tomasi corners (n, 2) of the CLAHE-equalised image."""
    eq = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(grey)
    c = cv2.goodFeaturesToTrack(eq, MAX_CORNERS, 0.005, 10, mask=mask, blockSize=7)
    return np.zeros((0, 2)) if c is None else c.reshape(-1, 2).astype(np.float64)


def _track(
    g_ref: np.ndarray,
    g_new: np.ndarray,
    p_ref: np.ndarray,
    a: np.ndarray,
    r: np.ndarray,
    k_new: np.ndarray,
    dist_new: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel new-image positions of the reference points: pyramidal Lucas-Kanade from
    where R puts them (keypoints are only as precise as their pyramid level); (pixels, mask
    of the points tracked there and back to within 0.1 px)."""
    d = np.zeros(5) if dist_new is None else np.asarray(dist_new, float)
    pred, _ = cv2.projectPoints((a @ r.T).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k_new, d)
    p0 = p_ref.astype(np.float32).reshape(-1, 1, 2)
    p1 = pred.astype(np.float32).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-3)
    lk = {"winSize": (21, 21), "maxLevel": 1, "criteria": crit}
    fwd, st1, _ = cv2.calcOpticalFlowPyrLK(
        g_ref, g_new, p0, p1.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk
    )
    back, st2, _ = cv2.calcOpticalFlowPyrLK(
        g_new, g_ref, fwd, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk
    )
    ok = (st1.ravel() == 1) & (st2.ravel() == 1)
    ok &= np.linalg.norm((back - p0).reshape(-1, 2), axis=1) < 0.1
    return fwd.reshape(-1, 2).astype(np.float64), ok


def _jackknife(
    r: np.ndarray, a: np.ndarray, b: np.ndarray, f: np.ndarray, q: np.ndarray, shape: tuple
) -> np.ndarray:
    """Delete-a-block jackknife sigma (degrees, camera axes) over a 4 x 3 grid of the new
    image: a part of the picture that pulls the fit its own way (a skyline's staircase, a
    moving machine under the threshold) shows here, not in the Jacobian's sigma."""
    h, w = shape[:2]
    block = (q[:, 1] * 3 // h).astype(int) * 4 + (q[:, 0] * 4 // w).astype(int)
    angles = []
    for c in np.unique(block):
        keep = block != c
        if keep.sum() < 10:
            continue
        ri, _, _ = refine(r, a[keep], b[keep], f)
        angles.append(Rotation.from_matrix(ri @ r.T).as_rotvec(degrees=True))
    if len(angles) < 3:
        return np.zeros(3)
    x = np.array(angles)
    return np.sqrt((len(x) - 1) / len(x) * ((x - x.mean(0)) ** 2).sum(0))


def estimate_rotation(
    ref: np.ndarray,
    new: np.ndarray,
    k_ref: np.ndarray,
    k_new: np.ndarray,
    dist_ref: np.ndarray | None = None,
    dist_new: np.ndarray | None = None,
    method: str = "orb",
    min_inliers: int = 40,
    track: bool = True,
    mask: np.ndarray | None = None,
) -> RotationEstimate:
    """The rotation camera_ref → camera_new between two frames, or a refusal with a reason.

    min_inliers: fewer RANSAC inliers (and fewer final ones) refuse the estimate;
    track: refine the correspondences to sub-pixel by Lucas-Kanade (skipped when the two
    focal lengths differ by over 5 %: its windows do not scale);
    mask: 8-bit, non-zero where features may be taken in either frame (leave out a burnt-in
    timestamp or a camera name: static text would vote for "no rotation")."""
    det, norm = _detector(method)
    g_ref, g_new = _grey(ref), _grey(new)
    if mask is not None:
        mask = (np.asarray(mask) > 0).astype(np.uint8) * 255
    if min(texture(g_ref), texture(g_new)) < LOW_TEXTURE:
        return _refused("low texture")
    p_ref, d_ref = _features(g_ref, det, mask)
    p_new, d_new = _features(g_new, det, mask)
    if d_ref is None or d_new is None or min(len(p_ref), len(p_new)) < min_inliers:
        return _refused("too few features")
    pairs = _match(d_ref, d_new, norm)
    if len(pairs) < min_inliers:
        return _refused("too few matches", len(pairs))
    a = bearings(p_ref[pairs[:, 0]], k_ref, dist_ref)
    b = bearings(p_new[pairs[:, 1]], k_new, dist_new)
    f = np.array([k_new[0, 0], k_new[1, 1]], float)
    thr = RANSAC_PX / float(f.mean())
    r0, inl = ransac_rotation(a, b, thr, np.random.default_rng(0))
    m = len(pairs)
    if inl.sum() < min_inliers or inl.sum() < MIN_RATIO * m:
        return _refused("too few inliers", m, int(inl.sum()))
    r, _, _ = refine(r0, a[inl], b[inl], f)
    q = p_new[pairs[:, 1]]
    if track and abs(k_new[0, 0] / k_ref[0, 0] - 1.0) < 0.05:
        # sub-pixel correspondences: the matched inliers and corners, tracked by LK
        seeds = p_ref[pairs[inl, 0]]
        if len(seeds) > MAX_CORNERS:
            seeds = seeds[np.random.default_rng(1).choice(len(seeds), MAX_CORNERS, False)]
        pts = np.vstack([seeds, _corners(g_ref, mask)])
        # LK compares grey levels: the new frame's brought to the reference's mean and spread
        g_lk = (g_new - g_new.mean()) * (g_ref.std() / max(float(g_new.std()), 1e-6))
        g_lk = np.clip(g_lk + g_ref.mean(), 0, 255).astype(np.uint8)
        a_lk = bearings(pts, k_ref, dist_ref)
        q_lk, tracked = _track(g_ref, g_lk, pts, a_lk, r, k_new, dist_new)
        if tracked.sum() >= min_inliers:  # else (a change of light?) the matches as they are
            a, q = a_lk[tracked], q_lk[tracked]
            b = bearings(q, k_new, dist_new)
    # inliers at the refined R, the fit on those, then once more with a threshold from
    # the residuals themselves (tracked points are good to a tenth of a pixel)
    thr_px = RANSAC_PX
    for _ in range(2):
        err = np.linalg.norm(_project(r, a, f) - b[:, :2] / b[:, 2:3] * f, axis=1)
        inl = err < thr_px
        n_in = int(inl.sum())
        if n_in < min_inliers or n_in < MIN_RATIO * len(a):
            return _refused("too few inliers", m, n_in)
        r, res, cov = refine(r, a[inl], b[inl], f)
        thr_px = float(np.clip(5.0 * np.median(np.linalg.norm(res, axis=1)), 0.3, RANSAC_PX))
    rms = float(np.sqrt((res**2).sum(1).mean()))
    sig_fit = np.degrees(np.sqrt(np.maximum(np.diag(cov), 0.0)))
    sig_jk = _jackknife(r, a[inl], b[inl], f, q[inl], g_new.shape)
    sig = tuple(float(x) for x in np.maximum(sig_fit, sig_jk))
    hull = cv2.convexHull(q[inl].astype(np.float32))
    spread = float(cv2.contourArea(hull)) / float(g_new.shape[0] * g_new.shape[1])
    if spread < MIN_SPREAD:
        return _refused("inliers too clustered", m, n_in, rms_px=rms, spread=spread)
    if rms > MAX_RMS_PX or max(sig) > MAX_SIGMA_DEG:
        return _refused("fit too poor", m, n_in, rms_px=rms, sigma_deg=max(sig), spread=spread)
    rv = tuple(float(x) for x in Rotation.from_matrix(r).as_rotvec(degrees=True))
    sig3 = (sig[0], sig[1], sig[2])
    return RotationEstimate(
        True, "", r, n_in, m, rms, max(sig), sig3, (rv[0], rv[1], rv[2]), spread
    )
