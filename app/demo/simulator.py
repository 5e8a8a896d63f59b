"""The camera simulator: each tower camera renders what it sees and posts frames and
detections through the public HTTP API with an ingest key, as a real detector would."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta

import cv2
import numpy as np

from app.demo.render import View, World, background, draw, view
from app.demo.scenario import CAMERAS, CameraSpec, Machine, Preset, machines
from app.detect.uplink import Item, Uplink

PAN_S = 6.0  # seconds a camera takes to slew between presets


@dataclass
class SimCamera:
    """A simulated camera and its cached preset backgrounds."""

    spec: CameraSpec
    camera_id: int
    views: dict[int, tuple[View, np.ndarray]] = field(default_factory=dict)

    def preset_index(self, t: float) -> tuple[int, float]:
        """Which preset the camera is at `t` seconds into the script (it cycles), and how
        long it has been there."""
        total = sum(p.dwell_s for p in self.spec.presets)
        s = t % total
        for i, p in enumerate(self.spec.presets):
            if s < p.dwell_s:
                return i, s
            s -= p.dwell_s
        return 0, 0.0

    def moving(self, t: float) -> Preset | None:
        """While slewing to a new preset (the first PAN_S seconds), the PTZ on the way."""
        i, since = self.preset_index(t)
        if len(self.spec.presets) < 2 or since >= PAN_S:
            return None
        a, b = self.spec.presets[i - 1], self.spec.presets[i]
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
        if on_the_way is not None:
            v = view(world, self.spec, on_the_way)
            return v, background(world, v, scale=4), True
        i, _ = self.preset_index(t)
        if i not in self.views:
            v = view(world, self.spec, self.spec.presets[i])
            self.views[i] = (v, background(world, v))
        return (*self.views[i], False)


def render(world: World, cam: SimCamera, fleet: list[Machine], t: float):  # type: ignore[no-untyped-def]
    """One frame at script time `t`: the picture, the view, the machines drawn, and
    whether the camera is slewing (a detector does not analyse a moving picture)."""
    v, bg, moving = cam.at(world, t)
    img = bg.copy()
    drawn = draw(world, v, img, [(m, *m.at(t)) for m in fleet])
    return img, v, drawn, moving


class Simulator:
    """Drives every camera: a frame every `interval_s`, detections for what it shows."""

    def __init__(
        self,
        world: World,
        camera_ids: list[int],
        uplink: Uplink,
        interval_s: float = 2.0,
        speed: float = 1.0,
    ) -> None:
        self.world = world
        self.cams = [SimCamera(s, i) for s, i in zip(CAMERAS, camera_ids, strict=True)]
        self.fleet = machines()
        self.uplink = uplink
        self.interval_s = interval_s
        self.speed = speed
        self.frames = 0

    def tick(self, t: float, when: datetime) -> None:
        """Render and post one frame per camera at script time `t`."""
        for cam in self.cams:
            img, v, drawn, moving = render(self.world, cam, self.fleet, t)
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
            p = v.preset
            self.uplink.send(
                Item(
                    cam.camera_id,
                    when.isoformat(),
                    {"pan": p.pan, "tilt": p.tilt, "zoom": p.zoom},
                    objects,
                    jpg.tobytes(),
                )
            )
            self.frames += 1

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
