"""Live video: a real MJPEG source on loopback (the demo's stream server, fed by a cheap
synthetic picture) relayed by a real `pitwatch serve` on SQLite and PostgreSQL."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import cv2
import httpx
import numpy as np
import pytest

from app.demo.streams import StreamServer, epoch_ms, read_stamp
from app.services.live_sources import parts, read_capture
from tests.conftest import ADMIN, DEMS
from tests.servers import running_server, server_env

PTZ = {"pan": 12.5, "tilt": -4.25, "zoom": 2.0}
SECRET = "s3cret-pass-word"
GRACE_S = 1.5
_TEXTURE = cv2.GaussianBlur(
    (np.random.default_rng(1).random((1080, 1920, 3)) * 255).astype(np.uint8), (0, 0), 1.5
)


def _render() -> tuple[np.ndarray, datetime, dict[str, float]]:
    """A textured full-HD picture, now, at a fixed PTZ (the stream server stamps it)."""
    return _TEXTURE.copy(), datetime.now(UTC), PTZ


@pytest.fixture(scope="module")
def source() -> Iterator[StreamServer]:
    """A 10 fps MJPEG source on loopback."""
    s = StreamServer(_render, fps=10.0).start()
    yield s
    s.stop()


class Viewer:
    """Reads an MJPEG response in a thread over a plain socket (its own HTTP and multipart
    parsing, by Content-Length): the status, the content type, and (arrival time, part
    headers, body) of every part. close() drops the connection at once."""

    def __init__(self, base: str, camera_id: int, headers: dict[str, str] = ADMIN) -> None:
        self.status: int | None = None
        self.content_type = ""
        self.parts: list[tuple[float, dict[str, str], bytes]] = []
        self.opened = threading.Event()
        self._stop = threading.Event()
        u = urlsplit(base)
        self._sock = socket.create_connection((u.hostname, u.port), timeout=10)
        self._sock.settimeout(0.2)
        auth = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
        path = f"/api/v1/cameras/{camera_id}/live.mjpeg"
        self._sock.sendall(f"GET {path} HTTP/1.1\r\nHost: {u.netloc}\r\n{auth}\r\n".encode())
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        assert self.opened.wait(15), "the live response did not start"

    def _recv(self) -> bytes | None:
        """The next bytes (b"" when none came yet), None at the end or when stopped."""
        if self._stop.is_set():
            return None
        try:
            return self._sock.recv(65536) or None
        except TimeoutError:
            return b""

    def _run(self) -> None:
        raw, body = b"", b""
        try:
            while b"\r\n\r\n" not in raw:
                got = self._recv()
                if got is None:
                    return
                raw += got
            head, raw = raw.split(b"\r\n\r\n", 1)
            lines = head.decode().split("\r\n")
            self.status = int(lines[0].split()[1])
            fields = {k.lower(): v for k, v in (x.split(": ", 1) for x in lines[1:])}
            self.content_type = fields.get("content-type", "")
            self.opened.set()
            if self.status != 200:
                return
            assert fields.get("transfer-encoding") == "chunked", fields
            while True:
                # de-chunk what has arrived, then cut the parts out of the body
                while (i := raw.find(b"\r\n")) >= 0:
                    n = int(raw[:i], 16)
                    if len(raw) < i + 2 + n + 2:
                        break
                    body += raw[i + 2 : i + 2 + n]
                    raw = raw[i + 4 + n :]
                body = self._cut(body)
                got = self._recv()
                if got is None:
                    return
                raw += got
        finally:
            self.opened.set()
            self._sock.close()

    def _cut(self, buf: bytes) -> bytes:
        """Record the whole parts at the start of buf; the rest."""
        while (end := buf.find(b"\r\n\r\n")) >= 0:
            lines = buf[:end].decode().split("\r\n")
            assert lines[0] == "--pitwatch-live", lines
            head = dict(line.split(": ", 1) for line in lines[1:])
            n = int(head["Content-Length"])
            if len(buf) < end + 4 + n + 2:
                break
            assert buf[end + 4 + n : end + 6 + n] == b"\r\n"
            self.parts.append((time.monotonic(), head, buf[end + 4 : end + 4 + n]))
            buf = buf[end + 6 + n :]
        return buf

    def pictures(self) -> list[tuple[float, dict[str, str], bytes]]:
        """The picture parts so far."""
        return [p for p in list(self.parts) if p[1]["Content-Type"] == "image/jpeg"]

    def wait(self, n: int, timeout: float = 20) -> None:
        """Until n pictures have arrived."""
        end = time.monotonic() + timeout
        while len(self.pictures()) < n and time.monotonic() < end:
            time.sleep(0.05)
        assert len(self.pictures()) >= n, (len(self.pictures()), self.parts[-1:])

    def close(self) -> None:
        """Go away (the connection is dropped at the next chunk)."""
        self._stop.set()
        self._thread.join(timeout=10)
        assert not self._thread.is_alive()


def _until(check: Any, timeout: float = 15) -> Any:
    """Poll until check() is truthy; its value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = check()
        if got:
            return got
        time.sleep(0.1)
    raise AssertionError(f"not within {timeout} s: {check()!r}")


