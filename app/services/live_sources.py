"""Live video sources, read in the relay's thread: an MJPEG stream over HTTP (multipart/
x-mixed-replace, read with httpx; each part's `X-Captured-At` and `X-PTZ` headers kept when
the source sends them), or an RTSP stream through OpenCV's FFmpeg backend.

A source's URL may hold credentials: they are taken out of the URL (HTTP Basic, or Digest when
the camera asks for it). A source's failure is told as a fixed category (refused, timeout,
protocol error, HTTP <status>, not an MJPEG stream, part too large, encoding refused, ...):
nothing the remote sent reaches a viewer; the details go to the server's log."""

from __future__ import annotations

import json
import logging
import math
import os
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any
from urllib.parse import unquote, urlsplit, urlunsplit

import cv2
import httpx
import numpy as np

from app.db.models import redact_url

CONNECT_S = 5.0
READ_S = 10.0  # a source silent this long has failed (the relay reconnects)
HEAD_MAX = 16384  # bytes of one part's headers
PART_S = 20.0  # a part (headers and body) not whole within this long: the source has failed
HEADER_VALUE_MAX = 512  # longer X-PTZ / X-Captured-At values are ignored
_HEAD_END = re.compile(rb"\r?\n\r?\n")
# low-latency FFmpeg reading of RTSP (OpenCV reads this once, when the first capture opens)
FFMPEG_OPTIONS = "rtsp_transport;tcp|fflags;nobuffer|flags;low_delay"
_LENGTH = re.compile(r"[0-9]{1,10}")
log = logging.getLogger("pitwatch.live")


class SourceError(Exception):
    """The source cannot be read (a fixed category, nothing the source sent)."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


@dataclass(frozen=True)
class SourcePart:
    """One picture from the source: its JPEG as sent (MJPEG) or a way to decode it (RTSP,
    called only for a picture that is kept), its capture time and the PTZ it reported."""

    jpeg: bytes | None
    retrieve: Callable[[], np.ndarray | None] | None
    captured_at: datetime
    ptz: dict[str, Any] | None
    received: float  # time.monotonic() on arrival


def open_source(
    url: str,
    max_bytes: int,
    stop: Callable[[], bool] = lambda: False,
    on_open: Callable[[Callable[[], None]], None] = lambda close: None,
) -> Iterator[SourcePart]:
    """The pictures of a live source until it fails (SourceError), `stop()` is true (checked
    on every chunk read) or the caller closes it; `on_open` is given a way to close the
    source's connection from another thread."""
    scheme = urlsplit(url).scheme.lower()
    if scheme in ("http", "https"):
        return read_mjpeg(url, max_bytes, stop, on_open)
    if scheme in ("rtsp", "rtsps"):
        return read_capture(url)
    raise SourceError("unsupported scheme (http(s) MJPEG or rtsp(s))")


def _split_credentials(url: str) -> tuple[str, tuple[str, str] | None]:
    """The URL without user name and password, and those two (if any)."""
    p = urlsplit(url)
    if p.username is None and p.password is None:
        return url, None
    host = p.hostname or ""
    if ":" in host:
        host = f"[{host}]"
    if p.port:
        host = f"{host}:{p.port}"
    bare = urlunsplit((p.scheme, host, p.path, p.query, p.fragment))
    return bare, (unquote(p.username or ""), unquote(p.password or ""))


def _scrub(message: str, creds: tuple[str, str] | None) -> str:
    """A message with any credential text masked."""
    for secret in creds or ():
        if len(secret) >= 3:
            message = message.replace(secret, "***")
    return message


def parse_captured_at(value: str | None) -> datetime | None:
    """An `X-Captured-At` header (ISO 8601; UTC when it names no zone), or None."""
    if not value or len(value) > HEADER_VALUE_MAX:
        return None
    try:
        t = datetime.fromisoformat(value.strip())
    except (ValueError, TypeError, OverflowError):
        return None
    return t if t.tzinfo else t.replace(tzinfo=UTC)


