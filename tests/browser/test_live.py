"""Live video in real Chromium: the camera view streams the camera's live source (a real
MJPEG server on loopback), draws each picture on the canvas, and stops when left; the
delay from capture to screen is read from the capture time burnt into the pixels."""

from __future__ import annotations

import json
import statistics
from datetime import UTC, datetime
from pathlib import Path

import cv2
import httpx
import numpy as np

from app.demo.streams import StreamServer, epoch_ms
from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import PTZ, make_site, post_frame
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
            at: c.dataset.liveCapturedAt, ptz: c.dataset.livePtz });
    }).observe(c, { attributes: true, attributeFilter: ['data-live-seq'] });
}"""


def _render() -> tuple[np.ndarray, datetime, dict[str, float]]:
    """A 1280x720 picture now at the site camera's PTZ (the server stamps it)."""
    return _PICTURE.copy(), datetime.now(UTC), PTZ


def test_live_view_in_chromium(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The view streams, the pictures advance, the burnt-in time decodes and matches the
    part's X-Captured-At, the delay to the screen is under a (loose) 5 s; leaving the tab
    ends the stream on the server."""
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

            page.click("button[data-tab=map]")  # the view is left: the fetch is aborted
            for _ in range(100):
                status = c.get(f"/api/v1/cameras/{cid}/live", headers=ADMIN).json()
                if status["viewers"] == 0:
                    break
                page.wait_for_timeout(100)
            assert status["viewers"] == 0, status
            assert errors == [], errors
            ctx.close()
    finally:
        source.stop()
