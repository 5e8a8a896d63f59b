"""Live video: glass-to-glass delay and server CPU, source -> relay -> viewers.

Run: python3 benchmarks/live_latency.py [--runs 3] [--seconds 10] [--viewers 1,5,20]

A demo tower picture (1280x720 from the demo renderer, each copy stamped with its capture
time by app/demo/streams.py) is served on loopback at 5 fps, as an IP camera serves MJPEG; a
real `pitwatch serve` (SQLite) relays it. Per run:

- baseline: one client reads the source directly (no relay);
- relay, passthrough: camera capped at 1280 px (the source's pictures go out unchanged),
  read by N clients at once;
- relay, transcoded: camera capped at 640 px (decoded at 1/2 scale, encoded again);
- relay to one headless Chromium tab showing the camera view: from the stamp to the moment
  the picture is drawn on the canvas, the stamp read back from the canvas pixels.

Python clients (raw sockets, one thread each) take a part's delay as its arrival time minus
its X-Captured-At; every 10th part's burnt-in stamp is decoded and must equal that header.
Server CPU is the `pitwatch serve` process's user + system time over the window, per
stream-second (divided by N x seconds). Also printed, for the WebRTC comparison: the CPU
that encoding the same pictures as VP8 takes (libvpx through OpenCV's FFmpeg), which a
WebRTC relay would spend per encoded stream on top of what it needs besides.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import statistics
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import cv2
import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.demo.streams import StreamServer, epoch_ms, read_stamp
from tests.conftest import ADMIN, DEMS
from tests.servers import PIDS, cpu_seconds, running_server, server_env

USER, PASSWORD = "bench", "a long enough password"


def demo_picture() -> tuple[np.ndarray, dict[str, float]]:
    """Tower A's picture at its first preset, machines drawn, and its PTZ."""
    from app.demo.render import world_for
    from app.demo.scenario import CAMERAS, machines
    from app.demo.simulator import SimCamera, render

    world = world_for()
    cam = SimCamera(CAMERAS[0], 1)
    img, v, _, _ = render(world, cam, machines(), 8.0)  # settled at the first preset
    return img, {"pan": v.preset.pan, "tilt": v.preset.tilt, "zoom": v.preset.zoom}


class Client:
    """Reads an MJPEG response (relayed: chunked; the source: plain) in a thread and keeps
    (delay ms, part body every 10th) per picture."""

    def __init__(self, url: str, headers: dict[str, str]) -> None:
        self.delays: list[tuple[float, float]] = []  # (arrival, delay ms)
        self.samples: list[tuple[int, bytes]] = []  # (header ms, JPEG)
        self.stop = threading.Event()
        u = urlsplit(url)
        self.sock = socket.create_connection((u.hostname, u.port), timeout=10)
        self.sock.settimeout(0.5)
        extra = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
        path = u.path + (f"?{u.query}" if u.query else "")
        self.sock.sendall(f"GET {path} HTTP/1.1\r\nHost: {u.netloc}\r\n{extra}\r\n".encode())
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def recv(self) -> bytes | None:
        """Bytes that arrived (b"" if none yet), None at the end."""
        if self.stop.is_set():
            return None
        try:
            return self.sock.recv(262144) or None
        except TimeoutError:
            return b""

    def run(self) -> None:
        """Read until stopped."""
        raw, body, chunked = b"", b"", False
        while b"\r\n\r\n" not in raw:
            got = self.recv()
            if got is None:
                return
            raw += got
        head, raw = raw.split(b"\r\n\r\n", 1)
        if not head.startswith(b"HTTP/1.1 200") and not head.startswith(b"HTTP/1.0 200"):
            raise SystemExit(f"refused: {head[:200]!r}")
        chunked = b"chunked" in head.lower()
        while True:
            if chunked:
                while (i := raw.find(b"\r\n")) >= 0:
                    n = int(raw[:i], 16)
                    if len(raw) < i + 4 + n:
                        break
                    body += raw[i + 2 : i + 2 + n]
                    raw = raw[i + 4 + n :]
            else:
                body, raw = body + raw, b""
            body = self.cut(body)
            got = self.recv()
            if got is None:
                self.sock.close()
                return
            raw += got

    def cut(self, buf: bytes) -> bytes:
        """Record the whole parts at the start of buf; the rest."""
        while (end := buf.find(b"\r\n\r\n")) >= 0:
            fields = dict(
                line.split(": ", 1) for line in buf[:end].decode().split("\r\n") if ": " in line
            )
            n = int(fields["Content-Length"])
            if len(buf) < end + 4 + n:
                break
            now = time.time()
            if fields.get("Content-Type") == "image/jpeg":
                at = epoch_ms(datetime.fromisoformat(fields["X-Captured-At"]))
                self.delays.append((now, now * 1000 - at))
                if len(self.delays) % 10 == 1:
                    self.samples.append((at, buf[end + 4 : end + 4 + n]))
            buf = buf[end + 4 + n :].lstrip(b"\r\n")
        return buf

    def close(self) -> None:
        """Stop reading and drop the connection."""
        self.stop.set()
        self.thread.join(timeout=5)


