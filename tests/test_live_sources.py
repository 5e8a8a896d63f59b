"""Live video against sources that misbehave (a small HTTP server on loopback: text parts,
a trickle, gzip, garbage, a flood, a source that fails after one picture), and a viewer that
stops reading; a camera's live URL and caps changed under a running relay; the MJPEG parser's
limits. A real `pitwatch serve` on SQLite and PostgreSQL."""

from __future__ import annotations

import gzip
import json
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.services.live_caps import Caps, LiveConfig
from app.services.live_ptz import STORED_MAX_AGE_S, PtzLookup
from app.services.live_sources import (
    SourceError,
    SourcePart,
    parse_captured_at,
    parse_ptz,
    parts,
)
from tests.conftest import ADMIN, DEMS
from tests.ingest_helpers import PTZ, make_site, post_frame
from tests.servers import running_server, server_env
from tests.test_live import Viewer, _read_key, _until

GRACE_S = 1.0
WRITE_TIMEOUT_S = 2.0
BANNER = "SECRET-BANNER-4471"
BOUNDARY = b"frame"


def _jpeg(width: int, height: int, noise: bool = False) -> bytes:
    """A JPEG of a flat or noisy picture."""
    rng = np.random.default_rng(2)
    img = (rng.random((height, width, 3)) * 255).astype(np.uint8) if noise else None
    if img is None:
        img = np.full((height, width, 3), 90, np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


SMALL, BIG = _jpeg(640, 360), _jpeg(1280, 720, noise=True)


def _part(body: bytes, kind: str = "image/jpeg") -> bytes:
    """One multipart part."""
    head = f"--frame\r\nContent-Type: {kind}\r\nContent-Length: {len(body)}\r\n\r\n"
    return head.encode() + body + b"\r\n"


class Sources:
    """Misbehaving MJPEG sources on one loopback port, one per path; counts the connections
    open now (`open`) and ever (`total`) per path."""

    def __init__(self) -> None:
        self.open: Counter[str] = Counter()
        self.total: Counter[str] = Counter()
        self.lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def do_GET(self) -> None:
                mode = self.path.strip("/")
                with outer.lock:
                    outer.open[mode] += 1
                    outer.total[mode] += 1
                    first = outer.total[mode] == 1
                try:
                    getattr(outer, f"_{mode}")(self, first)
                except OSError:
                    pass  # the relay hung up
                finally:
                    with outer.lock:
                        outer.open[mode] -= 1

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def url(self, mode: str) -> str:
        """The URL of one source."""
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/{mode}"

    @staticmethod
    def _start(h: BaseHTTPRequestHandler, **extra: str) -> None:
        h.send_response(200)
        h.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
        for k, v in extra.items():
            h.send_header(k.replace("_", "-"), v)
        h.end_headers()

    def _every(self, h: BaseHTTPRequestHandler, data: Callable[[], bytes], dt: float) -> None:
        for _ in range(int(120 / dt)):
            h.wfile.write(data())
            h.wfile.flush()
            time.sleep(dt)

    def _text(self, h: BaseHTTPRequestHandler, first: bool) -> None:
        self._start(h)
        self._every(h, lambda: _part(b"hello", "text/plain"), 0.2)

    def _trickle(self, h: BaseHTTPRequestHandler, first: bool) -> None:
        self._start(h)
        self._every(h, lambda: b"x", 2.0)

    def _gzip(self, h: BaseHTTPRequestHandler, first: bool) -> None:
        self._start(h, Content_Encoding="gzip")
        h.wfile.write(gzip.compress(_part(SMALL) * 5))
        time.sleep(3)

    def _garbage(self, h: BaseHTTPRequestHandler, first: bool) -> None:
        h.wfile.write(f"{BANNER} hello there\r\n\r\n".encode())

    def _flood(self, h: BaseHTTPRequestHandler, first: bool) -> None:
        self._start(h)
        self._every(h, lambda: _part(BIG), 0.05)

    def _good(self, h: BaseHTTPRequestHandler, first: bool) -> None:
        self._start(h)
        self._every(h, lambda: _part(SMALL), 0.2)

    _good2 = _good

    def _once(self, h: BaseHTTPRequestHandler, first: bool) -> None:
        if not first:
            h.send_error(503)
            return
        self._start(h)
        h.wfile.write(_part(SMALL))
        h.wfile.flush()
        time.sleep(0.3)

    def stop(self) -> None:
        """Stop serving."""
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture()
def src() -> Iterator[Sources]:
    """The misbehaving sources (new for each test: the counts start at 0)."""
    s = Sources()
    yield s
    s.stop()


def _cameras(c: httpx.Client, src: Sources, modes: list[str]) -> dict[str, int]:
    """A camera per source, with caps that let the flood through unchanged."""
    with open(DEMS / "small_30m_utm17s.tif", "rb") as f:
        r = c.post("/api/v1/dems", headers=ADMIN, data={"name": "d"}, files={"file": ("d.tif", f)})
    assert r.status_code == 201, r.text
    ids = {}
    for mode in modes:
        body = {
            "name": mode,
            "latitude": -9.6365,
            "longitude": -78.2995,
            "mast_height_m": 20,
            "image_width": 1920,
            "image_height": 1080,
            "dem_id": r.json()["id"],
            "live_url": src.url(mode),
            "live_max_width": 3840,
            "live_max_fps": 30,
            "live_max_kbps": 100000,
        }
        got = c.post("/api/v1/cameras", headers=ADMIN, json=body)
        assert got.status_code == 201, got.text
        ids[mode] = got.json()["id"]
    return ids


def _errors(v: Viewer) -> list[str]:
    """The X-Live-Error texts a viewer got."""
    return [h["X-Live-Error"] for _, h, _ in list(v.parts) if "X-Live-Error" in h]


def test_misbehaving_sources(db_url: str, tmp_path: Path, src: Sources) -> None:
    """Unwatched sources close whatever they send; fixed error texts; no stale picture after
    an error; a viewer that stops reading is dropped; URL and caps changes reach the relay."""
    env = server_env(
        db_url,
        tmp_path,
        PITWATCH_LIVE_GRACE_S=str(GRACE_S),
        PITWATCH_LIVE_WRITE_TIMEOUT_S=str(WRITE_TIMEOUT_S),
        PITWATCH_RUN_CHECKS="false",
        PITWATCH_RUN_WORKER="false",
    )
    modes = ["text", "trickle", "gzip", "garbage", "once", "flood", "good"]
    with running_server(env) as base, httpx.Client(base_url=base, timeout=30) as c:
        ids = _cameras(c, src, modes)

        # sources that never pass a picture up are closed after the grace period all the same
        for mode in ("text", "trickle"):
            v = Viewer(base, ids[mode])
            _until(lambda mode=mode: src.open[mode] == 1)
            v.close()
            left = time.monotonic()
            _until(lambda mode=mode: src.open[mode] == 0, GRACE_S + 10)
            assert time.monotonic() - left >= GRACE_S

        # a compressed stream is refused; garbage is "protocol error", its text not shown
        g = Viewer(base, ids["gzip"])
        assert _until(lambda: _errors(g))[0] == "encoding refused"
        g.close()
        g = Viewer(base, ids["garbage"])
        assert _until(lambda: _errors(g))[0] == "protocol error"
        status = c.get(f"/api/v1/cameras/{ids['garbage']}/live", headers=ADMIN)
        assert status.json()["error"] == "protocol error"
        g.close()
        assert BANNER not in json.dumps([p[1] for p in g.parts]) + status.text
        assert BANNER not in b"".join(p[2] for p in g.parts).decode()
        # the source's URL: admins only
        assert status.json()["source"] == src.url("garbage")
        reader = _read_key(c)
        status = c.get(f"/api/v1/cameras/{ids['garbage']}/live", headers=reader).json()
        assert status["configured"] and status["source"] is None

        # a source that failed after one picture: a new viewer gets the error, not the picture
        o1 = Viewer(base, ids["once"])
        o1.wait(1)
        _until(lambda: _errors(o1))
        o2 = Viewer(base, ids["once"])
        _until(lambda: _errors(o2))
        time.sleep(0.5)
        assert o2.pictures() == []
        o1.close()
        o2.close()

        # a viewer that stops reading is dropped, and the source closed after the grace
        u = urlsplit(base)
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stuck.connect((u.hostname, u.port))
        path = f"/api/v1/cameras/{ids['flood']}/live.mjpeg"
        auth = "".join(f"{k}: {v}\r\n" for k, v in ADMIN.items())
        stuck.sendall(f"GET {path} HTTP/1.1\r\nHost: {u.netloc}\r\n{auth}\r\n".encode())
        flood = f"/api/v1/cameras/{ids['flood']}/live"
        _until(lambda: c.get(flood, headers=ADMIN).json()["viewers"] == 1)
        _until(lambda: c.get(flood, headers=ADMIN).json()["viewers"] == 0, 60)
        _until(lambda: src.open["flood"] == 0, GRACE_S + 10)
        stuck.close()

        # a new live URL: the old source closed, the new one read; new caps apply
        v = Viewer(base, ids["good"])
        v.wait(1)
        cam = f"/api/v1/cameras/{ids['good']}"
        r = c.put(cam, headers=ADMIN, json={"live_url": src.url("good2")})
        assert r.status_code == 200, r.text
        _until(lambda: src.open["good"] == 0 and src.open["good2"] == 1)
        assert c.put(cam, headers=ADMIN, json={"live_max_width": 320}).status_code == 200

        def narrow() -> bool:
            body = v.pictures()[-1][2]
            return cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR).shape[1] == 320

        _until(narrow)
        # no live URL: the stream ends with an error part, the source is closed
        assert c.put(cam, headers=ADMIN, json={"live_url": None}).status_code == 200
        assert _until(lambda: _errors(v))[-1] == "no live source"
        _until(lambda: src.open["good2"] == 0)
        v.close()