def _cameras(c: httpx.Client, source_url: str) -> dict[str, int]:
    """Cameras on a small DEM: capped (640 px, 2 fps), thin (400 kbit/s), one with a source
    that cannot be reached (credentials in both URLs), and one with none."""
    with open(DEMS / "small_30m_utm17s.tif", "rb") as f:
        r = c.post("/api/v1/dems", headers=ADMIN, data={"name": "d"}, files={"file": ("d.tif", f)})
    assert r.status_code == 201, r.text
    dem = r.json()["id"]
    with_creds = source_url.replace("http://", f"http://viewer:{SECRET}@")
    specs: dict[str, dict[str, Any]] = {
        "capped": {"live_url": with_creds, "live_max_width": 640, "live_max_fps": 2},
        "thin": {"live_url": source_url, "live_max_width": 640, "live_max_kbps": 400},
        "gone": {"live_url": f"http://viewer:{SECRET}@127.0.0.1:9/stream.mjpg"},
        "none": {},
    }
    ids = {}
    for name, live in specs.items():
        r = c.post(
            "/api/v1/cameras",
            headers=ADMIN,
            json={
                "name": name,
                "latitude": -9.6365,
                "longitude": -78.2995,
                "mast_height_m": 20,
                "image_width": 1920,
                "image_height": 1080,
                "dem_id": dem,
                **live,
            },
        )
        assert r.status_code == 201, r.text
        assert SECRET not in r.text
        ids[name] = r.json()["id"]
    return ids


def _read_key(c: httpx.Client) -> dict[str, str]:
    """Headers of a new read-only key."""
    r = c.post("/api/v1/api-keys", headers=ADMIN, json={"name": "viewer", "scopes": ["read"]})
    assert r.status_code == 201, r.text
    return {"Authorization": f"Bearer {r.json()['key']}"}


