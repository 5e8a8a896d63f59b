"""A real webhook receiver on localhost that verifies every message with the
`standardwebhooks` package (not PitWatch's code) and records what it got."""

from __future__ import annotations

import json
import ssl
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from standardwebhooks.webhooks import Webhook, WebhookVerificationError

from tests.servers import free_port

Responder = Callable[["Receiver", BaseHTTPRequestHandler], None]


def trickle(interval_s: float, answer: bytes = b"HTTP/1.1 200 OK\r\n\r\n") -> Responder:
    """Answer one byte every `interval_s` seconds (a receiver that holds its caller)."""

    def respond(rec: Receiver, h: BaseHTTPRequestHandler) -> None:
        for i in range(len(answer)):
            if rec.stopped.wait(interval_s):
                return
            h.wfile.write(answer[i : i + 1])
            h.wfile.flush()

    return respond


def huge_body(total: int, chunk: int = 1 << 16) -> Responder:
    """Answer 200 with a body of `total` bytes, counting in `sent` what the caller took."""

    def respond(rec: Receiver, h: BaseHTTPRequestHandler) -> None:
        h.send_response(200)
        h.send_header("content-length", str(total))
        h.end_headers()
        block = b"x" * chunk
        try:
            while rec.sent < total and not rec.stopped.is_set():
                h.wfile.write(block)
                rec.sent += chunk
        except OSError:  # the caller hung up: what it read is what it wanted
            return

    return respond


class Receiver:
    """Start, stop (to play dead) and restart on the same port."""

    def __init__(self, secret: str | None = None, tls: ssl.SSLContext | None = None) -> None:
        self.port = free_port()
        self.tls = tls  # serve HTTPS with this server context
        self.url = f"{'https' if tls else 'http'}://127.0.0.1:{self.port}/hook"
        self.secret = secret
        self.got: list[dict[str, Any]] = []  # verified messages
        self.bad: list[str] = []  # messages that failed verification
        self.answer: Callable[[dict[str, Any]], tuple[int, dict[str, str]]] = lambda _: (200, {})
        self.respond: Responder | None = None  # answers instead of `answer` when set
        self.sent = 0  # body bytes written by a `huge_body` responder
        self.stopped = threading.Event()
        self._server: ThreadingHTTPServer | None = None
        self._lock = threading.Lock()

    def start(self) -> Receiver:
        """Listen."""
        outer = self
        self.stopped.clear()

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:
                pass

            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers.get("content-length", 0)))
                headers = {k.lower(): v for k, v in self.headers.items()}
                try:
                    payload = (
                        Webhook(outer.secret).verify(body, headers)
                        if outer.secret
                        else json.loads(body)
                    )
                except WebhookVerificationError as exc:
                    with outer._lock:
                        outer.bad.append(f"{headers.get('webhook-id')}: {exc}")
                    self.send_response(400)
                    self.end_headers()
                    return
                rec = {
                    "host": headers.get("host"),
                    "id": headers["webhook-id"],
                    "type": payload["type"],
                    "payload": payload,
                    "at": time.monotonic(),
                    "signature": headers["webhook-signature"],
                }
                if outer.respond is not None:
                    rec["answered"] = -1  # never a 2xx in accepted()
                    with outer._lock:
                        outer.got.append(rec)
                    outer.respond(outer, self)
                    return
                code, extra = outer.answer(rec)
                rec["answered"] = code
                with outer._lock:
                    outer.got.append(rec)
                self.send_response(code)
                for k, v in extra.items():
                    self.send_header(k, v)
                self.end_headers()

        self._server = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self._server.daemon_threads = True
        if self.tls:
            self._server.socket = self.tls.wrap_socket(self._server.socket, server_side=True)
        threading.Thread(target=self._server.serve_forever, daemon=True).start()
        return self

    def stop(self) -> None:
        """Stop listening (connections are refused)."""
        self.stopped.set()
        if self._server:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def accepted(self) -> list[dict[str, Any]]:
        """Messages answered with 2xx."""
        with self._lock:
            return [r for r in self.got if 200 <= r["answered"] < 300]

    def wait(self, pred: Callable[[Receiver], bool], timeout: float) -> bool:
        """Poll until pred holds."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred(self):
                return True
            time.sleep(0.05)
        return pred(self)