def test_parser_limits() -> None:
    """A stream with no delimiter is too large, however it is cut (found in linear time);
    endless headers too; odd Content-Length and header values are ignored, not errors."""
    chunks = iter([b"a" * 1024] * 5120)
    with pytest.raises(SourceError, match="part too large"):
        list(parts(chunks, BOUNDARY, 4 * 1_048_576))
    chunks = iter([b"--frame\r\n"] + [b"X-A: b\r\n"] * 5000)
    with pytest.raises(SourceError, match="part too large"):
        list(parts(chunks, BOUNDARY, 1000))
    stream = b"--frame\r\nContent-Length: \xc2\xb2\r\n\r\nbody\r\n--frame\r\n\r\nx\r\n--frame--"
    got = []
    with pytest.raises(SourceError, match="stream ended"):
        for _head, body in parts(iter([stream]), BOUNDARY, 1000):
            got.append(body)
    assert got == [b"body", b"x"]
    for value in (
        '{"pan": 1' + "0" * 400 + ', "tilt": 0, "zoom": 1}',  # float(int) overflows
        '{"pan": 1e999, "tilt": 0, "zoom": 1}',
        "[" * 400 + "]" * 400,
        "[" * 100000,
        '"pan"',
        '{"pan": [], "tilt": 0, "zoom": 1}',
    ):
        assert parse_ptz(value) is None, value
    assert parse_ptz('{"pan": 1, "tilt": 2, "zoom": 3}') == {"pan": 1, "tilt": 2, "zoom": 3}
    assert parse_captured_at("9" * 100000) is None
    assert parse_captured_at("99999-01-01") is None


