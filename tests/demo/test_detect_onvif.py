"""`pitwatch detect --onvif` on the demo video, with the PTZ read over ONVIF from a
simulated camera whose head is pointed at the video's view and slews away and back in the
middle: the posts carry the raw ONVIF values (space=onvif), and while the head slews or
settles only frames flagged moving are sent, never detections."""

from __future__ import annotations

import json
import math
import re
import statistics
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.demo.onvif import HeadStatus, OnvifServer, SimulatedHead
from app.demo.render import world_for
from app.demo.scenario import CAMERAS
from app.demo.site import ensure_site
from app.demo.video import CAMERA, write_video
from app.detect.run import Options, run
from app.geo.local import REFRACTION_K
from tests.conftest import ADMIN
from tests.servers import running_server, server_env

DT = 0.1  # the video's frame period: the head's clock advances one frame per GetStatus
SPEED = 1 / 6  # units/s: the default
OUT_AT, BACK_AT, AWAY = 3.0, 3.6, 0.05  # away by 0.05 units (9°) and back, 0.3 s each way
SETTLE_S = 2.0


class FrameHead(SimulatedHead):
    """A head whose time is the video's: GetStatus number k happens at k × DT; it slews away
    at OUT_AT and back at BACK_AT, and records what it reported."""

    def __init__(self, pan: float, tilt: float, zoom: float) -> None:
        self.t = 0.0
        self.calls = 0
        self.home = (pan, tilt, zoom)
        self.reported: list[HeadStatus] = []
        super().__init__(pan, tilt, zoom, clock=lambda: self.t)

    def status(self, now: float | None = None) -> HeadStatus:
        """Advance one frame, run the script, report."""
        self.t = round(self.calls * DT, 9)
        self.calls += 1
        pan, tilt, zoom = self.home
        if self.t == OUT_AT:
            self.absolute_move(pan + AWAY, tilt, zoom)
        if self.t == BACK_AT:
            self.absolute_move(pan, tilt, zoom)
        st = super().status(now)
        self.reported.append(st)
        return st


def _fields(body: bytes) -> dict[str, str]:
    """The text fields of a multipart/form-data body (parsed here, not by the uplink)."""
    pat = rb'name="([^"]+)"\r\n\r\n(.*?)\r\n--'
    return {k.decode(): v.decode() for k, v in re.findall(pat, body, re.S)}


@pytest.fixture
def posts(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, Any, int]]:
    """What the detector's uplink posts: (path, fields or JSON, HTTP status)."""
    seen: list[tuple[str, Any, int]] = []
    original = httpx.Client

    class Recording(original):  # type: ignore[misc, valid-type]
        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k, event_hooks={"response": [self._record]})

        @staticmethod
        def _record(r: httpx.Response) -> None:
            req = r.request
            if req.method != "POST" or not req.url.path.endswith(("/frames", "/detections")):
                return
            body = req.read()
            data = json.loads(body) if req.url.path.endswith("/detections") else _fields(body)
            seen.append((req.url.path, data, r.status_code))

    monkeypatch.setattr("app.detect.uplink.httpx.Client", Recording)
    return seen


