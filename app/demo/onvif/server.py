"""A simulated ONVIF PTZ camera: a real SOAP 1.2 over HTTP endpoint on loopback for one
`SimulatedHead`, answering what an ONVIF client needs to find and drive the PTZ (device
service, media GetProfiles, PTZ nodes, configurations, status and moves), with
WS-Security UsernameToken checks (PasswordDigest or PasswordText).

    head = SimulatedHead(pan=0.1, tilt=-0.2, zoom=0.0)
    with OnvifServer(head, "admin", "secret") as cam:   # cam.url = "http://127.0.0.1:PORT"
        ...
"""

from __future__ import annotations

import contextlib
import re
import socket
import threading
import xml.etree.ElementTree as ET
from datetime import UTC, datetime, timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import TracebackType
from xml.parsers import expat

from app.demo.onvif import answers as ans
from app.demo.onvif.head import Ranges, SimulatedHead
from app.demo.onvif.operations import NO_AUTH, OPERATIONS, SoapFaultError, local_name, sender
from app.demo.onvif.wsse import NonceCache, check_token

MAX_BODY = 64 * 1024
_HOST = re.compile(r"[A-Za-z0-9.\-]+(:\d+)?|\[[0-9A-Fa-f:.]+\](:\d+)?")


PATHS = {ans.DEVICE_PATH, ans.MEDIA_PATH, ans.PTZ_PATH}


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server: _HTTP
    timeout = 30  # an idle keep-alive connection is closed after this

    def log_message(self, format: str, *args: object) -> None:
        """Quiet."""

    def setup(self) -> None:
        """Track the connection so stop() can close it."""
        super().setup()
        with self.server.camera.lock:
            self.server.camera.connections.add(self.connection)

    def finish(self) -> None:
        """Forget the connection."""
        with self.server.camera.lock:
            self.server.camera.connections.discard(self.connection)
        super().finish()

    def _send(self, status: int, body: bytes = b"", close: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", "application/soap+xml; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        if close:
            self.send_header("Connection", "close")
            self.close_connection = True
        self.end_headers()
        self.wfile.write(body)

    def do_GET(self) -> None:
        """Only POST is served."""
        self._send(405, close=True)

    def do_POST(self) -> None:
        """One SOAP request."""
        if self.path.split("?", 1)[0] not in PATHS:
            self._send(404, close=True)
            return
        length = self.headers.get("Content-Length")
        if length is None or not length.isdigit():
            self._send(411, close=True)
            return
        if int(length) > MAX_BODY:
            self._send(413, close=True)  # not read: the connection is closed instead
            return
        body = self.rfile.read(int(length))
        host = self.headers.get("Host", "")
        if not _HOST.fullmatch(host):  # XAddrs name the host the client used, if sane
            host = f"{self.server.camera.host}:{self.server.camera.port}"
        try:
            out, status = self.server.camera.answer(body, f"http://{host}"), 200
        except SoapFaultError as f:
            out, status = ans.fault(f.code, f.subcodes, f.reason), f.http_status()
        except Exception as exc:  # a bug of the simulator: still a SOAP answer
            out, status = ans.fault("env:Receiver", ("ter:Action",), f"internal: {exc}"), 500
        self._send(status, out)


class _HTTP(ThreadingHTTPServer):
    daemon_threads = True
    camera: OnvifServer


def _has_dtd(body: bytes) -> bool:
    """Whether the body declares a DTD or an entity in any encoding (expat reads the
    declaration itself, so a UTF-16 body cannot hide one from a byte search)."""
    found = False

    def stop(*_: object) -> None:
        nonlocal found
        found = True
        raise ValueError("DTD")

    p = expat.ParserCreate()
    p.StartDoctypeDeclHandler = stop
    p.EntityDeclHandler = stop
    with contextlib.suppress(ValueError, expat.ExpatError):
        p.Parse(body, True)
    return found


class OnvifServer:
    """`OnvifServer(head, username, password)`: an ONVIF PTZ camera for `head` on
    http://127.0.0.1:PORT (port 0: a free one); `ranges` are the declared absolute ranges
    (default: the head's); `clock_offset_s` puts the camera's clock ahead of real UTC. Every
    request but GetSystemDateAndTime needs a UsernameToken for `username` (an empty
    `username`: no authentication at all). The port is bound at construction."""

    def __init__(
        self,
        head: SimulatedHead,
        username: str,
        password: str,
        host: str = "127.0.0.1",
        port: int = 0,
        ranges: Ranges | None = None,
        clock_offset_s: float = 0.0,
    ) -> None:
        self.head, self.username, self.password = head, username, password
        self.ranges = ranges or head.ranges
        self.clock_offset_s = clock_offset_s
        self.nonces = NonceCache()
        self.connections: set[socket.socket] = set()
        self.lock = threading.Lock()  # guards `connections` (handler threads add and remove)
        self._http = _HTTP((host, port), _Handler)
        self._http.camera = self
        self.host, self.port = host, int(self._http.server_address[1])
        self.url = f"http://{host}:{self.port}"
        self._thread: threading.Thread | None = None

    def now(self) -> datetime:
        """The camera's UTC clock."""
        return datetime.now(UTC) + timedelta(seconds=self.clock_offset_s)

    def answer(self, body: bytes, base: str) -> bytes:
        """The SOAP answer to a request body (raises SoapFaultError)."""
        if _has_dtd(body):
            raise sender("ter:WellFormed", "DTDs and entities are refused")
        try:
            root = ET.fromstring(body)  # noqa: S314 (no DTD: refused above)
        except ET.ParseError as exc:
            raise sender("ter:WellFormed", f"not well-formed: {exc}") from exc
        if root.tag != f"{{{ans.ENV}}}Envelope":
            raise SoapFaultError("env:VersionMismatch", (), "not a SOAP 1.2 envelope")
        soap_body = root.find(f"{{{ans.ENV}}}Body")
        op = None if soap_body is None else next(iter(soap_body), None)
        if op is None:
            raise sender("ter:InvalidArgVal", "an empty body")
        key = (op.tag[1:].split("}", 1)[0] if op.tag.startswith("{") else "", local_name(op))
        if key not in NO_AUTH and self.username:
            why = check_token(
                root.find(f"{{{ans.ENV}}}Header"),
                self.username,
                self.password,
                self.now(),
                self.nonces,
            )
            if why is not None:
                raise sender("ter:NotAuthorized", f"Sender not authorized: {why}")
        handler = OPERATIONS.get(key)
        if handler is None:
            why = f"{key[1]} is not supported"
            raise SoapFaultError("env:Receiver", ("ter:ActionNotSupported",), why)
        return ans.envelope(handler(self, op, base))

    def start(self) -> OnvifServer:
        """Serve in a daemon thread."""
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._http.serve_forever, name=f"onvif-{self.port}", daemon=True
            )
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close open connections."""
        if self._thread is not None:
            self._http.shutdown()
            self._thread.join(5)
            self._thread = None
        with self.lock:
            conns = list(self.connections)
        for conn in conns:
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)
        self._http.server_close()

    def __enter__(self) -> OnvifServer:
        """Start serving."""
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Stop serving."""
        self.stop()
