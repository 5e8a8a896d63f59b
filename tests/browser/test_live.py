"""Live video in real Chromium: the camera view streams the camera's live source (a real
MJPEG server on loopback), draws each picture on the canvas, and stops when left; the
delay from capture to the canvas is read from the capture time burnt into the pixels; boxes
are matched by capture time, the overlay follows the PTZ, a stalled source is "stale"."""

from __future__ import annotations

import json
import statistics
import threading
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import httpx
import numpy as np

from app.demo.streams import StreamServer, epoch_ms
from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import PTZ, batch, box, make_site, post_frame
from tests.servers import running_server, server_env

USER, PASSWORD = "root", "a long enough password"
_PICTURE = cv2.resize(
    np.random.default_rng(3).integers(40, 200, (90, 160, 3), dtype=np.uint8), (1280, 720)
)

# on every live picture drawn: the canvas's stamp (read from its pixels as
# app/demo/streams.read_stamp reads it), the page's clock, and the part's headers
RECORDER = """() => {
    window.__live = [];
    const c = document.getElementById('cam-canvas');
    const COLS = 24, ROWS = 3, BITS = 48;
    const stamp = () => {
        const b = c.width / 80;
        const px = c.getContext('2d').getImageData(0, 0, Math.ceil(27 * b), Math.ceil(6 * b));
        const cells = [];
        for (let i = 0; i < ROWS * COLS; i++) {
            const r = Math.floor(i / COLS), col = i % COLS;
            const x0 = Math.round((1.25 + col) * b), x1 = Math.round((1.25 + col) * b + b / 2);
            const y0 = Math.round((1.25 + r) * b), y1 = Math.round((1.25 + r) * b + b / 2);
            const v = [];
            for (let y = y0; y <= y1; y++) for (let x = x0; x <= x1; x++) {
                const k = 4 * (y * px.width + x);
                v.push(0.299 * px.data[k] + 0.587 * px.data[k + 1] + 0.114 * px.data[k + 2]);
            }
            v.sort((a, b2) => a - b2);
            cells.push(v[Math.floor(v.length / 2)] < 128 ? 1 : 0);
        }
        for (let i = 0; i < COLS; i++) {
            if (cells[BITS + i] !== 1 - (cells[i] ^ cells[COLS + i])) return null;
        }
        return cells.slice(0, BITS).reduce((n, bit) => n * 2 + bit, 0);
    };
    new MutationObserver(() => {
        const now = Date.now();
        window.__live.push({ now, stamp: stamp(), seq: Number(c.dataset.liveSeq),
            at: c.dataset.liveCapturedAt, ptz: c.dataset.livePtz, boxes: c.dataset.boxes });
    }).observe(c, { attributes: true, attributeFilter: ['data-live-seq'] });
}"""


# the source's PTZ (changed by the test) and a gate: cleared, the source stalls
_SOURCE: dict[str, dict[str, float]] = {"ptz": PTZ}
_GO = threading.Event()


def _render() -> tuple[np.ndarray, datetime, dict[str, float]]:
    """A 1280x720 picture now at the source's PTZ (the server stamps it)."""
    _GO.wait(30)
    return _PICTURE.copy(), datetime.now(UTC), _SOURCE["ptz"]


