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
from app.demo.towers import Tower
from app.detect.uplink import Item, Uplink

PAN_S = 6.0  # seconds a camera takes to slew between presets


@dataclass
class SimCamera:
    """A simulated camera and its cached preset backgrounds."""

    spec: CameraSpec
    camera_id: int
    views: dict[tuple[int, tuple[float, float, float]], tuple[View, np.ndarray]] = field(
        default_factory=dict
    )
    pose_error: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the head's true error (°)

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
        err = self.pose_error
        if on_the_way is not None:
            v = view(world, self.spec, on_the_way, pose_error=err)
            return v, background(world, v, scale=4), True
        i, _ = self.preset_index(t)
        if (i, err) not in self.views:
            v = view(world, self.spec, self.spec.presets[i], pose_error=err)
            self.views[(i, err)] = (v, background(world, v))
        return (*self.views[(i, err)], False)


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
        towers: list[Tower] | None = None,
        drift: tuple[float, float, float] = (0.0, 0.0, 0.0),
        drift_after_s: float = 0.0,
    ) -> None:
        self.world = world
        self.cams = [SimCamera(s, i) for s, i in zip(CAMERAS, camera_ids, strict=True)]
        self.towers = towers
        self.drift, self.drift_after_s = drift, drift_after_s
        self.fleet = machines()
        self.uplink = uplink
        self.interval_s = interval_s
        self.speed = speed
        self.frames = 0

    def tick(self, t: float, when: datetime) -> None:
        """Render and post one frame per camera at script time `t`; with towers, the PTZ
        posted is what the camera's head reports over ONVIF (and whether it is moving)."""
        for k, cam in enumerate(self.cams):
            if any(self.drift) and t >= self.drift_after_s:
                cam.pose_error = self.drift  # the head was knocked: it points off from now on
            img, v, drawn, moving = render(self.world, cam, self.fleet, t)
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
            ptz["moving"] = moving
            self.uplink.send(
                Item(cam.camera_id, when.isoformat(), ptz, objects, jpg.tobytes())  # type: ignore[arg-type]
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
