"""`pitwatch detect --backend motion` on the demo's rendered video, against a real server:
located detections land within a few metres of the simulator's true positions."""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import httpx

from app.demo.render import world_for
from app.demo.scenario import CAMERAS
from app.demo.site import ensure_site
from app.demo.video import CAMERA, write_video
from tests.conftest import ADMIN
from tests.servers import running_server, server_env


def _ingest_key(c: httpx.Client) -> str:
    r = c.post("/api/v1/api-keys", headers=ADMIN, json={"name": "detector", "scopes": ["ingest"]})
    assert r.status_code == 201, r.text
    return r.json()["key"]


def test_motion_detector_on_the_demo_video_locates_the_machine(tmp_path: Path) -> None:
    vid = write_video(tmp_path / "video", seconds=10.0)
    truth = json.loads(vid.truth.read_text())["frames"]
    env = server_env(f"sqlite:///{tmp_path / 'd.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=120, headers=ADMIN) as c:
        ids = ensure_site(c, world_for())
        cam_id = ids.camera_ids[CAMERAS.index(CAMERA)]
        out = tmp_path / "results.json"
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "app.cli",
                "detect",
                str(vid.video),
                "--server",
                base,
                "--camera-id",
                str(cam_id),
                "--ptz-file",
                str(vid.ptz),
                "--start-time",
                truth[0]["captured_at"],
                "--queue-dir",
                str(tmp_path / "q"),
                "--results",
                str(out),
            ],
            env={**os.environ, "PITWATCH_API_KEY": _ingest_key(c)},
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr
        results = json.loads(out.read_text())
        stored = c.get("/api/v1/detections", params={"camera_id": cam_id, "limit": 500}).json()
    by_time = {f["captured_at"]: f for f in truth}
    located = [d for d in stored["items"] if d["status"] == "located"]
    assert len(results) == len(stored["items"]) and len(located) >= 60  # 80 frames with the machine
    errs = []
    for d in located:
        t = by_time[d["captured_at"].replace("Z", "+00:00")]
        de = (d["longitude"] - t["longitude"]) * 111320 * math.cos(math.radians(t["latitude"]))
        dn = (d["latitude"] - t["latitude"]) * 111320
        errs.append(math.hypot(de, dn))
    errs.sort()
    assert errs[len(errs) // 2] < 3.0 and errs[-1] < 8.0, errs
    # one machine, one track; nothing left in the disk queue
    assert len({d["track_id"] for d in located}) == 1
    assert not list((tmp_path / "q").glob("*.json"))


def test_per_frame_ptz_from_json_lines_is_used_and_resets_the_background(tmp_path: Path) -> None:
    """Frames 0-59 at the true PTZ, then the file says the camera panned 2°: the detector
    re-learns the background (no detections for its warm-up) and posts the new PTZ, so the
    later positions move by about 2° × range."""
    from app.detect.run import Options, parse_ptz_track, run

    vid = write_video(tmp_path / "video", seconds=10.0)
    truth = json.loads(vid.truth.read_text())["frames"]
    ptz = json.loads(vid.ptz.read_text())
    track = tmp_path / "ptz.jsonl"
    track.write_text(
        "".join(
            json.dumps({**ptz, "pan": ptz["pan"] + (2.0 if k >= 60 else 0.0)}) + "\n"
            for k in range(100)
        )
    )
    env = server_env(f"sqlite:///{tmp_path / 'd.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=120, headers=ADMIN) as c:
        ids = ensure_site(c, world_for())
        opts = Options(
            source=str(vid.video),
            server=base,
            api_key=_ingest_key(c),
            camera_id=ids.camera_ids[CAMERAS.index(CAMERA)],
            ptz_track=parse_ptz_track(str(track)),
            start=datetime.fromisoformat(truth[0]["captured_at"]),
        )
        up = run(opts, log=lambda *a, **k: None)
        assert up.pending() == 0 and up.stats.sent > 0
        stored = c.get(
            "/api/v1/detections", params={"camera_id": opts.camera_id, "limit": 500}
        ).json()["items"]
    frame_of = {datetime.fromisoformat(f["captured_at"]): f for f in truth}
    before, after, gap = [], [], []
    for d in stored:
        t = frame_of[datetime.fromisoformat(d["captured_at"])]
        k = t["frame"]
        err = math.hypot(
            (d["longitude"] - t["longitude"]) * 111320 * math.cos(math.radians(t["latitude"])),
            (d["latitude"] - t["latitude"]) * 111320,
        )
        (gap if 60 <= k < 75 else before if k < 60 else after).append(err)
    assert gap == []  # 15 frames of warm-up after the PTZ change
    assert before and statistics.median(before) < 3.0
    # 2° at about 1.5 km is about 50 m
    assert after and 35 < statistics.median(after) < 70, after
