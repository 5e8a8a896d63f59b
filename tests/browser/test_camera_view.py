"""The camera view in real Chromium: switching cameras under a stream of frames never draws
one camera's boxes on another's picture, and the picture carries its capture time and PTZ."""

from __future__ import annotations

import json
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import httpx

from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import PTZ, SPOTS, box, jpeg, make_site
from tests.servers import running_server, server_env
from tests.test_spatial_api import CAL

ZONE = "Asia/Shanghai"
PTZ_B = {"pan": 266.0, "tilt": -7.0, "zoom": 1.0}
SWITCHES = 50  # A -> B -> A round trips
USER, PASSWORD = "root", "a long enough password"

# every complete picture drawn, as the page saw it at that moment
RECORDER = """() => {
    window.__draws = [];
    const canvas = document.getElementById('cam-canvas');
    new MutationObserver(() => {
        const img = document.getElementById('cam-img');
        window.__draws.push({
            selected: document.getElementById('cam-select').value,
            camera: canvas.dataset.cameraId,
            frame: canvas.dataset.frameId,
            img: img ? img.getAttribute('src') : null,
            boxes: canvas.dataset.boxes,
        });
    }).observe(canvas, { attributes: true, attributeFilter: ['data-boxes'] });
}"""

SHOWN = """() => {
    const c = document.getElementById('cam-canvas');
    const cap = document.getElementById('cam-caption');
    const img = document.getElementById('cam-img');
    return {
        camera: c.dataset.cameraId ?? null, frame: c.dataset.frameId ?? null,
        boxes: c.dataset.boxes ?? null, img: img ? img.getAttribute('src') : null,
        caption: cap && !cap.hidden ? cap.textContent : null,
        width: c.width, height: c.height,
    };
}"""

# the picture of camera `id` is drawn and no switch is under way
SETTLED = """(id) => document.getElementById('cam-canvas').dataset.cameraId === id
    && !document.getElementById('cam-view').classList.contains('cam-switching')"""


def shown_time(t: datetime) -> str:
    """A capture time as the caption prints it in the site's zone (here the browser's)."""
    local = t.astimezone(ZoneInfo(ZONE))
    return local.strftime("%Y-%m-%d %H:%M:%S") + " +08:00"


class Feed:
    """Frames and their detections posted in the background, alternating between cameras."""

    def __init__(self, base: str, cams: dict[int, dict[str, Any]], start: datetime) -> None:
        """Cameras by id with their ptz, box and JPEG; capture times from `start`."""
        self.base, self.cams, self.start = base, cams, start
        self.frames: dict[int, dict[str, datetime]] = {cid: {} for cid in cams}
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.errors: list[str] = []
        self.k = 0
        self.thread = threading.Thread(target=self.run, daemon=True)

    def post(self, c: httpx.Client, cid: int) -> None:
        """One frame of camera `cid` and one located detection on it; A's at even seconds,
        B's at odd ones, so that no two cameras share a caption time."""
        cam = self.cams[cid]
        t = self.start + timedelta(seconds=2 * self.k + cam["parity"])
        r = c.post(
            f"/api/v1/cameras/{cid}/frames",
            headers=ADMIN,
            data={"captured_at": t.isoformat(), **{k: str(v) for k, v in cam["ptz"].items()}},
            files={"file": ("f.jpg", cam["jpeg"], "image/jpeg")},
        )
        if r.status_code != 201:
            self.errors.append(r.text)
            return
        fid = r.json()["frame_id"]
        with self.lock:  # known before the browser can be told of it (camera.frame)
            self.frames[cid][fid] = t
        body = {
            "camera_id": cid,
            "captured_at": t.isoformat(),
            "ptz": cam["ptz"],
            "frame_id": fid,
            "objects": [{"class": "excavator", "bbox": cam["bbox"]}],
        }
        r = c.post("/api/v1/detections", headers=ADMIN, json=body)
        if r.status_code != 201 or r.json()["detections"][0]["status"] != "located":
            self.errors.append(r.text)

    def run(self) -> None:
        """A new frame every 200 ms until stopped."""
        ids = list(self.cams)
        with httpx.Client(base_url=self.base, timeout=60) as c:
            while not self.stop.is_set():
                t = time.monotonic()
                for cid in ids:
                    if self.stop.is_set():
                        break
                    self.post(c, cid)
                    self.stop.wait(max(0.0, 0.2 - (time.monotonic() - t)))
                    t = time.monotonic()
                self.k += 1

    def of(self, cid: int) -> dict[str, datetime]:
        """The frames of a camera posted so far: id -> capture time."""
        with self.lock:
            return dict(self.frames[cid])