def test_detect_reads_ptz_over_onvif_and_holds_detections_while_the_head_moves(
    tmp_path: Path, posts: list[tuple[str, Any, int]]
) -> None:
    vid = write_video(tmp_path / "video", seconds=10.0)
    truth = json.loads(vid.truth.read_text())["frames"]
    native = json.loads(vid.ptz.read_text())
    # the head's mapping: pan -1..1 = -180..180°, tilt -1..1 = -90..90°, zoom 0..1 = 1..30×
    raw = (native["pan"] / 180, native["tilt"] / 90, (native["zoom"] - 1) / 29)
    mapping = {
        "space": "onvif",
        "pan": {"raw_min": -1, "raw_max": 1, "min": -180, "max": 180},
        "tilt": {"raw_min": -1, "raw_max": 1, "min": -90, "max": 90},
        "zoom": {"raw_min": 0, "raw_max": 1, "min": 1, "max": 30},
    }
    head = FrameHead(*raw)
    env = server_env(f"sqlite:///{tmp_path / 'd.db'}", tmp_path)
    with (
        running_server(env) as base,
        httpx.Client(base_url=base, timeout=120, headers=ADMIN) as c,
        OnvifServer(head, "admin", "pw") as cam,
    ):
        ids = ensure_site(c, world_for())
        cam_id = ids.camera_ids[CAMERAS.index(CAMERA)]
        cal = {
            "intrinsics": {
                "model": "linear_zoom",
                "fx1": CAMERA.fx1,
                "fy1": CAMERA.fx1,
                "cx": (CAMERA.width - 1) / 2,
                "cy": (CAMERA.height - 1) / 2,
                "dist": [0, 0, 0, 0, 0],
            },
            "refraction_k": REFRACTION_K,
            "pixel_sigma_px": 1.0,
            "calibration_sigma_deg": 0.02,
            "ptz_mapping": mapping,
        }
        r = c.post(f"/api/v1/cameras/{cam_id}/calibrations", json=cal)
        assert r.status_code == 201, r.text
        key = c.post(
            "/api/v1/api-keys", headers=ADMIN, json={"name": "det", "scopes": ["ingest"]}
        ).json()["key"]
        opts = Options(
            source=str(vid.video),
            server=base,
            api_key=key,
            camera_id=cam_id,
            start=datetime.fromisoformat(truth[0]["captured_at"]),
            frame_interval_s=0.5,
            onvif_url=cam.url,
            onvif_user="admin",
            onvif_password="pw",
            settle_s=SETTLE_S,
            # this head's moves are the script's: the demo site's patrol (ensure_site stores
            # one) is not run here (tests/demo/test_detect_control.py tests the channel)
            control=False,
        )
        up = run(opts, log=lambda *a, **k: None, clock=lambda: head.t)
        stored = c.get("/api/v1/detections", params={"camera_id": cam_id, "limit": 500}).json()
    assert up.pending() == 0 and len(head.reported) == len(truth)
    k_of = {t["captured_at"]: t["frame"] for t in truth}

    def frame_no(at: str) -> int:
        return k_of[at]

    frames = [(frame_no(f["captured_at"]), f, s) for p, f, s in posts if p.endswith("/frames")]
    batches = [(frame_no(b["captured_at"]), b, s) for p, b, s in posts if "detections" in p]
    assert frames and batches
    # every post carries what the camera reported for that frame, in the ONVIF space
    for k, f, s in frames:
        rep = head.reported[k]
        assert s == 201, f
        assert f["space"] == "onvif"
        assert (float(f["pan"]), float(f["tilt"]), float(f["zoom"])) == rep[:3]
    for k, b, s in batches:
        assert s == 201, b
        assert b["ptz"]["space"] == "onvif" and b["ptz"]["moving"] is False
        assert (b["ptz"]["pan"], b["ptz"]["tilt"], b["ptz"]["zoom"]) == head.reported[k][:3]
    # the head slews from OUT_AT until BACK_AT + 0.3 s; then SETTLE_S more of stillness
    held = range(round(OUT_AT / DT), round((BACK_AT + AWAY / SPEED + SETTLE_S) / DT) - 1)
    assert not [k for k, _, _ in batches if k in held]
    in_window = [(k, f) for k, f, _ in frames if k in held]
    assert len(in_window) >= 4 and all(f["moving"] == "True" for _, f in in_window)
    # mid-slew the reading is between home and away, as the speed says (computed here)
    mid = [f for k, f in in_window if k == round(OUT_AT / DT) + 1]
    if mid:
        assert float(mid[0]["pan"]) == pytest.approx(raw[0] + SPEED * DT, abs=1e-9)
    assert any(k < held.start for k, _, _ in batches) and any(k > held.stop for k, _, _ in batches)
    # the server mapped the ONVIF values back to the video's degrees: the machine's
    # detections (box centre inside the true box; not the motion detector's ghosts where the
    # machine stood when it re-learnt the background) are located where it truly was
    by_time = {t["captured_at"]: t for t in truth}
    errs = {"before": [], "after": []}
    for d in stored["items"]:
        t = by_time[d["captured_at"].replace("Z", "+00:00")]
        x0, y0, x1, y1 = t["bbox"]
        cx, cy = (d["bbox"][0] + d["bbox"][2]) / 2, (d["bbox"][1] + d["bbox"][3]) / 2
        if d["status"] != "located" or not (x0 <= cx <= x1 and y0 <= cy <= y1):
            continue
        de = (d["longitude"] - t["longitude"]) * 111320 * math.cos(math.radians(t["latitude"]))
        err = math.hypot(de, (d["latitude"] - t["latitude"]) * 111320)
        errs["before" if t["frame"] < held.start else "after"].append(err)
    for part in errs.values():
        assert len(part) >= 8 and statistics.median(part) < 3.0, errs
