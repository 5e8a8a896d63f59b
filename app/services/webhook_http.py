"""One webhook POST with a total deadline, pinned to the address that was checked.

The host is resolved once, every address is checked (unless private addresses are allowed),
and the TCP connection goes to a checked address: an `httpcore` network backend does the
connecting, so the URL keeps its host name and the Host header, TLS SNI and certificate
verification all use it. A watchdog shuts the socket down at the deadline, so a receiver
that trickles bytes (in the TLS handshake, the status line or the headers) cannot hold the
attempt past it; at most `BODY_CAP` bytes of the answer are read.
"""

from __future__ import annotations

import contextlib
import email.utils
import functools
import socket
import ssl
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from urllib.parse import urlsplit

import httpcore
import httpx

from app.services import netguard

BODY_CAP = 64 * 1024  # bytes of an answer read at most; the rest is never fetched
USER_AGENT = "PitWatch-Webhooks/1"
MAX_RETRY_AFTER_S = 86400.0


@dataclass(frozen=True)
class Outcome:
    """What one attempt got: the status code or an error, and a Retry-After header."""

    status: int | None
    error: str | None = None
    retry_after: str | None = None


class Refused(Exception):  # noqa: N818 - reads as "refused: <why>"
    """The host resolves to an address the guard refuses."""


@functools.cache
def _ssl_context() -> ssl.SSLContext:
    """httpx's verifying TLS context (certifi roots), built once."""
    return httpx.create_ssl_context()


class _Attempt(httpcore.NetworkBackend):
    """The network of one attempt: resolve once, check, connect to a checked address."""

    def __init__(self, deadline_s: float, allow_private: bool) -> None:
        self.deadline = time.monotonic() + deadline_s
        self.allow_private = allow_private
        self.expired = False
        self.peer: str | None = None  # the address being connected to, or connected
        self._watched: list[socket.socket] = []
        self._lock = threading.Lock()
        self._closed = False

    def left(self) -> float:
        """Seconds until the deadline (at least a millisecond; the watchdog does the rest)."""
        return max(0.001, self.deadline - time.monotonic())

    def connect_tcp(
        self,
        host: str,
        port: int,
        timeout: float | None = None,
        local_address: str | None = None,
        socket_options: Iterable[httpcore.SOCKET_OPTION] | None = None,
    ) -> httpcore.NetworkStream:
        """Connect to the first reachable address of `host` that passed the check."""
        try:
            addresses = netguard.resolve(host, port)
        except (OSError, UnicodeError) as exc:
            raise httpcore.ConnectError(f"{host} does not resolve: {exc}") from exc
        if not self.allow_private:
            why = netguard.why_refused(host, addresses)
            if why:
                raise Refused(why)
        error: Exception = httpcore.ConnectError(f"{host} has no address")
        for addr in addresses:
            if self.expired:
                raise httpcore.ConnectTimeout("deadline passed while connecting")
            self.peer = addr
            try:
                stream = httpcore.SyncBackend().connect_tcp(
                    addr, port, self.left(), local_address, socket_options
                )
            except (httpcore.ConnectError, httpcore.ConnectTimeout) as exc:
                error = type(exc)(f"connect to {addr} port {port}: {exc}")
                continue
            self._watch(stream.get_extra_info("socket"))
            return stream
        raise error

    def _watch(self, sock: socket.socket) -> None:
        """Keep a duplicate of the socket, so the watchdog can shut it down at any stage."""
        with self._lock:
            if self._closed:
                return
            self._watched.append(sock.dup())
            if self.expired:  # the watchdog already fired: this one is late
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)

    def abort(self) -> None:
        """The deadline: shut down every socket of the attempt (wakes any blocked call)."""
        with self._lock:
            if self._closed:
                return
            self.expired = True
            for s in self._watched:
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        """Release the duplicates; the watchdog does nothing after this."""
        with self._lock:
            self._closed = True
            for s in self._watched:
                s.close()
            self._watched.clear()


def post(
    url: str,
    body: bytes,
    headers: dict[str, str],
    deadline_s: float,
    allow_private: bool,
    ssl_context: ssl.SSLContext | None = None,
) -> Outcome:
    """POST `body` to `url`; everything (resolve, connect, TLS, answer) within the deadline."""
    parts = urlsplit(url)
    attempt = _Attempt(deadline_s, allow_private)
    watchdog = threading.Timer(deadline_s, attempt.abort)
    watchdog.daemon = True
    watchdog.start()
    target = (parts.path or "/") + (f"?{parts.query}" if parts.query else "")
    sent = [
        ("Host", parts.netloc),
        ("User-Agent", USER_AGENT),
        ("Content-Length", str(len(body))),
        *headers.items(),
    ]
    left = attempt.left()
    try:
        with (
            httpcore.ConnectionPool(
                ssl_context=ssl_context or _ssl_context(),
                network_backend=attempt,
                max_connections=1,
                max_keepalive_connections=0,
            ) as pool,
            pool.stream(
                "POST",
                httpcore.URL(
                    scheme=parts.scheme, host=parts.hostname or "", port=parts.port, target=target
                ),
                headers=sent,
                content=body,
                extensions={"timeout": {k: left for k in ("connect", "read", "write", "pool")}},
            ) as r,
        ):
            answer = Outcome(r.status, None, _header(r.headers, b"retry-after"))
            # the status is in: a huge, slow or broken body does not change it
            with contextlib.suppress(Exception):
                got = 0
                for chunk in r.iter_stream():
                    got += len(chunk)
                    if got >= BODY_CAP or attempt.expired:
                        break
            return answer
    except Refused as exc:
        return Outcome(None, f"refused: {exc}")
    except Exception as exc:  # every way a receiver can fail must end as a failed attempt
        where = f" (at {attempt.peer})" if attempt.peer else ""
        if attempt.expired or time.monotonic() >= attempt.deadline:
            return Outcome(None, f"deadline: no answer within {deadline_s:g} s{where}")
        return Outcome(None, f"{type(exc).__name__}: {exc}{where}"[:500])
    finally:
        watchdog.cancel()
        attempt.close()


def _header(headers: list[tuple[bytes, bytes]], name: bytes) -> str | None:
    """One response header's value, or None."""
    for k, v in headers:
        if k.lower() == name:
            return v.decode("latin-1")
    return None


def retry_after(value: str | None) -> float | None:
    """Seconds from a Retry-After header (delta seconds or an HTTP date)."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        return max(0.0, (when - datetime.now(UTC)).total_seconds())
