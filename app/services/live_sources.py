"""Live video sources, read in the relay's thread: an MJPEG stream over HTTP (multipart/
x-mixed-replace, read with httpx; each part's `X-Captured-At` and `X-PTZ` headers kept when
the source sends them), or an RTSP stream through OpenCV's FFmpeg backend.

A source's URL may hold credentials: they are taken out of the URL (HTTP Basic, or Digest when
the camera asks for it) and never appear in an error message."""

from __future__ import annotations

import json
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
_HEAD_END = re.compile(rb"\r?\n\r?\n")
# low-latency FFmpeg reading of RTSP (OpenCV reads this once, when the first capture opens)
FFMPEG_OPTIONS = "rtsp_transport;tcp|fflags;nobuffer|flags;low_delay"


class SourceError(Exception):
    """The source cannot be read (a message without credentials)."""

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


def open_source(url: str, max_bytes: int) -> Iterator[SourcePart]:
    """The pictures of a live source until it fails (SourceError) or the caller closes it."""
    scheme = urlsplit(url).scheme.lower()
    if scheme in ("http", "https"):
        return read_mjpeg(url, max_bytes)
    if scheme in ("rtsp", "rtsps"):
        return read_capture(url)
    raise SourceError(f"unsupported live source scheme {scheme!r} (http(s) MJPEG or rtsp(s))")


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
    if not value:
        return None
    try:
        t = datetime.fromisoformat(value.strip())
    except ValueError:
        return None
    return t if t.tzinfo else t.replace(tzinfo=UTC)


def parse_ptz(value: str | None) -> dict[str, Any] | None:
    """An `X-PTZ` header: JSON {pan, tilt, zoom[, space]} with finite numbers, or None."""
    if not value:
        return None
    try:
        d = json.loads(value)
        out: dict[str, Any] = {k: float(d[k]) for k in ("pan", "tilt", "zoom")}
    except (ValueError, TypeError, KeyError):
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
        raise SourceError(
            f"not an MJPEG stream: Content-Type {content_type[:80]!r}"
            " (multipart/x-mixed-replace expected)"
        )
    return m.group(1).strip().encode("latin-1")


def parts(
    chunks: Iterator[bytes], boundary: bytes, max_bytes: int
) -> Iterator[tuple[dict[str, str], bytes]]:
    """(headers with lower-case names, body) of each part of a multipart byte stream; a part
    is cut by its Content-Length when it has one, else by the next delimiter."""
    buf = bytearray()
    # the delimiter line is "--" + boundary; a boundary that already starts with "--" is sent
    # both ways by cameras, and both end in the boundary itself
    mark = boundary if boundary.startswith(b"--") else b"--" + boundary

    def more(limit: int) -> None:
        if len(buf) > limit:
            raise SourceError(f"a part of the stream is over {limit} bytes")
        for chunk in chunks:
            if chunk:
                buf.extend(chunk)
                return
        raise SourceError("the source ended the stream")

    while True:
        i = buf.find(mark)
        while i < 0:
            more(max_bytes)
            i = buf.find(mark)
        del buf[: i + len(mark)]
        while len(buf) < 2:
            more(HEAD_MAX)
        if buf.startswith(b"--"):
            raise SourceError("the source ended the stream")
        m = _HEAD_END.search(buf)
        while m is None:
            more(HEAD_MAX)
            m = _HEAD_END.search(buf)
        lines = bytes(buf[: m.start()]).decode("latin-1").splitlines()
        del buf[: m.end()]
        headers = {}
        for line in lines:
            name, sep, value = line.partition(":")
            if sep:
                headers[name.strip().lower()] = value.strip()
        length = headers.get("content-length", "")
        if length.isdigit():
            n = int(length)
            if n > max_bytes:
                raise SourceError(f"a part of the stream is over {max_bytes} bytes")
            while len(buf) < n:
                more(max_bytes + HEAD_MAX)
            body = bytes(buf[:n])
            del buf[:n]
        else:
            k = buf.find(mark)
            while k < 0:
                more(max_bytes)
                k = buf.find(mark)
            body = bytes(buf[:k])
            del buf[:k]
            if mark is boundary and body.endswith(b"\r\n--"):  # "--" + a "--"-boundary
                body = body[:-2]
            body = body.removesuffix(b"\r\n").removesuffix(b"\n")
        yield headers, body


def _open(client: httpx.Client, url: str, creds: tuple[str, str] | None) -> httpx.Response:
    """The stream's response: Basic credentials first, Digest when the camera asks for it."""
    auth: httpx.Auth | None = httpx.BasicAuth(*creds) if creds else None
    r = client.send(client.build_request("GET", url), auth=auth, stream=True)
    challenge = r.headers.get("www-authenticate", "").lower()
    if r.status_code == 401 and creds and challenge.startswith("digest"):
        r.close()
        r = client.send(
            client.build_request("GET", url), auth=httpx.DigestAuth(*creds), stream=True
        )
    return r


def read_mjpeg(url: str, max_bytes: int) -> Iterator[SourcePart]:
    """The JPEG parts of an MJPEG-over-HTTP stream."""
    bare, creds = _split_credentials(url)
    shown = redact_url(url)
    timeout = httpx.Timeout(CONNECT_S, read=READ_S)
    try:
        with httpx.Client(timeout=timeout, follow_redirects=False) as client:
            r = _open(client, bare, creds)
            try:
                if r.status_code != 200:
                    raise SourceError(f"{shown} answered HTTP {r.status_code}")
                boundary = boundary_of(r.headers.get("content-type", ""))
                for headers, body in parts(r.iter_bytes(), boundary, max_bytes):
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
        raise SourceError(f"{shown}: no answer ({type(exc).__name__})") from None
    except httpx.HTTPError as exc:
        raise SourceError(_scrub(f"{shown}: {type(exc).__name__}: {exc}", creds)) from None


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
            raise SourceError(f"cannot open {shown}")

        def retrieve() -> np.ndarray | None:
            ok, img = cap.retrieve()
            return img if ok else None

        while True:
            if not cap.grab():
                raise SourceError(f"{shown}: the stream ended or stalled")
            yield SourcePart(None, retrieve, datetime.now(UTC), None, time.monotonic())
    finally:
        cap.release()