def parse_ptz(value: str | None) -> dict[str, Any] | None:
    """An `X-PTZ` header: JSON {pan, tilt, zoom[, space]} with finite numbers, or None."""
    if not value or len(value) > HEADER_VALUE_MAX:
        return None
    try:
        d = json.loads(value)
        out: dict[str, Any] = {k: float(d[k]) for k in ("pan", "tilt", "zoom")}
    except (ValueError, TypeError, KeyError, IndexError, OverflowError, RecursionError):
        return None
    if not all(math.isfinite(v) for v in out.values()):
        return None
    if isinstance(d.get("space"), str):
        out["space"] = d["space"]
    return out


def boundary_of(content_type: str) -> bytes:
    """The multipart boundary of a Content-Type (SourceError when it is not multipart)."""
    m = re.search(r'boundary="?([^";,]+)"?', content_type, re.IGNORECASE)
    if not content_type.lower().startswith("multipart/") or not m:
        log.info("live: not an MJPEG stream: Content-Type %r", content_type[:200])
        raise SourceError("not an MJPEG stream")
    return m.group(1).strip().encode("latin-1", "replace")


def parts(
    chunks: Iterator[bytes],
    boundary: bytes,
    max_bytes: int,
    stop: Callable[[], bool] = lambda: False,
    part_s: float = PART_S,
) -> Iterator[tuple[dict[str, str], bytes]]:
    """(headers with lower-case names, body) of each part of a multipart byte stream; a part
    is cut by its Content-Length when it has one, else by the next delimiter. Ends (without
    an error) once `stop()` is true; a part not whole within `part_s` is a timeout."""
    buf = bytearray()
    # the delimiter line is "--" + boundary; a boundary that already starts with "--" is sent
    # both ways by cameras, and both end in the boundary itself
    mark = boundary if boundary.startswith(b"--") else b"--" + boundary
    began = time.monotonic()

    def more(limit: int) -> bool:
        """Append the next chunk; False when the caller is to stop."""
        for chunk in chunks:
            if stop():
                return False
            if time.monotonic() - began > part_s:
                raise SourceError("timeout")
            if chunk:
                buf.extend(chunk)
                if len(buf) > limit:
                    raise SourceError("part too large")
                return True
        raise SourceError("stream ended")

    def find(start: int, limit: int) -> int:
        """The index of the next delimiter from `start`, reading more as needed (-1: stop)."""
        i = buf.find(mark, start)
        while i < 0:
            start = max(start, len(buf) - len(mark) + 1)
            if not more(limit):
                return -1
            i = buf.find(mark, start)
        return i

    while True:
        i = find(0, max_bytes)
        if i < 0:
            return
        began = time.monotonic()
        del buf[: i + len(mark)]
        while len(buf) < 2:
            if not more(HEAD_MAX):
                return
        if buf.startswith(b"--"):
            raise SourceError("stream ended")
        m = _HEAD_END.search(buf)
        while m is None:
            start = max(0, len(buf) - 3)
            if not more(HEAD_MAX):
                return
            m = _HEAD_END.search(buf, start)
        lines = bytes(buf[: m.start()]).decode("latin-1").splitlines()
        del buf[: m.end()]
        headers = {}
        for line in lines:
            name, sep, value = line.partition(":")
            if sep:
                headers[name.strip().lower()] = value.strip()
        length = headers.get("content-length", "")
        if _LENGTH.fullmatch(length):
            n = int(length)
            if n > max_bytes:
                raise SourceError("part too large")
            while len(buf) < n:
                if not more(max_bytes + HEAD_MAX):
                    return
            body = bytes(buf[:n])
            del buf[:n]
        else:
            k = find(0, max_bytes)
            if k < 0:
                return
            body = bytes(buf[:k])
            del buf[:k]
            if mark is boundary and body.endswith(b"\r\n--"):  # "--" + a "--"-boundary
                body = body[:-2]
            body = body.removesuffix(b"\r\n").removesuffix(b"\n")
        yield headers, body