def test_stored_ptz_only_when_recent(client: TestClient) -> None:
    """Without X-PTZ, the stored frame's PTZ is used only while it is recent."""
    site = make_site(client)
    factory = client.app.state.session_factory  # type: ignore[attr-defined]
    post_frame(client, site, datetime.now(UTC) - timedelta(seconds=STORED_MAX_AGE_S + 50))
    assert PtzLookup(factory, site.camera_id, 5.0).stored() is None
    post_frame(client, site, datetime.now(UTC) - timedelta(seconds=1))
    got = PtzLookup(factory, site.camera_id, 5.0).stored()
    assert got == {k: pytest.approx(v) for k, v in PTZ.items()}


def test_slow_source_passed_through() -> None:
    """A picture within the bit rate of the source's own (slower) frame rate is sent as it
    came, not encoded again: the budget is kbps / min(max_fps, the source's fps)."""
    body = BIG
    size = len(body)
    # the bit rate of one picture a second: at 5 fps each picture would be 5 times too big
    cfg = LiveConfig("http://x/", max_fps=5.0, max_width=1920, max_kbps=size * 8 // 1000 + 50)
    caps = Caps(cfg.max_kbps)
    t = time.monotonic()
    sent = []
    for k in range(6):
        part = SourcePart(body, None, datetime.now(UTC), None, t + 1.0 + k)  # 1 fps
        if caps.admit(part.received, cfg):
            got = caps.encode(part, cfg)
            assert isinstance(got, tuple)
            caps.spend(len(got[0]))
            sent.append(got[0])
    assert len(sent) >= 5 and sent[-1] == body  # unchanged bytes, at the source's rate
