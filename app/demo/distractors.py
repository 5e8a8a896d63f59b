"""Things that fool a pixel NVR, scripted on the demo's time (issue 21 §3): birds, a person
walking, rain streaks and lens droplets, a car on the access road, cloud shadows sweeping
the pit and headlights at dusk. Each has its truth class, and the class and confidence a
naive NVR reports for it (every moving blob a machine); app/demo/distractor_draw.py draws
them. Places are local metres (app/demo/scenario.py) or, on a lens, pixels."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

KINDS = ("bird", "person", "rain", "droplet", "car", "shadow", "headlight")
PERIOD_S = 600.0  # the script repeats every ten minutes
MAX_POSTED = 3  # distractor boxes a camera posts per frame at most (the demo stays readable)
# the access road north and east of Dongkeng, outside its licence and the reservoir zone
ACCESS_ROAD = ((-100.0, 312.0), (120.0, 300.0), (330.0, 170.0), (430.0, -20.0))


@dataclass(frozen=True)
class Distractor:
    """One scripted distractor. Every PERIOD_S it shows from `start_s` for `duration_s`;
    with `pass_s`, as one-way passes along `path` starting every `pass_s` (a new NVR track
    each), else back and forth along it (or, with `circle_m`, circling `path[0]`)."""

    key: int  # its number in the script (in its NVR track ids)
    cls: str  # the truth: one of KINDS
    reported: str  # what a naive NVR calls it
    confidence: float
    start_s: float
    duration_s: float
    path: tuple[tuple[float, float], ...]  # local e/n metres; on a lens: pixels u/v
    speed: float  # m/s (on a lens: px/s)
    size: tuple[float, float]  # width, height metres (droplet, rain: radius / length px)
    camera: int | None = None  # only this camera (birds near it, its lens); None: any
    above_m: float = 0.0  # above the ground (birds: above the camera's mast top)
    circle_m: float = 0.0
    pass_s: float = 0.0

    @property
    def on_lens(self) -> bool:
        """Drawn on the lens in pixels, not in the world."""
        return self.cls in ("rain", "droplet")

    def _length(self) -> float:
        p = np.asarray(self.path, float)
        return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0

    def _along(self, s: float) -> tuple[float, float]:
        p = np.asarray(self.path, float)
        if len(p) == 1:
            return float(p[0, 0]), float(p[0, 1])
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
        return float(np.interp(s, cum, p[:, 0])), float(np.interp(s, cum, p[:, 1]))

    def state(self, t: float) -> tuple[str, float, float, float] | None:
        """At script time `t`: its NVR track id, its place (e, n or u, v) and heading
        (radians from east; on a lens from +u), or None when not showing."""
        cycle = math.floor(t / PERIOD_S)
        local = t - cycle * PERIOD_S - self.start_s
        if not 0.0 <= local < self.duration_s:
            return None
        track = f"nvr-{self.key}-{cycle}"
        length = self._length()
        if self.circle_m:
            a = local * self.speed / self.circle_m
            (e0, n0) = self.path[0]
            e, n = e0 + self.circle_m * math.cos(a), n0 + self.circle_m * math.sin(a)
            return track, e, n, a + math.pi / 2
        if self.pass_s:
            k, s = divmod(local, self.pass_s)
            s *= self.speed
            if s > length:
                return None
            track = f"{track}-{int(k)}"
        else:
            s = (local * self.speed) % (2 * length) if length else 0.0
        forward = s <= length or self.pass_s > 0
        s = s if forward else 2 * length - s
        e, n = self._along(s)
        e2, n2 = self._along(min(s + 0.5, length) if forward else max(s - 0.5, 0.0))
        heading = math.atan2(n2 - n, e2 - e) if (e2, n2) != (e, n) else 0.0
        return track, e, n, heading


def script(seed: int = 7) -> list[Distractor]:
    """The demo's distractors (deterministic for a seed: each start jittered by up to
    ±15 s, each world place by ±8 m, each lens place by ±30 px)."""
    road = ACCESS_ROAD
    base = [
        # a cloud shadow sweeping the pit from the north-west at 10 m/s (both towers)
        Distractor(
            0,
            "shadow",
            "excavator",
            0.55,
            0.0,
            190.0,
            ((-700, 500), (900, -500)),
            10.0,
            (420.0, 260.0),
            pass_s=190.0,
        ),
        # a person walking on Laoshan hill in front of Tower A
        Distractor(
            1, "person", "excavator", 0.6, 30.0, 200.0, ((-700, 515), (-610, 510)), 1.4, (0.5, 1.7)
        ),
        # a car on the access road, a pass each 100 s at 15-20 m/s
        Distractor(2, "car", "excavator", 0.65, 10.0, 400.0, road, 17.5, (4.5, 1.5), pass_s=100.0),
        # birds: circling in front of Tower A's view (the terrain behind them 1.3 km away),
        # in front of Tower B's first view, and in the sky of its third view
        Distractor(
            3,
            "bird",
            "excavator",
            0.6,
            200.0,
            120.0,
            ((-855, 668),),
            9.0,
            (0.8, 0.3),
            camera=0,
            above_m=-6.5,
            circle_m=9.0,
        ),
        Distractor(
            4,
            "bird",
            "excavator",
            0.5,
            60.0,
            140.0,
            ((948, 470),),
            9.0,
            (0.8, 0.3),
            camera=1,
            above_m=-10.0,
            circle_m=8.0,
        ),
        Distractor(
            5,
            "bird",
            "truck",
            0.55,
            300.0,
            140.0,
            ((930, 461),),
            8.0,
            (0.8, 0.3),
            camera=1,
            above_m=1.6,
            circle_m=10.0,
        ),
        # a shower: rain streaks over the lens and a droplet sliding down it (per tower)
        Distractor(
            6, "rain", "excavator", 0.5, 330.0, 90.0, ((640, 360),), 0.0, (30.0, 0.0), camera=0
        ),
        Distractor(
            7,
            "droplet",
            "excavator",
            0.7,
            330.0,
            90.0,
            ((900, 230), (860, 420)),
            2.0,
            (80.0, 0.0),
            camera=0,
        ),
        Distractor(
            8, "rain", "excavator", 0.5, 470.0, 90.0, ((640, 360),), 0.0, (30.0, 0.0), camera=1
        ),
        Distractor(
            9,
            "droplet",
            "excavator",
            0.65,
            470.0,
            90.0,
            ((420, 60), (400, 260)),
            2.0,
            (95.0, 0.0),
            camera=1,
        ),
        # dusk: headlights along the access road, a pass each 60 s at 15 m/s
        Distractor(
            10,
            "headlight",
            "excavator",
            0.55,
            440.0,
            160.0,
            tuple(reversed(road)),
            15.0,
            (1.6, 0.7),
            pass_s=60.0,
        ),
    ]
    rng = np.random.default_rng(seed)
    out = []
    for d in base:
        dt = float(rng.uniform(-15, 15))
        jitter = 30.0 if d.on_lens else 8.0
        shift = rng.uniform(-jitter, jitter, 2)
        path = tuple((float(e + shift[0]), float(n + shift[1])) for e, n in d.path)
        if d.cls in ("car", "headlight"):
            path = d.path  # on the road
        out.append(replace(d, start_s=max(0.0, d.start_s + dt), path=path))
    return out
