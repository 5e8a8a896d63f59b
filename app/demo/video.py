"""A short video of one machine driving across the demo terrain, with its true positions,
for trying a detector client against (`pitwatch demo --write-video DIR`)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2

from app.demo.render import background, draw, look_at, view, world_for
from app.demo.scenario import CAMERAS, Machine

FPS = 10.0
# Tower A zoomed in on open ground south-west of the pit; the machine drives east at 4 m/s
CAMERA = CAMERAS[0]
TARGET = (-200.0, -200.0)
PATH = [(-250.0, -200.0), (-150.0, -200.0)]
ZOOM = 4.0
ENTER_S = 2.0


@dataclass(frozen=True)
class Written:
    """What was written."""

    video: Path
    truth: Path
    ptz: Path
    frames: int


def write_video(out_dir: Path, seconds: float = 12.0, start: datetime | None = None) -> Written:
    """Render the video (MJPG in AVI), `truth.json` (per frame: time, lon, lat, box) and
    `ptz.json` (the camera's fixed PTZ)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    world = world_for()
    p = look_at(world, CAMERA, *TARGET, ZOOM)
    v = view(world, CAMERA, p)
    bg = background(world, v)
    machine = Machine("EX-V", "excavator", PATH, 4.0, loop=True)
    t0 = start or datetime(2026, 12, 1, 8, 0, tzinfo=UTC)
    path = out_dir / "demo.avi"
    w = cv2.VideoWriter(
        str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (CAMERA.width, CAMERA.height)
    )
    if not w.isOpened():
        raise RuntimeError("OpenCV cannot write MJPG video here")
    w.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
    truth = []
    n = int(round(seconds * FPS))
    for k in range(n):
        t = k / FPS
        img = bg.copy()
        # the machine drives into view after ENTER_S: a detector first sees the bare scene
        drawn = draw(world, v, img, [(machine, *machine.at(t))]) if t >= ENTER_S else []
        w.write(img)
        truth.append(
            {
                "frame": k,
                "captured_at": (t0 + timedelta(seconds=t)).isoformat(),
                "visible": bool(drawn),
                "longitude": drawn[0].lon if drawn else None,
                "latitude": drawn[0].lat if drawn else None,
                "bbox": [round(x, 2) for x in drawn[0].bbox] if drawn else None,
            }
        )
    w.release()
    (out_dir / "truth.json").write_text(json.dumps({"fps": FPS, "frames": truth}, indent=1))
    ptz = {"pan": p.pan, "tilt": p.tilt, "zoom": p.zoom}
    (out_dir / "ptz.json").write_text(json.dumps(ptz))
    return Written(path, out_dir / "truth.json", out_dir / "ptz.json", n)
