"""A real webhook receiver on localhost that verifies every message with the
`standardwebhooks` package (not PitWatch's code) and records what it got."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from standardwebhooks.webhooks import Webhook, WebhookVerificationError

from tests.servers import free_port


class Receiver:
    """Start, stop (to play dead) and restart on the same port."""

    def __init__(self, secret: str | None = None) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}/hook"
        self.secret = secret
        self.got: list[dict[str, Any]] = []  # verified messages
        self.bad: list[str] = []  # messages that failed verification
        self.answer: Callable[[dict[str, Any]], tuple[int, dict[str, str]]] = lambda _: (200, {})
        self._server: ThreadingHTTPServer | None = None
        self._lock = threading.Lock()

    def start(self) -> Receiver:
        """Listen."""
        outer = self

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
                    "id": headers["webhook-id"],
                    "type": payload["type"],
                    "payload": payload,
                    "at": time.monotonic(),
                    "signature": headers["webhook-signature"],
                }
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
        threading.Thread(target=self._server.serve_forever, daemon=True).start()
        return self

    def stop(self) -> None:
        """Stop listening (connections are refused)."""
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