def checked(clients: list[Client], t0: float, t1: float) -> list[float]:
    """The delays of the pictures that arrived between t0 and t1; every sampled picture's
    stamp must match its header."""
    for cl in clients:
        for at, jpeg in cl.samples:
            img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
            if read_stamp(img) != at:
                raise SystemExit(f"a picture's stamp {read_stamp(img)} is not its header {at}")
    return [d for cl in clients for at, d in cl.delays if t0 <= at <= t1]


def p95(xs: list[float]) -> float:
    """The 95th percentile."""
    return float(np.percentile(xs, 95))


def measure(url: str, headers: dict[str, str], n: int, seconds: float, pid: int | None) -> dict:
    """N clients for `seconds` (after a 2 s start): delays and server CPU per stream-second."""
    clients = [Client(url, headers) for _ in range(n)]
    time.sleep(2.0)
    for cl in clients:
        cl.delays.clear()
    cpu0, t0 = (cpu_seconds(pid) if pid else 0.0), time.time()
    time.sleep(seconds)
    cpu, t1 = ((cpu_seconds(pid) - cpu0) if pid else 0.0), time.time()
    for cl in clients:
        cl.stop.set()
    for cl in clients:
        cl.close()
    d = checked(clients, t0, t1)
    if not d:
        raise SystemExit(f"no pictures from {url}")
    return {
        "median": statistics.median(d),
        "p95": p95(d),
        "cpu": cpu / (n * seconds),
        "fps": len(d) / (n * (t1 - t0)),
    }


def browser_delays(base: str, cid: int, seconds: float) -> dict:
    """One Chromium tab on the camera view: stamp-to-canvas delays and server CPU."""
    from playwright.sync_api import sync_playwright

    from tests.browser.test_live import RECORDER

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if not chromium:
        sys.exit("needs chromium: apt-get install -y chromium")
    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=chromium,
            headless=True,
            args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"],
        )
        page = b.new_page(viewport={"width": 1600, "height": 1000})
        page.goto(f"{base}/")
        page.fill("input[name=username]", USER)
        page.fill("input[name=password]", PASSWORD)
        page.click("button[type=submit]")
        page.wait_for_selector("body[data-ready='1']", timeout=20000)
        page.evaluate(RECORDER)
        page.click("button[data-tab=camera]")
        page.select_option("#cam-select", str(cid))
        page.wait_for_function("window.__live.length >= 5", timeout=20000)
        page.evaluate("window.__live.length = 0")
        pid = PIDS[base]
        cpu0 = cpu_seconds(pid)
        page.wait_for_timeout(seconds * 1000)
        cpu = cpu_seconds(pid) - cpu0
        shown = page.evaluate("window.__live")
        b.close()
    bad = [s for s in shown if s["stamp"] is None]
    if bad or not shown:
        raise SystemExit(f"{len(bad)} of {len(shown)} pictures on the canvas did not decode")
    d = [s["now"] - s["stamp"] for s in shown]
    return {
        "median": statistics.median(d),
        "p95": p95(d),
        "cpu": cpu / seconds,
        "fps": len(d) / seconds,
    }


def vp8_cost(img: np.ndarray, frames: int = 25) -> tuple[float, float]:
    """CPU ms and bytes per frame to encode the picture (shifted a little each frame) as
    VP8, as a WebRTC relay would."""
    path = Path(tempfile.mkdtemp()) / "v.webm"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"VP80"), 5, img.shape[1::-1])
    if not w.isOpened():
        return float("nan"), float("nan")
    t = time.process_time()
    for k in range(frames):
        w.write(np.roll(img, 2 * k, axis=1))
    w.release()
    return (time.process_time() - t) / frames * 1000, path.stat().st_size / frames