def test_live_relay(db_url: str, tmp_path: Path, source: StreamServer) -> None:
    """Pictures with their headers and within the caps; the source opened only while
    watched and closed after the grace period; viewer limits; 404, 409; no credentials."""
    env = server_env(
        db_url,
        tmp_path,
        PITWATCH_LIVE_GRACE_S=str(GRACE_S),
        PITWATCH_MAX_LIVE_VIEWERS_PER_PRINCIPAL="2",
        PITWATCH_RUN_CHECKS="false",
        PITWATCH_RUN_WORKER="false",
    )
    with running_server(env) as base, httpx.Client(base_url=base, timeout=30) as c:
        ids = _cameras(c, source.url)
        opened = source.connections
        assert source.clients == 0  # configured, watched by nobody: never opened
        status = c.get(f"/api/v1/cameras/{ids['capped']}/live", headers=ADMIN).json()
        assert status["configured"] and not status["running"] and status["viewers"] == 0
        assert status["source"] == source.url.replace("http://", "http://***@")

        # caps: 640 px wide, about 2 of the source's 10 pictures a second
        v = Viewer(base, ids["capped"])
        assert (v.status, v.content_type.split(";")[0]) == (200, "multipart/x-mixed-replace")
        v.wait(2)
        assert source.connections == opened + 1 and source.clients == 1
        first = v.pictures()[0][0]
        time.sleep(4.0)
        got = [p for p in v.pictures() if p[0] >= first]
        assert 4 <= len(got) <= 13, len(got)  # ~9 at 2 fps; ~40 uncapped
        seqs = [int(h["X-Frame-Seq"]) for _, h, _ in got]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        for _, head, body in got:
            img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
            assert img.shape == (360, 640, 3)
            assert json.loads(head["X-PTZ"]) == PTZ  # the source's reading, native
            at = datetime.fromisoformat(head["X-Captured-At"])
            # the source's own capture time, as its picture's burnt-in stamp tells
            assert read_stamp(img) == epoch_ms(at)
            assert abs(datetime.now(UTC) - at) < timedelta(seconds=30)
        status = c.get(f"/api/v1/cameras/{ids['capped']}/live", headers=ADMIN).json()
        assert status["running"] and status["viewers"] == 1 and status["width"] == 640

        # a second viewer of the same camera shares the source; a third of the same key: 429
        v2 = Viewer(base, ids["capped"])
        v2.wait(1)
        over = Viewer(base, ids["capped"])
        assert over.status == 429
        assert source.connections == opened + 1
        reader = _read_key(c)
        other = Viewer(base, ids["capped"], reader)  # another principal may watch
        other.wait(1)
        other.close()

        # the bit-rate cap: quality lowered to its floor, then pictures dropped
        thin = Viewer(base, ids["thin"], reader)
        assert thin.status == 200
        thin.wait(2)
        start = thin.pictures()[0][0]
        time.sleep(4.0)
        pics = [p for p in thin.pictures() if p[0] > start]
        assert pics
        sent = sum(len(b) for _, _, b in pics)
        span = pics[-1][0] - start
        assert sent <= 50_000 * span + 50_000 + 20_000, (sent, span)  # 400 kbit/s + bucket
        status = c.get(f"/api/v1/cameras/{ids['thin']}/live", headers=ADMIN).json()
        assert status["quality"] == 30 and status["kbps"] <= 400 * 1.5, status
        thin.close()

        # viewers that go away are noticed; the source stays open for the grace period only
        v.close()
        v2.close()
        left = time.monotonic()  # the server notices later: its grace starts after this
        capped = f"/api/v1/cameras/{ids['capped']}/live"
        _until(lambda: c.get(capped, headers=ADMIN).json()["viewers"] == 0)
        assert source.clients >= 1  # kept open for the grace period ...
        _until(lambda: source.clients == 0, GRACE_S + 15)
        assert time.monotonic() - left >= GRACE_S  # ... not closed before its end
        status = c.get(f"/api/v1/cameras/{ids['capped']}/live", headers=ADMIN).json()
        assert not status["running"] and status["viewers"] == 0

        # a source that fails: the stream stays open and says why, without credentials
        g = Viewer(base, ids["gone"])
        assert g.status == 200
        err = _until(lambda: [p for p in g.parts if "X-Live-Error" in p[1]])[0]
        assert err[1]["Content-Type"] == "application/json"
        assert json.loads(err[2])["error"] == err[1]["X-Live-Error"]
        status = c.get(f"/api/v1/cameras/{ids['gone']}/live", headers=ADMIN).json()
        assert status["error"] and status["running"]
        g.close()
        for text in (err[1]["X-Live-Error"], err[2].decode(), json.dumps(status)):
            assert SECRET not in text and "viewer:" not in text, text

        # 404 and 409 on both endpoints; credentials nowhere in what admins can read
        for path in ("live", "live.mjpeg"):
            r = c.get(f"/api/v1/cameras/99999/{path}", headers=ADMIN)
            assert r.status_code == 404, r.text
        r = c.get(f"/api/v1/cameras/{ids['none']}/live.mjpeg", headers=ADMIN)
        assert r.status_code == 409 and "no live source" in r.json()["detail"], r.text
        r = c.get(f"/api/v1/cameras/{ids['none']}/live", headers=ADMIN)
        assert r.status_code == 200 and not r.json()["configured"]
        for path in ("/api/v1/cameras", "/api/v1/audit?limit=500"):
            r = c.get(path, headers=ADMIN)
            assert r.status_code == 200 and SECRET not in r.text, path


def test_mjpeg_parts_without_length() -> None:
    """Parts cut at the next delimiter when they carry no Content-Length, with a boundary
    that starts with "--" (sent as the RFC says), in chunks split anywhere."""
    bodies = [b"\xff\xd8one\r\n\xff\xd9", b"", b"\xff\xd8three\xff\xd9"]
    stream = b"".join(
        b"----cam\r\nContent-Type: image/jpeg\r\nX-PTZ: {}\r\n\r\n" + b + b"\r\n" for b in bodies
    )
    chunks = iter([stream[i : i + 7] for i in range(0, len(stream), 7)] + [b"----cam--\r\n"])
    got = []
    with contextlib.suppress(Exception):
        for head, body in parts(chunks, b"--cam", 1000):
            got.append((head["x-ptz"], body))
    assert got == [("{}", b) for b in bodies]


def test_capture_reader_reads_a_stream(source: StreamServer) -> None:
    """The RTSP reader (OpenCV's FFmpeg backend) reads a stream: here the HTTP MJPEG one,
    whose pictures it decodes only when asked."""
    before = source.connections
    reader = read_capture(source.url)
    try:
        part = next(reader)
        assert part.jpeg is None and part.retrieve is not None
        img = part.retrieve()
        assert img is not None and img.shape == (1080, 1920, 3)
        assert read_stamp(img) is not None
    finally:
        reader.close()
    assert source.connections == before + 1
    _until(lambda: source.clients == 0)