def test_live_view_in_chromium(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The view streams, the pictures advance, the burnt-in time decodes and matches the
    part's X-Captured-At, the delay to the canvas is under a (loose) 5 s; a detection
    captured at a picture's time is drawn on the pictures of its moment only; a PTZ change
    brings the overlay of the new PTZ and drops the older boxes; a stalled source is
    "stale"; leaving the tab ends the stream on the server."""
    _GO.set()
    _SOURCE["ptz"] = PTZ
    source = StreamServer(_render, fps=5.0).start()
    env = server_env(f"sqlite:///{tmp_path / 'live.db'}", tmp_path, PITWATCH_LIVE_GRACE_S="1")
    SHOTS.mkdir(parents=True, exist_ok=True)
    try:
        with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
            site = make_site(c)
            cid = site.camera_id
            post_frame(c, site, datetime.now(UTC))  # a stored frame too, as a detector sends
            r = c.put(f"/api/v1/cameras/{cid}", headers=ADMIN, json={"live_url": source.url})
            assert r.status_code == 200, r.text
            r = c.post(
                "/api/v1/users",
                headers=ADMIN,
                json={"username": USER, "role": "admin", "password": PASSWORD},
            )
            assert r.status_code == 201, r.text
            ctx = browser.new_context(viewport={"width": 1600, "height": 1000})
            page = ctx.new_page()
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            sign_in(page, base, USER, PASSWORD)
            page.evaluate(RECORDER)
            page.click("button[data-tab=camera]")
            page.select_option("#cam-select", str(cid))
            page.wait_for_function(
                "document.getElementById('cam-canvas').dataset.live === '1'", timeout=15000
            )
            assert page.get_attribute("#cam-live", "aria-pressed") == "true"
            page.wait_for_function("window.__live.length >= 15", timeout=20000)
            shown = page.evaluate("window.__live")
            seqs = [s["seq"] for s in shown]
            assert seqs == sorted(seqs) and seqs[-1] > seqs[0]
            for s in shown:
                assert s["stamp"] is not None, s  # the barcode survives JPEG and scaling
                # the picture on screen is the one the part's header names
                assert s["stamp"] == epoch_ms(datetime.fromisoformat(s["at"])), s
                assert json.loads(s["ptz"]) == PTZ, s
            delays = [s["now"] - s["stamp"] for s in shown]
            assert 0 <= statistics.median(delays) < 5000, delays  # a sanity bound only
            assert "LIVE" in page.inner_text("#cam-live-badge")
            status = c.get(f"/api/v1/cameras/{cid}/live", headers=ADMIN).json()
            assert status["viewers"] == 1 and status["running"], status
            page.screenshot(path=str(SHOTS / "camera-live.png"))

            # a detection captured 1 s after the newest picture (so pictures of its moment are
            # still to come when it reaches the page, however loaded the machine): boxes by
            # capture time
            at = page.evaluate("window.__live[window.__live.length - 1].at")
            t_det = datetime.fromisoformat(at) + timedelta(seconds=1)
            obj = {"class": "excavator", "bbox": box(site.px["inside"]), "track_id": "x-1"}
            r = c.post("/api/v1/detections", headers=ADMIN, json=batch(site, [obj], t_det))
            assert r.status_code == 201, r.text
            det = r.json()["detections"][0]["id"]
            has = (
                "JSON.parse(document.getElementById('cam-canvas').dataset.boxes || '[]')"
                f".some((b) => b.id === {det})"
            )
            page.wait_for_function(has, timeout=15000)
            drawn = [s for s in page.evaluate("window.__live") if s["boxes"]]
            with_det = [s for s in drawn if any(b["id"] == det for b in json.loads(s["boxes"]))]
            assert with_det, drawn
            for s in with_det:  # never before its capture (half a frame at 5 fps), held 2.5 s
                dt = (datetime.fromisoformat(s["at"]) - t_det).total_seconds()
                assert -0.1 <= dt <= 2.5, (dt, s)
                b = next(b for b in json.loads(s["boxes"]) if b["id"] == det)
                assert np.allclose(b["bbox"], obj["bbox"], atol=0.01), b

            # the source turns: the overlay of the new PTZ is drawn, the older box is gone
            turned = {"pan": 271.0, "tilt": -7.5, "zoom": 1.0}
            _SOURCE["ptz"] = turned
            page.wait_for_function(
                "document.getElementById('cam-canvas').dataset.liveOverlay === '271/-7.5/1'",
                timeout=15000,
            )
            canvas = page.eval_on_selector("#cam-canvas", "c => ({ ...c.dataset })")
            assert json.loads(canvas["livePtz"]) == turned, canvas
            assert json.loads(canvas["boxes"]) == [], canvas

            # the source stalls: the badge says so instead of a delay over a frozen picture
            _GO.clear()
            page.wait_for_function(
                "document.getElementById('cam-live-badge').dataset.state === 'stale'",
                timeout=5000,
            )
            assert "stale" in page.inner_text("#cam-live-badge")
            _GO.set()
            page.wait_for_function(
                "document.getElementById('cam-live-badge').dataset.state === 'live'",
                timeout=15000,
            )

            page.click("button[data-tab=map]")  # the view is left: the fetch is aborted
            for _ in range(100):
                status = c.get(f"/api/v1/cameras/{cid}/live", headers=ADMIN).json()
                if status["viewers"] == 0:
                    break
                page.wait_for_timeout(100)
            assert status["viewers"] == 0, status

            # a malformed stream is an error on the badge (and the parse stops): first a part
            # without the response's boundary, then (the retry) one declaring 30 MB
            bad = [
                b"--other\r\nContent-Type: image/jpeg\r\nContent-Length: 3\r\n\r\nabc\r\n",
                b"--b\r\nContent-Type: image/jpeg\r\nContent-Length: 30000000\r\n\r\nab",
            ]
            ct = "multipart/x-mixed-replace; boundary=b"
            page.route(
                "**/live.mjpeg",
                lambda route: route.fulfill(
                    status=200, content_type=ct, body=bad.pop(0) if bad else b""
                ),
            )
            page.click("button[data-tab=camera]")
            for why in ("(boundary)", "(Content-Length)"):
                page.wait_for_function(
                    "(w) => document.getElementById('cam-live-badge').textContent.includes(w)",
                    arg=why,
                    timeout=15000,
                )
                assert page.get_attribute("#cam-live-badge", "data-state") == "error"
            assert errors == [], errors
            ctx.close()
    finally:
        _GO.set()
        source.stop()
