"""Draw the scripted distractors (app/demo/distractors.py) into a rendered frame, and say
where each shows: its NVR track, truth class, the naive report and its box."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from app.demo.distractors import Distractor
from app.demo.render import View, World, camera_height
from app.demo.scenario import lonlat, utm
from app.geo.georef import project

Box = tuple[float, float, float, float]
# ground things first (a cloud shadow darkens what stands under it), then the air, the lens
LAYER = {"shadow": 0, "person": 1, "car": 1, "headlight": 1, "bird": 2, "rain": 3, "droplet": 4}


@dataclass(frozen=True)
class Shown:
    """A distractor in a frame: what it is, what a naive NVR reports, and where."""

    track_id: str
    cls: str  # the truth
    reported: str
    confidence: float
    bbox: Box
    lonlat: tuple[float, float] | None  # where it truly is (None: on the lens)


def _project(v: View, e: np.ndarray, n: np.ndarray, h: np.ndarray):  # type: ignore[no-untyped-def]
    lon, lat = np.vectorize(lonlat)(e, n)
    return project(v.site, v.model, np.atleast_1d(lon), np.atleast_1d(lat), np.atleast_1d(h))


def _fx(v: View) -> float:
    return float(v.model.k[0, 0])


def _shadow(
    world: World,
    v: View,
    img: np.ndarray,
    d: Distractor,
    e: float,
    n: float,
    heading: float,
    t: float,
) -> Box | None:
    """A large soft dark ellipse on the ground."""
    a = np.linspace(0, 2 * math.pi, 72, endpoint=False)
    ax, ay = d.size[0] / 2 * np.cos(a), d.size[1] / 2 * np.sin(a)
    c, s = math.cos(heading), math.sin(heading)
    pe, pn = e + ax * c - ay * s, n + ax * s + ay * c
    x, y = utm(pe, pn)  # type: ignore[arg-type]
    pr = _project(v, pe, pn, world.grid.sample(np.asarray(x), np.asarray(y)))
    if not (pr.depth > 1.0).all():
        return None
    h, w = img.shape[:2]
    q = 4  # the mask at a quarter of the size (soft anyway)
    mask = np.zeros((h // q, w // q), np.float32)
    pts = np.clip(pr.uv / q, -1e4, 1e4).round().astype(np.int32)
    cv2.fillPoly(mask, [pts], 1.0)
    if not mask.any():
        return None
    mask = cv2.resize(cv2.GaussianBlur(mask, (0, 0), 6.0), (w, h))
    img[:] = np.clip(img * (1.0 - 0.45 * mask[..., None]), 0, 255).astype(np.uint8)
    rows, cols = np.nonzero(mask > 0.5)
    if not len(rows):
        return None
    return float(cols.min()), float(rows.min()), float(cols.max()), float(rows.max())


def _upright(
    world: World, v: View, e: float, n: float, height: float, min_px: float
) -> tuple[float, float, float] | None:
    """The foot pixel (u, v) of something `height` m tall standing at (e, n) and its height
    in pixels (at least `min_px`); None when its foot is out of the picture or hidden."""
    g = world.ground(e, n)
    pr = _project(v, np.array([e, e]), np.array([n, n]), np.array([g, g + height]))
    if not (pr.in_frame[0] and pr.visible[0]):
        return None
    (u, v0), (_, v1) = pr.uv
    return float(u), float(v0), max(float(v0 - v1), min_px)


def _person(
    world: World,
    v: View,
    img: np.ndarray,
    d: Distractor,
    e: float,
    n: float,
    heading: float,
    t: float,
) -> Box | None:
    """A person walking: a dark body and a head, `size` metres."""
    up = _upright(world, v, e, n, d.size[1], 3.0)
    if up is None:
        return None
    u, v0, hp = up
    wp = max(hp * d.size[0] / d.size[1], 1.5)
    cv2.ellipse(
        img,
        (round(u), round(v0 - hp * 0.42)),
        (max(round(wp / 2), 1), round(hp * 0.42)),
        0,
        0,
        360,
        (70, 55, 50),
        -1,
    )
    cv2.circle(img, (round(u), round(v0 - hp * 0.9)), max(round(wp * 0.3), 1), (120, 150, 190), -1)
    return u - wp / 2, v0 - hp, u + wp / 2, v0


def _car(
    world: World,
    v: View,
    img: np.ndarray,
    d: Distractor,
    e: float,
    n: float,
    heading: float,
    t: float,
) -> Box | None:
    """A car body, as long as it shows along the line of sight."""
    up = _upright(world, v, e, n, d.size[1], 2.0)
    if up is None:
        return None
    u, v0, hp = up
    rel = heading - math.atan2(n - v.spec.n, e - v.spec.e)
    wp = hp / d.size[1] * (d.size[0] * abs(math.sin(rel)) + 1.8 * abs(math.cos(rel)))
    wp = max(wp, 3.0)
    p1, p2 = (round(u - wp / 2), round(v0 - hp)), (round(u + wp / 2), round(v0))
    cv2.rectangle(img, p1, p2, (45, 40, 185), -1)
    cv2.rectangle(
        img, (round(u - wp / 4), p1[1]), (round(u + wp / 4), round(v0 - hp / 2)), (90, 70, 60), -1
    )
    return u - wp / 2, v0 - hp, u + wp / 2, v0


def _headlight(
    world: World,
    v: View,
    img: np.ndarray,
    d: Distractor,
    e: float,
    n: float,
    heading: float,
    t: float,
) -> Box | None:
    """A bright pair with a glow, `size[0]` metres apart, `size[1]` above the road."""
    pr = _project(v, np.array([e]), np.array([n]), np.array([world.ground(e, n) + d.size[1]]))
    if not (pr.in_frame[0] and pr.visible[0]):
        return None
    u, vv = pr.uv[0]
    sep = max(d.size[0] * _fx(v) / pr.depth[0], 4.0)
    r = max(0.25 * _fx(v) / pr.depth[0], 1.5)
    for du in (-sep / 2, sep / 2):
        c = (round(u + du), round(vv))
        cv2.circle(img, c, round(2.5 * r), (170, 215, 245), -1)
        cv2.circle(img, c, round(r), (250, 255, 255), -1)
    g = 2.5 * r
    return u - sep / 2 - g, vv - g, u + sep / 2 + g, vv + g


def _bird(
    world: World,
    v: View,
    img: np.ndarray,
    d: Distractor,
    e: float,
    n: float,
    heading: float,
    t: float,
) -> Box | None:
    """A dark bird flapping, `size[0]` metres of wingspan, above the camera's mast top."""
    h = camera_height(world, v.spec) + d.above_m
    pr = _project(v, np.array([e]), np.array([n]), np.array([h]))
    if not pr.in_frame[0]:
        return None
    u, vv = pr.uv[0]
    span = max(d.size[0] * _fx(v) / pr.depth[0], 4.0)
    lift = span * 0.3 * math.sin(t * 7.0 + d.key)
    th = max(round(span * 0.12), 1)
    col = (35, 35, 40)
    for side in (-1, 1):
        cv2.line(
            img, (round(u), round(vv)), (round(u + side * span / 2), round(vv - lift)), col, th
        )
    cv2.ellipse(
        img,
        (round(u), round(vv)),
        (max(round(span * 0.12), 1), max(round(span * 0.06), 1)),
        0,
        0,
        360,
        col,
        -1,
    )
    dy = abs(lift) + th
    return u - span / 2 - th, vv - dy - th, u + span / 2 + th, vv + dy + th