def _open(client: httpx.Client, url: str, creds: tuple[str, str] | None) -> httpx.Response:
    """The stream's response: Basic credentials first, Digest when the camera asks for it."""
    auth: httpx.Auth | None = httpx.BasicAuth(*creds) if creds else None
    headers = {"Accept-Encoding": "identity"}
    r = client.send(client.build_request("GET", url, headers=headers), auth=auth, stream=True)
    challenge = r.headers.get("www-authenticate", "").lower()
    if r.status_code == 401 and creds and challenge.startswith("digest"):
        r.close()
        r = client.send(
            client.build_request("GET", url, headers=headers),
            auth=httpx.DigestAuth(*creds),
            stream=True,
        )
    return r


def read_mjpeg(
    url: str,
    max_bytes: int,
    stop: Callable[[], bool] = lambda: False,
    on_open: Callable[[Callable[[], None]], None] = lambda close: None,
) -> Iterator[SourcePart]:
    """The JPEG parts of an MJPEG-over-HTTP stream (see open_source)."""
    bare, creds = _split_credentials(url)
    shown = redact_url(url)
    timeout = httpx.Timeout(CONNECT_S, read=READ_S)
    try:
        with httpx.Client(timeout=timeout, follow_redirects=False) as client:
            r = _open(client, bare, creds)
            on_open(r.close)
            try:
                if r.status_code != 200:
                    raise SourceError(f"HTTP {r.status_code}")
                encoding = r.headers.get("content-encoding", "identity").strip().lower()
                if encoding not in ("", "identity"):
                    log.info("live: %s sent Content-Encoding %r", shown, encoding[:80])
                    raise SourceError("encoding refused")
                boundary = boundary_of(r.headers.get("content-type", ""))
                # raw: no decoding of any kind (a compressed "bomb" is refused above)
                for headers, body in parts(r.iter_raw(), boundary, max_bytes, stop):
                    if not headers.get("content-type", "image/jpeg").lower().startswith("image/"):
                        continue
                    now = time.monotonic()
                    yield SourcePart(
                        body,
                        None,
                        parse_captured_at(headers.get("x-captured-at")) or datetime.now(UTC),
                        parse_ptz(headers.get("x-ptz")),
                        now,
                    )
            finally:
                r.close()
    except httpx.TimeoutException as exc:
        log.info("live: %s: %s", shown, type(exc).__name__)
        raise SourceError("timeout") from None
    except httpx.HTTPError as exc:
        if stop():
            return  # closed from the relay's side
        log.info("live: %s: %s", shown, _scrub(f"{type(exc).__name__}: {exc}", creds))
        if isinstance(exc, httpx.ConnectError):
            raise SourceError("refused") from None
        raise SourceError("protocol error") from None


def read_capture(url: str) -> Iterator[SourcePart]:
    """The pictures of an RTSP (or any FFmpeg-readable) stream; each is decoded only when the
    caller calls its `retrieve` (before asking for the next one)."""
    os.environ.setdefault("OPENCV_FFMPEG_CAPTURE_OPTIONS", FFMPEG_OPTIONS)
    shown = redact_url(url)
    params = [
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
        int(CONNECT_S * 1000),
        cv2.CAP_PROP_READ_TIMEOUT_MSEC,
        int(READ_S * 1000),
    ]
    cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG, params)
    try:
        if not cap.isOpened():
            log.info("live: cannot open %s", shown)
            raise SourceError("refused")

        def retrieve() -> np.ndarray | None:
            ok, img = cap.retrieve()
            return img if ok else None

        while True:
            if not cap.grab():
                raise SourceError("stream ended")
            yield SourcePart(None, retrieve, datetime.now(UTC), None, time.monotonic())
    finally:
        cap.release()
