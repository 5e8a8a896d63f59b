"""The camera simulator: each tower camera renders what it sees and posts frames and
detections through the public HTTP API with an ingest key, as a real detector would."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

import cv2
import numpy as np

from app.demo.distractor_draw import Shown, draw_distractors
from app.demo.distractors import MAX_POSTED, Distractor
from app.demo.render import View, World, background, draw, view
from app.demo.scenario import CAMERAS, CameraSpec, Machine, Preset, machines
from app.demo.towers import Tower
from app.detect.uplink import Item, Uplink

PAN_S = 6.0  # seconds a camera takes to slew between presets


@dataclass
class SimCamera:
    """A simulated camera and its cached preset backgrounds. It cycles through `presets` on
    script time; a "look there" move (`look`) holds it at a commanded view until
    `hold_until`, then the cycle goes on."""

    spec: CameraSpec
    camera_id: int
    views: dict[tuple[Preset, tuple[float, float, float]], tuple[View, np.ndarray]] = field(
        default_factory=dict
    )
    pose_error: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the head's true error (°)
    presets: list[Preset] = field(default_factory=list)  # the patrol (the spec's at first)
    hold: Preset | None = None  # a commanded view
    hold_from: Preset | None = None  # where it was when the command came
    hold_start: float = 0.0
    hold_until: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock)  # the tick and the streams

    def __post_init__(self) -> None:
        if not self.presets:
            self.presets = list(self.spec.presets)

    def preset_index(self, t: float) -> tuple[int, float]:
        """Which preset the camera is at `t` seconds into the script (it cycles), and how
        long it has been there."""
        total = sum(p.dwell_s for p in self.presets)
        s = t % total
        for i, p in enumerate(self.presets):
            if s < p.dwell_s:
                return i, s
            s -= p.dwell_s
        return 0, 0.0

    def holding(self, t: float) -> bool:
        """Whether a commanded view holds the camera at `t`."""
        return self.hold is not None and self.hold_start <= t < self.hold_until

    def pointing(self, t: float) -> Preset:
        """Where the camera points (or is headed) at `t`."""
        if self.holding(t):
            assert self.hold is not None
            return self.hold
        return self.presets[self.preset_index(t)[0]]

    def look(self, p: Preset, t: float, hold_s: float) -> None:
        """Turn to `p` at script time `t` and hold it for `hold_s` script seconds."""
        self.hold_from = self.moving(t) or self.pointing(t)
        self.hold, self.hold_start, self.hold_until = p, t, t + hold_s

    def moving(self, t: float) -> Preset | None:
        """While slewing to a new preset or a commanded view (the first PAN_S seconds), the
        PTZ on the way."""
        if self.holding(t):
            a, b, since = self.hold_from, self.hold, t - self.hold_start
        elif self.hold is not None and 0 <= t - self.hold_until < PAN_S:
            # back from a commanded view to the patrol
            a, b, since = self.hold, self.pointing(t), t - self.hold_until
        else:
            i, since = self.preset_index(t)
            if len(self.presets) < 2:
                return None
            a, b = self.presets[i - 1], self.presets[i]
        if since >= PAN_S or a is None or b is None:
            return None
        f = since / PAN_S
        dpan = (b.pan - a.pan + 180.0) % 360.0 - 180.0  # the short way round
        return Preset(
            (a.pan + f * dpan) % 360.0,
            a.tilt + f * (b.tilt - a.tilt),
            a.zoom + f * (b.zoom - a.zoom),
        )

    def at(self, world: World, t: float) -> tuple[View, np.ndarray, bool]:
        """The view and its rendered terrain at time `t` (rendered once per preset; at a
        coarser resolution while slewing), and whether the camera is moving."""
        on_the_way = self.moving(t)
        err = self.pose_error
        if on_the_way is not None:
            v = view(world, self.spec, on_the_way, pose_error=err)
            return v, background(world, v, scale=4), True
        p = self.pointing(t)
        key = (Preset(p.pan, p.tilt, p.zoom), err)
        with self.lock:
            got = self.views.get(key)
        if got is None:
            v = view(world, self.spec, p, pose_error=err)
            got = (v, background(world, v))
            with self.lock:
                self.views[key] = got
                # commanded views come and go: the oldest of them go first, the patrol's stay
                patrol = {Preset(q.pan, q.tilt, q.zoom) for q in self.presets}
                spare = [k for k in self.views if k[0] not in patrol and k != key]
                while len(self.views) > 16 and spare:
                    self.views.pop(spare.pop(0), None)
        return (*got, False)


def render(world: World, cam: SimCamera, fleet: list[Machine], t: float):  # type: ignore[no-untyped-def]
    """One frame at script time `t`: the picture, the view, the machines drawn, and
    whether the camera is slewing (a detector does not analyse a moving picture)."""
    img, v, drawn, _, moving = render_with(world, cam, fleet, t, [])
    return img, v, drawn, moving


def render_with(  # type: ignore[no-untyped-def]
    world: World, cam: SimCamera, fleet: list[Machine], t: float, extras: list[Distractor]
):
    """`render`, with the distractors `extras` drawn too: (picture, view, machines drawn,
    distractors shown, slewing)."""
    v, bg, moving = cam.at(world, t)
    img = bg.copy()
    drawn = draw(world, v, img, [(m, *m.at(t)) for m in fleet])
    k = CAMERAS.index(cam.spec) if cam.spec in CAMERAS else -1
    shown: list[Shown] = draw_distractors(world, v, k, img, t, extras) if extras else []
    return img, v, drawn, shown, moving


class Simulator:
    """Drives every camera: a frame every `interval_s`, detections for what it shows."""

    def __init__(
        self,
        world: World,
        camera_ids: list[int],
        uplink: Uplink,
        interval_s: float = 2.0,
        speed: float = 1.0,
        towers: list[Tower] | None = None,
        drift: tuple[float, float, float] = (0.0, 0.0, 0.0),
        drift_after_s: float = 0.0,
        distractors: list[Distractor] | None = None,
    ) -> None:
        self.world = world
        # drawn in every frame and posted as a naive NVR reports them (app/demo/distractors.py)
        self.distractors = list(distractors or [])
        self.truth: dict[str, str] = {}  # a distractor's NVR track id: what it truly is
        self.cams = [SimCamera(s, i) for s, i in zip(CAMERAS, camera_ids, strict=True)]
        self.towers = towers
        self.drift, self.drift_after_s = drift, drift_after_s
        self.fleet = machines()
        self.uplink = uplink
        self.interval_s = interval_s
        self.speed = speed
        self.frames = 0
        self.t_now = 0.0  # script time of the newest tick
        self.t_wall: datetime | None = None  # and its wall time (the live streams' clock)
        self._live = threading.Lock()

    def tick(self, t: float, when: datetime) -> None:
        """Render and post one frame per camera at script time `t`; with towers, the PTZ
        posted is what the camera's head reports over ONVIF (and whether it is moving)."""
        self.t_now = t
        self.t_wall = when
        for k, cam in enumerate(self.cams):
            if any(self.drift) and t >= self.drift_after_s:
                cam.pose_error = self.drift  # the head was knocked: it points off from now on
            img, v, drawn, shown, moving = render_with(
                self.world, cam, self.fleet, t, self.distractors
            )
            ptz: dict[str, object] = {
                "pan": v.preset.pan,
                "tilt": v.preset.tilt,
                "zoom": v.preset.zoom,
            }
            if self.towers is not None:
                tower = self.towers[k]
                if not moving:
                    tower.point(v.preset)
                ptz = tower.read()
                moving = moving or bool(ptz["moving"])
            ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 82])
            assert ok
            objects = [
                {
                    "class": d.machine.cls,
                    "confidence": 0.9,
                    "bbox": [round(x, 1) for x in d.bbox],
                    "track_id": d.machine.name,
                }
                for d in drawn
                if not moving
            ]
            for x in [] if moving else shown[:MAX_POSTED]:
                self.truth[x.track_id] = x.cls
                objects.append(
                    {
                        "class": x.reported,
                        "confidence": x.confidence,
                        "bbox": [round(c, 1) for c in x.bbox],
                        "track_id": x.track_id,
                    }
                )
            ptz["moving"] = moving
            self.uplink.send(
                Item(cam.camera_id, when.isoformat(), ptz, objects, jpg.tobytes())  # type: ignore[arg-type]
            )
            self.frames += 1

    def live_frame(self, k: int) -> tuple[np.ndarray, datetime, dict[str, float]]:
        """Camera k's picture now, for its live stream (app/demo/streams.py): rendered at the
        script time of this instant (between ticks too), with its current view and the
        machines, its capture time and its native PTZ."""
        now = datetime.now(UTC)
        t = self.t_now
        if self.t_wall is not None:
            t += (now - self.t_wall).total_seconds() * self.speed
        with self._live:  # the streams' threads render one at a time
            img, v, _, _, _ = render_with(self.world, self.cams[k], self.fleet, t, self.distractors)
        return img, now, {"pan": v.preset.pan, "tilt": v.preset.tilt, "zoom": v.preset.zoom}

    def look(self, k: int, ptz: dict[str, float], hold_s: float | None) -> None:
        """Camera k turns to a commanded native PTZ and holds it `hold_s` wall seconds (its
        patrol goes on after); None: a patrol stop, held for the usual dwell."""
        hold = (hold_s if hold_s is not None else 45.0) * self.speed
        p = Preset(float(ptz["pan"]) % 360.0, float(ptz["tilt"]), float(ptz["zoom"]))
        self.cams[k].look(p, self.t_now, hold)

    def set_patrol(self, k: int, patrol: dict[str, Any]) -> None:
        """Camera k's patrol as stored on the server (its presets, from now on); an empty or
        disabled patrol keeps the scripted one."""
        presets = [
            Preset(float(p["pan"]) % 360.0, float(p["tilt"]), float(p["zoom"]), float(p["dwell_s"]))
            for p in patrol.get("presets") or []
        ]
        cam = self.cams[k]
        cam.presets = presets if presets and patrol.get("enabled") else list(cam.spec.presets)

    def run(self, stop: threading.Event, start: datetime | None = None) -> None:
        """Tick in real time (times `speed` for the script) until `stop` is set."""
        t0 = start or datetime.now(UTC)
        k = 0
        while not stop.is_set():
            wall = k * self.interval_s
            self.tick(wall * self.speed, t0 + timedelta(seconds=wall))
            k += 1
            delay = (
                t0 + timedelta(seconds=k * self.interval_s) - datetime.now(UTC)
            ).total_seconds()
            if delay > 0:
                stop.wait(delay)


class CommandedHead:
    """Camera k of the simulator as the command channel drives it (app/detect/control.py):
    a move turns the rendered view (and, through the tick, the tower's ONVIF head)."""

    def __init__(self, sim: Simulator, k: int) -> None:
        self.sim, self.k = sim, k

    def goto(
        self, ptz: dict[str, float], raw: dict[str, float] | None, hold_s: float | None
    ) -> None:
        """Turn to the commanded native PTZ."""
        self.sim.look(self.k, ptz, hold_s)

    def position(self, timeout_s: float = 30.0) -> dict[str, Any] | None:
        """The head's reading once it has turned to the commanded view (the tower's ONVIF
        status when there are towers; after `timeout_s`, as it is)."""
        if self.sim.towers is not None:
            tower, cam = self.sim.towers[self.k], self.sim.cams[self.k]
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                st = tower.read()
                if cam.hold is not None and tower.target == cam.hold and not st["moving"]:
                    return st
                time.sleep(0.2)
            return tower.read()
        p = self.sim.cams[self.k].pointing(self.sim.t_now)
        return {"pan": p.pan, "tilt": p.tilt, "zoom": p.zoom}
