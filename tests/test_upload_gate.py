"""Uploads: only upload routes take big bodies, after authentication, a few at a time."""

from __future__ import annotations

import contextlib
import select
import socket
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx

from app.api.limits import upload_for
from app.main import create_app
from tests.conftest import ADMIN, ADMIN_KEY, make_settings
from tests.servers import running_server, server_env

MIB = 1_048_576


def _open(base: str, head: str) -> socket.socket:
    """A raw connection that has sent these request headers (and no body yet)."""
    u = urlsplit(base)
    s = socket.create_connection((u.hostname, u.port), timeout=30)
    s.sendall(head.replace("\n", "\r\n").encode() + b"\r\n\r\n")
    return s


def _answer(s: socket.socket, timeout: float) -> bytes:
    """The bytes the server sends within `timeout` s (b"" when it says nothing): the head
    and, when it declares a length, that much body (it may come in a later packet)."""
    if not select.select([s], [], [], timeout)[0]:
        return b""
    got = s.recv(65536)
    head, _, body = got.partition(b"\r\n\r\n")
    want = next(
        (
            int(h.split(b":", 1)[1])
            for h in head.split(b"\r\n")
            if h.lower().startswith(b"content-length:")
        ),
        0,
    )
    while len(body) < want and select.select([s], [], [], timeout)[0]:
        more = s.recv(65536)
        if not more:
            break
        body += more
        got += more
    return got


def _head(path: str, length: int | None, auth: str | None = None, **extra: str) -> str:
    """A multipart POST's request head."""
    lines = [f"POST {path} HTTP/1.1", "Host: x", "Content-Type: multipart/form-data; boundary=b"]
    lines.append(
        f"Content-Length: {length}" if length is not None else "Transfer-Encoding: chunked"
    )
    if auth:
        lines.append(f"Authorization: Bearer {auth}")
    lines += [f"{k}: {v}" for k, v in extra.items()]
    return "\n".join(lines)


def test_every_multipart_route_is_a_declared_upload(tmp_path: Path) -> None:
    """The upload table matches the routes that take files (a new upload route must be
    declared, with its scope, or it gets the JSON limit)."""
    app = create_app(make_settings(f"sqlite:///{tmp_path / 'o.db'}", tmp_path))
    multipart = {
        (method.upper(), path.replace("{camera_id}", "7").replace("{dem_id}", "7"))
        for path, ops in app.openapi()["paths"].items()
        for method, op in ops.items()
        if "multipart/form-data" in op.get("requestBody", {}).get("content", {})
    }
    assert multipart, "no upload routes found"
    assert all(upload_for(m, p) for m, p in multipart), multipart
    assert upload_for("POST", "/api/v1/auth/login") is None
    assert upload_for("POST", "/api/v1/cameras/7/frames/x") is None


def test_uploads_are_refused_before_their_body_is_read(tmp_path: Path) -> None:
    """No credentials: 401, wrong scope: 403, both while the declared 15 MiB body has not
    been sent. Before, the whole body was read (and spooled) before authentication."""
    db = f"sqlite:///{tmp_path / 'g.db'}"
    with running_server(server_env(db, tmp_path)) as base, httpx.Client(base_url=base) as c:
        r = c.post("/api/v1/api-keys", headers=ADMIN, json={"name": "r", "scopes": ["read"]})
        reader = r.json()["key"]
        for path in ("/api/v1/dems", "/api/v1/mines/import", "/api/v1/cameras/1/frames"):
            s = _open(base, _head(path, 15 * MIB))
            assert _answer(s, 10).startswith(b"HTTP/1.1 401"), path
            s.close()
            s = _open(base, _head(path, 15 * MIB, reader))
            got = _answer(s, 10)
            s.close()
            assert got.startswith(b"HTTP/1.1 403") and b"scope" in got, (path, got)
        # an authenticated upload does wait for its body
        s = _open(base, _head("/api/v1/dems", 3 * MIB, ADMIN_KEY))
        assert _answer(s, 1.5) == b""
        s.close()


def test_big_bodies_on_other_routes_get_the_json_limit(tmp_path: Path) -> None:
    """A multipart label does not buy the upload limit: 190 MiB to /auth/login is a 413 at
    once by its Content-Length, and a chunked one is cut off near the JSON limit."""
    db = f"sqlite:///{tmp_path / 'j.db'}"
    with running_server(server_env(db, tmp_path)) as base:
        s = _open(base, _head("/api/v1/auth/login", 190 * MIB))
        assert _answer(s, 10).startswith(b"HTTP/1.1 413")
        s.close()
        s = _open(base, _head("/api/v1/auth/login", None))
        chunk = b"%x\r\n%s\r\n" % (65536, b"x" * 65536)
        sent, got = 0, b""
        s.setblocking(False)
        while sent < 64 * MIB and not got:
            with contextlib.suppress(BlockingIOError):
                sent += s.send(chunk)
            got = _answer(s, 0.01)
        s.close()
        assert got.startswith(b"HTTP/1.1 413"), got[:200]
        assert sent < 32 * MIB, f"the server read {sent} bytes of a body past its 1 MiB limit"


def test_concurrent_uploads_are_capped(tmp_path: Path) -> None:
    """With one upload slot, a second upload while the first trickles is a 503 with
    Retry-After; once the first ends, uploads are taken again."""
    db = f"sqlite:///{tmp_path / 'c.db'}"
    env = server_env(db, tmp_path, PITWATCH_MAX_CONCURRENT_UPLOADS="1")
    with running_server(env) as base:
        slow = _open(base, _head("/api/v1/dems", 2 * MIB, ADMIN_KEY))
        slow.sendall(b"--b\r\n")
        time.sleep(0.5)
        second = _open(base, _head("/api/v1/dems", 2 * MIB, ADMIN_KEY))
        got = _answer(second, 10)
        second.close()
        assert got.startswith(b"HTTP/1.1 503") and b"retry-after: 5" in got.lower(), got
        slow.close()
        for _ in range(50):
            third = _open(base, _head("/api/v1/dems", 100, ADMIN_KEY))
            third.sendall(b"--b--\r\n".ljust(100, b" "))
            got = _answer(third, 10)
            third.close()
            if not got.startswith(b"HTTP/1.1 503"):
                break
            time.sleep(0.1)
        assert got.startswith(b"HTTP/1.1 422"), got[:300]
