"""The demo's towers as live video: an MJPEG-over-HTTP server on loopback per camera, as
an IP camera serves one (`multipart/x-mixed-replace`), each part with `X-Captured-At` and
`X-PTZ` headers.

A server renders pictures only while a client is connected (one renderer shared by its
clients, ~5 a second). Each picture carries its capture time burnt in, for measuring
glass-to-glass delay from the pixels a viewer shows: a grid of 3 x 24 black (1) and white
(0) blocks in the top-left corner, each block 1/80 of the picture's width, one block from
the edges: rows 1-2 are the 48 bits of the Unix time in milliseconds (most significant
first), row 3 is each bit of row 1 XOR the bit below it in row 2, inverted (a check). Below
it the same time as text.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

Render = Callable[[], tuple[np.ndarray, datetime, dict[str, float]]]
BOUNDARY = "demoframe"
COLS, ROWS, BITS = 24, 3, 48
BLOCKS_PER_WIDTH = 80
log = logging.getLogger("pitwatch.demo")
EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def epoch_ms(t: datetime) -> int:
    """Unix time in whole milliseconds (truncated, as an ISO time to the millisecond)."""
    return (t - EPOCH) // timedelta(milliseconds=1)


def _check(bits: list[int]) -> list[int]:
    """The check row of 48 data bits."""
    return [1 - (bits[i] ^ bits[COLS + i]) for i in range(COLS)]


def burn_stamp(img: np.ndarray, t: datetime) -> None:
    """Burn the capture time into the picture (BGR, in place): blocks and text."""
    ms = epoch_ms(t)
    bits = [(ms >> (BITS - 1 - i)) & 1 for i in range(BITS)]
    cells = bits + _check(bits)
    b = img.shape[1] / BLOCKS_PER_WIDTH
    cv2.rectangle(img, (0, 0), (round((COLS + 2) * b), round((ROWS + 2) * b)), (255, 255, 255), -1)
    for i, bit in enumerate(cells):
        if bit:
            r, c = divmod(i, COLS)
            p1 = (round((1 + c) * b), round((1 + r) * b))
            p2 = (round((2 + c) * b) - 1, round((2 + r) * b) - 1)
            cv2.rectangle(img, p1, p2, (0, 0, 0), -1)
    text = t.astimezone(UTC).strftime("%H:%M:%S.") + f"{t.microsecond // 1000:03d} UTC"
    top, bottom = round((ROWS + 2) * b), round((ROWS + 4) * b)
    cv2.rectangle(img, (0, top), (round((COLS + 2) * b), bottom), (0, 0, 0), -1)
    scale = b / 22
    cv2.putText(
        img,
        text,
        (round(b), bottom - round(0.5 * b)),
        cv2.FONT_HERSHEY_SIMPLEX,
        scale,
        (255, 255, 255),
        max(1, round(b / 10)),
        cv2.LINE_AA,
    )


def read_stamp(img: np.ndarray) -> int | None:
    """The Unix milliseconds burnt into a picture (any size it was scaled to), or None
    when the blocks do not check out. Each block is read as the median of its middle."""
    gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    b = gray.shape[1] / BLOCKS_PER_WIDTH
    cells = []
    for i in range(ROWS * COLS):
        r, c = divmod(i, COLS)
        x0, y0 = (1.25 + c) * b, (1.25 + r) * b
        patch = gray[round(y0) : round(y0 + b / 2) + 1, round(x0) : round(x0 + b / 2) + 1]
        if patch.size == 0:
            return None
        cells.append(1 if float(np.median(patch)) < 128 else 0)
    bits, check = cells[:BITS], cells[BITS:]
    if _check(bits) != check:
        return None
    return int("".join(map(str, bits)), 2)


class StreamServer:
    """One camera's MJPEG stream on loopback, rendered only while someone reads it."""

    def __init__(
        self, render: Render, fps: float = 5.0, quality: int = 80, host: str = "127.0.0.1"
    ) -> None:
        self.render, self.fps, self.quality = render, fps, quality
        self.connections = 0  # clients that ever connected
        self.clients = 0  # connected now
        self.frames = 0  # pictures rendered
        self._cond = threading.Condition()
        self._latest: tuple[int, bytes] = (0, b"")
        self._stop = threading.Event()
        self._httpd = ThreadingHTTPServer((host, 0), self._handler())
        self._httpd.daemon_threads = True
        self.url = f"http://{host}:{self._httpd.server_address[1]}/stream.mjpg"
        self._threads = [
            threading.Thread(target=self._httpd.serve_forever, daemon=True, name="demo-stream"),
            threading.Thread(target=self._produce, daemon=True, name="demo-stream-render"),
        ]

    def start(self) -> StreamServer:
        """Serve (and render while watched) in background threads."""
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        """Stop serving and rendering."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._httpd.shutdown()
        self._httpd.server_close()

    def _part(self) -> bytes:
        """Render, stamp and encode one picture as a multipart part."""
        img, captured_at, ptz = self.render()
        img = np.ascontiguousarray(img)
        burn_stamp(img, captured_at)
        ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        data = jpg.tobytes()
        ms = captured_at.astimezone(UTC).isoformat(timespec="milliseconds")
        head = (
            f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(data)}\r\n"
            f"X-Captured-At: {ms}\r\nX-PTZ: {json.dumps(ptz)}\r\n\r\n"
        )
        return head.encode() + data + b"\r\n"

    def _produce(self) -> None:
        """Render at `fps` while at least one client is connected."""
        seq, due = 0, time.monotonic()
        while not self._stop.is_set():
            with self._cond:
                while self.clients == 0 and not self._stop.is_set():
                    self._cond.wait()
                    due = time.monotonic()
            if self._stop.is_set():
                return
            try:
                part = self._part()
            except Exception:  # a render that failed: the stream waits for the next one
                log.exception("demo stream: a picture could not be rendered")
                self._stop.wait(1.0)
                continue
            seq += 1
            self.frames += 1
            with self._cond:
                self._latest = (seq, part)
                self._cond.notify_all()
            due = max(due + 1.0 / self.fps, time.monotonic())
            self._stop.wait(max(0.0, due - time.monotonic()))

    def _serve(self, handler: BaseHTTPRequestHandler) -> None:
        """One client: the stream's headers, then each new picture until it goes away."""
        handler.send_response(200)
        handler.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        handler.send_header("Cache-Control", "no-cache")
        handler.end_headers()
        with self._cond:
            self.connections += 1
            self.clients += 1
            self._cond.notify_all()
            sent = self._latest[0]
        try:
            while not self._stop.is_set():
                with self._cond:
                    self._cond.wait(5 if self._latest[0] <= sent else 0)
                    seq, part = self._latest
                if seq > sent:
                    sent = seq
                    handler.wfile.write(part)
                    handler.wfile.flush()
        except (BrokenPipeError, ConnectionResetError):
            pass
        finally:
            with self._cond:
                self.clients -= 1

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        """The request handler class bound to this server."""
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                if self.path.split("?")[0] != "/stream.mjpg":
                    self.send_error(404)
                    return
                server._serve(self)

            def log_message(self, *_: object) -> None:
                pass

        return Handler


def start_streams(renders: list[Render], fps: float = 5.0) -> list[StreamServer]:
    """A started stream server per render callback."""
    servers = []
    with contextlib.ExitStack() as undo:
        for r in renders:
            s = StreamServer(r, fps).start()
            undo.callback(s.stop)
            servers.append(s)
        undo.pop_all()
    return servers