def _rain(
    world: World,
    v: View,
    img: np.ndarray,
    d: Distractor,
    u0: float,
    v0: float,
    heading: float,
    t: float,
) -> Box | None:
    """Light slanted streaks over the lens; the box of the streak nearest the path point."""
    h, w = img.shape[:2]
    rng = np.random.default_rng((d.key, round(t * 10)))
    x, y = rng.uniform(0, w, 180), rng.uniform(0, h, 180)
    length = d.size[0] * rng.uniform(0.6, 1.4, 180)
    over = img.copy()
    for xi, yi, li in zip(x, y, length, strict=True):
        cv2.line(
            over,
            (round(xi), round(yi)),
            (round(xi + 0.25 * li), round(yi + li)),
            (215, 215, 215),
            1,
        )
    img[:] = cv2.addWeighted(over, 0.4, img, 0.6, 0)
    k = int(np.argmin(np.hypot(x - u0, y - v0)))
    return x[k] - 1.5, y[k], x[k] + 0.25 * length[k] + 1.5, y[k] + length[k]


def _droplet(
    world: World,
    v: View,
    img: np.ndarray,
    d: Distractor,
    u: float,
    vv: float,
    heading: float,
    t: float,
) -> Box | None:
    """A water drop on the lens: a large blurred, inverted, brightened disc."""
    h, w = img.shape[:2]
    r = d.size[0]
    x0, x1 = max(int(u - r), 0), min(int(u + r) + 1, w)
    y0, y1 = max(int(vv - r), 0), min(int(vv + r) + 1, h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    patch = img[y0:y1, x0:x1].astype(np.float32)
    drop = cv2.GaussianBlur(patch[::-1], (0, 0), r / 5) * 1.1 + 18
    yy, xx = np.mgrid[y0:y1, x0:x1]
    dist = np.hypot(xx - u, yy - vv) / r
    alpha = np.clip((1.0 - dist) * 4.0, 0.0, 1.0)[..., None] * 0.85
    img[y0:y1, x0:x1] = np.clip(patch * (1 - alpha) + drop * alpha, 0, 255).astype(np.uint8)
    return u - r, vv - r, u + r, vv + r


_DRAW: dict[str, Callable[..., Box | None]] = {
    "shadow": _shadow,
    "person": _person,
    "car": _car,
    "headlight": _headlight,
    "bird": _bird,
    "rain": _rain,
    "droplet": _droplet,
}


def _clip(b: Box, w: int, h: int) -> Box | None:
    """The part of a box in the picture (pixel edges at -0.5 and size - 0.5), or None."""
    out = (max(b[0], -0.5), max(b[1], -0.5), min(b[2], w - 0.5), min(b[3], h - 0.5))
    return out if out[2] - out[0] >= 1 and out[3] - out[1] >= 1 else None


def draw_distractors(
    world: World, v: View, camera: int, img: np.ndarray, t: float, items: list[Distractor]
) -> list[Shown]:
    """Draw the distractors showing at `t` in camera `camera`'s picture (in place)."""
    out = []
    for d in sorted(items, key=lambda x: (LAYER[x.cls], x.key)):
        if d.camera is not None and d.camera != camera:
            continue
        st = d.state(t)
        if st is None:
            continue
        track, a, b, heading = st
        box = _DRAW[d.cls](world, v, img, d, a, b, heading, t)
        box = _clip(box, v.spec.width, v.spec.height) if box is not None else None
        if box is not None:
            where = None if d.on_lens else lonlat(a, b)
            out.append(Shown(track, d.cls, d.reported, d.confidence, box, where))
    return out