def setup(c: httpx.Client, url: str) -> dict[str, int]:
    """A DEM, a user, and two cameras on the source: passthrough (1280) and transcoded (640)."""
    with open(DEMS / "small_30m_utm17s.tif", "rb") as f:
        r = c.post("/api/v1/dems", headers=ADMIN, data={"name": "d"}, files={"file": ("d.tif", f)})
    r.raise_for_status()
    dem = r.json()["id"]
    ids = {}
    for name, width in (("passthrough", 1280), ("transcoded", 640)):
        r = c.post(
            "/api/v1/cameras",
            headers=ADMIN,
            json={
                "name": name,
                "latitude": -9.6365,
                "longitude": -78.2995,
                "mast_height_m": 20,
                "image_width": 1280,
                "image_height": 720,
                "dem_id": dem,
                "live_url": url,
                "live_max_width": width,
            },
        )
        r.raise_for_status()
        ids[name] = r.json()["id"]
    c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": USER, "role": "viewer", "password": PASSWORD},
    ).raise_for_status()
    return ids


def one_run(picture: np.ndarray, ptz: dict[str, float], args: Any) -> dict[str, dict]:
    """Every case once."""
    source = StreamServer(lambda: (picture.copy(), datetime.now(UTC), ptz), fps=5.0).start()
    tmp = Path(tempfile.mkdtemp())
    env = server_env(
        f"sqlite:///{tmp / 'live.db'}",
        tmp,
        PITWATCH_RUN_CHECKS="false",
        PITWATCH_RUN_WORKER="false",
        PITWATCH_LIVE_GRACE_S="0",
        PITWATCH_MAX_LIVE_VIEWERS_PER_PRINCIPAL="100",
    )
    out: dict[str, dict] = {}
    try:
        with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
            ids = setup(c, source.url)
            pid = PIDS[base]
            cpu0 = cpu_seconds(pid)
            out["direct (baseline)"] = measure(source.url, {}, 1, args.seconds, None)
            idle = (cpu_seconds(pid) - cpu0) / (args.seconds + 2.0)  # the server, unwatched
            out["direct (baseline)"]["cpu"] = idle
            for case in ("passthrough", "transcoded"):
                url = f"{base}/api/v1/cameras/{ids[case]}/live.mjpeg"
                for n in args.viewers:
                    out[f"relay {case}, {n} viewer(s)"] = measure(url, ADMIN, n, args.seconds, pid)
            time.sleep(1.0)
            out["relay passthrough, Chromium canvas"] = browser_delays(
                base, ids["passthrough"], args.seconds
            )
    finally:
        source.stop()
    return out


def main() -> None:
    """Print the figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--viewers", default="1,5,20")
    args = ap.parse_args()
    args.viewers = [int(x) for x in args.viewers.split(",")]
    picture, ptz = demo_picture()
    size_jpeg = len(cv2.imencode(".jpg", picture, [cv2.IMWRITE_JPEG_QUALITY, 80])[1])
    print(f"picture 1280x720, JPEG q80 {size_jpeg / 1000:.0f} kB; load {os.getloadavg()}")
    runs = []
    for k in range(args.runs):
        r = one_run(picture, ptz, args)
        runs.append(r)
        print(f"run {k + 1}: " + "; ".join(f"{c} {v['median']:.0f} ms" for c, v in r.items()))
    print(
        "\n| case | delay median, ms | delay p95, ms | pictures/s per viewer |"
        " server CPU s per stream-second |"
    )
    print("|---|---|---|---|---|")
    for case in runs[0]:

        def fmt(key: str, scale: float = 1.0, digits: int = 0, case: str = case) -> str:
            xs = [r[case][key] * scale for r in runs]
            return f"{statistics.median(xs):.{digits}f} ({min(xs):.{digits}f}–{max(xs):.{digits}f})"

        cpu = fmt("cpu", 1.0, 4) + (" (server idle, per s)" if case.startswith("direct") else "")
        print(f"| {case} | {fmt('median')} | {fmt('p95')} | {fmt('fps', 1.0, 1)} | {cpu} |")
    ms, size = vp8_cost(picture)
    print(
        f"\nVP8 (libvpx through OpenCV's FFmpeg, its default settings) of the same picture:"
        f" {ms:.0f} ms CPU and"
        f" {size / 1000:.1f} kB per frame (MJPEG: {size_jpeg / 1000:.0f} kB)"
    )
    print(f"load {os.getloadavg()}")


if __name__ == "__main__":
    main()