def owner(feed: Feed, cams: dict[int, dict[str, Any]], frame_id: str | None) -> int | None:
    """The camera a frame belongs to."""
    return next((cid for cid in cams if frame_id in feed.of(cid)), None)


def jpeg_id(src: str | None) -> str | None:
    """The frame id of a picture's URL (/api/v1/frames/<id>.jpg)."""
    prefix = "/api/v1/frames/"
    if not src or not src.startswith(prefix) or not src.endswith(".jpg"):
        return None
    return src[len(prefix) : -len(".jpg")]


def foreign_boxes(cams: dict[int, dict[str, Any]], cid: int, boxes: str | None) -> list[Any]:
    """The boxes drawn on camera `cid`'s picture that are not at its objects' pixels."""
    want = cams[cid]["bbox"]
    drawn = json.loads(boxes or "null")
    assert isinstance(drawn, list) and drawn, f"no boxes drawn on camera {cid}: {boxes}"
    return [
        b
        for b in drawn
        if any(abs(x - y) > 1 for x, y in zip(b["bbox"], want, strict=True))
        or b["camera_id"] != cid
    ]


def test_switching_cameras_under_live_frames(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Switch Tower A -> Tower B and back 50 times while a frame arrives every 200 ms: every
    picture drawn carries only its own camera's boxes and frame, the view settles on the
    camera selected, and the caption shows that camera's capture time and PTZ."""
    env = server_env(f"sqlite:///{tmp_path / 'cam.db'}", tmp_path)
    SHOTS.mkdir(parents=True, exist_ok=True)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = make_site(c)
        a = s.camera_id
        r = c.put(f"/api/v1/cameras/{a}", headers=ADMIN, json={"name": "Tower A"})
        assert r.status_code == 200, r.text
        cam_a = r.json()
        keep = ("latitude", "longitude", "mast_height_m", "image_width", "image_height")
        r = c.post(
            "/api/v1/cameras",
            headers=ADMIN,
            json={
                "name": "Tower B",
                **{k: cam_a[k] for k in keep},
                "dem_id": cam_a["dem_id"],
                "mine_ids": cam_a["mine_ids"],
            },
        )
        assert r.status_code == 201, r.text
        b = r.json()["id"]
        r = c.post(f"/api/v1/cameras/{b}/calibrations", headers=ADMIN, json=CAL)
        assert r.status_code == 201, r.text
        far = c.post(
            f"/api/v1/cameras/{b}/project",
            headers=ADMIN,
            json={"ptz": PTZ_B, "points": [list(SPOTS["far"])]},
        ).json()["results"][0]
        assert far["in_frame"] and far["visible"], far
        cams: dict[int, dict[str, Any]] = {
            a: {"ptz": PTZ, "bbox": box(s.px["inside"], 60, 40), "parity": 0},
            b: {"ptz": PTZ_B, "bbox": box((far["u"], far["v"]), 60, 40), "parity": 1},
        }
        cams[a]["name"], cams[b]["name"] = "Tower A", "Tower B"
        cams[a]["jpeg"], cams[b]["jpeg"] = jpeg(seed=1), jpeg(seed=2)
        ba, bb = cams[a]["bbox"], cams[b]["bbox"]
        assert abs(ba[0] - bb[0]) > 200 or abs(ba[1] - bb[1]) > 200, (ba, bb)  # far apart
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": USER, "role": "admin", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        start = datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=20)
        feed = Feed(base, cams, start)
        with httpx.Client(base_url=base, timeout=60) as c2:
            for cid in cams:
                feed.post(c2, cid)
        feed.k = 1

        ctx = browser.new_context(viewport={"width": 1920, "height": 1080}, timezone_id=ZONE)
        page = ctx.new_page()
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, USER, PASSWORD)
        page.click("button[data-tab=camera]")
        page.evaluate(RECORDER)
        page.select_option("#cam-select", str(a))
        feed.thread.start()
        try:
            for _ in range(SWITCHES):
                for cid in (b, a):
                    page.select_option("#cam-select", str(cid))
                    page.wait_for_function(SETTLED, arg=str(cid), timeout=10000)
                    page.wait_for_timeout(150)  # let any stale answer land, if one could
                    got = page.evaluate(SHOWN)
                    assert got["camera"] == str(cid), got
                    assert foreign_boxes(cams, cid, got["boxes"]) == [], got
                    assert owner(feed, cams, got["frame"]) == cid, got
                    assert owner(feed, cams, jpeg_id(got["img"])) == cid, got  # its picture
                    assert jpeg_id(got["img"]) == got["frame"], got  # boxes of that very frame
                    assert (got["width"], got["height"]) == (1920, 1080), got
                    cap = got["caption"] or ""
                    assert cams[cid]["name"] in cap, got
                    assert shown_time(feed.of(cid)[got["frame"]]) in cap, got
                    p = cams[cid]["ptz"]
                    assert f"pan {p['pan']:.2f}°, tilt {p['tilt']:.2f}°" in cap, got
            # and the shown camera's picture keeps following its new frames
            was = page.evaluate(SHOWN)["frame"]
            page.wait_for_function(
                "(f) => document.getElementById('cam-canvas').dataset.frameId !== f",
                arg=was,
                timeout=5000,
            )
        finally:
            feed.stop.set()
            feed.thread.join(timeout=10)
        assert feed.errors == [], feed.errors[:3]
        assert sum(len(feed.of(cid)) for cid in cams) > 2 * SWITCHES  # frames kept coming
        draws = page.evaluate("window.__draws")
        assert len(draws) >= 2 * SWITCHES
        for d in draws:  # every complete picture ever drawn
            cid = int(d["camera"])
            assert d["selected"] == d["camera"], d  # never the camera just left
            assert foreign_boxes(cams, cid, d["boxes"]) == [], d
            assert owner(feed, cams, d["frame"]) == cid, d
            assert owner(feed, cams, jpeg_id(d["img"])) == cid, d
            assert jpeg_id(d["img"]) == d["frame"], d
        # a click on the picture is located with the camera shown (B: its object is far out)
        page.select_option("#cam-select", str(b))
        page.wait_for_function(
            f"document.getElementById('cam-canvas').dataset.cameraId === '{b}'", timeout=10000
        )
        bx = page.locator("#cam-canvas").bounding_box()
        u, v = far["u"], far["v"]
        page.mouse.click(
            bx["x"] + (u + 0.5) / 1920 * bx["width"], bx["y"] + (v + 0.5) / 1080 * bx["height"]
        )
        page.wait_for_function(
            "document.getElementById('cam-pick').textContent.includes('marked')", timeout=10000
        )
        lat, lon = (float(x) for x in page.inner_text("#cam-pick").split("→ ")[1].split(",")[:2])
        assert abs(lat - SPOTS["far"][1]) < 0.001 and abs(lon - SPOTS["far"][0]) < 0.001
        page.screenshot(path=str(SHOTS / "camera-view.png"))
        assert errors == [], errors
        ctx.close()
