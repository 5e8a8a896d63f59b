"""Operations on real processes: waiting for PostgreSQL at start, 503 during an outage,
liveness and readiness, and refusing several workers on SQLite."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from tests.conftest import ADMIN, ROOT
from tests.servers import free_port, server_env

SQ = [[114.3, 25.8], [114.31, 25.8], [114.31, 25.81], [114.3, 25.81], [114.3, 25.8]]
MINE = {"name": "m", "licence_no": "L1", "licensed_area": {"type": "Polygon", "coordinates": [SQ]}}


class CuttableProxy:
    """A TCP forwarder on loopback to a real server; `cut` drops every connection and stops
    listening (so new ones are refused), `restore` listens again on the same port."""

    def __init__(self, target_port: int) -> None:
        self.port = free_port()
        self._target = target_port
        self._listener: socket.socket | None = None
        self._socks: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def restore(self) -> None:
        """Listen (again) and forward."""
        srv = socket.socket()
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", self.port))
        srv.listen(64)
        srv.settimeout(0.1)
        self._listener, self._stop = srv, threading.Event()
        self._thread = threading.Thread(target=self._accept, args=(srv, self._stop), daemon=True)
        self._thread.start()

    def cut(self) -> None:
        """Refuse new connections and drop the open ones."""
        self._stop.set()
        if self._thread:
            self._thread.join(5)
        if self._listener:
            self._listener.close()
        with self._lock:
            socks, self._socks = self._socks, []
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def _accept(self, srv: socket.socket, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                client, _ = srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            client.settimeout(None)
            try:
                upstream = socket.create_connection(("127.0.0.1", self._target))
            except OSError:
                client.close()
                continue
            with self._lock:
                self._socks += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)


@contextlib.contextmanager
def serve(env: dict[str, str], *args: str) -> Iterator[tuple[str, Callable[[], str]]]:
    """`pitwatch serve` on a free port, not waited for; yields (base URL, read the log)."""
    port = free_port()
    with tempfile.TemporaryFile(mode="w+") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(port), *args],
            env=env,
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
        )

        def read() -> str:
            log.seek(0)
            return log.read()

        try:
            yield f"http://127.0.0.1:{port}", read
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _until(check: Callable[[], bool], timeout: float, what: str, log: Callable[[], str]) -> None:
    """Wait for `check` to hold; fail with the server log if it does not in time."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with contextlib.suppress(httpx.HTTPError):
            if check():
                return
        time.sleep(0.2)
    pytest.fail(f"{what} within {timeout} s; log:\n{log()[-4000:]}")


def _status(url: str, **kw: object) -> int:
    """The status code of a GET."""
    return httpx.get(url, timeout=30, **kw).status_code  # type: ignore[arg-type]


def test_serve_exits_cleanly_when_postgres_never_answers(tmp_path: Path) -> None:
    port = free_port()  # nothing listens here
    env = server_env(
        f"postgresql+psycopg://postgres@127.0.0.1:{port}/pitwatch", tmp_path, PITWATCH_DB_WAIT_S="4"
    )
    began = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(free_port())],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    took = time.monotonic() - began
    out = r.stdout + r.stderr
    assert r.returncode == 1, out
    assert "Traceback" not in out
    lines = r.stderr.strip().splitlines()
    retries = [ln for ln in lines if f"database at 127.0.0.1:{port} not reachable, retrying" in ln]
    assert len(retries) >= 2, out
    assert "s left)" in retries[0]
    assert lines[-1].startswith(f"error: database at 127.0.0.1:{port} not reachable after 4 s")
    assert took >= 4


def test_serve_waits_for_postgres_then_answers_503_during_an_outage(
    pg_url: str, tmp_path: Path
) -> None:
    """Start with the database behind a closed proxy: serve retries, then starts when it opens.
    Cut it: API requests 503 with Retry-After, /health 200, /health/ready 503. Restore: 200."""
    proxy = CuttableProxy(5432)
    via_proxy = pg_url.replace("127.0.0.1:5432", f"127.0.0.1:{proxy.port}")
    assert via_proxy != pg_url
    env = server_env(via_proxy, tmp_path, PITWATCH_DB_WAIT_S="120")
    try:
        with serve(env) as (base, log):
            _until(lambda: "not reachable, retrying in" in log(), 60, "no retry line", log)
            proxy.restore()
            _until(lambda: _status(f"{base}/api/v1/health") == 200, 90, "no start", log)
            assert _status(f"{base}/api/v1/health/ready") == 200
            assert httpx.post(f"{base}/api/v1/mines", headers=ADMIN, json=MINE).status_code == 201

            proxy.cut()
            for _ in range(3):
                r = httpx.get(f"{base}/api/v1/mines", headers=ADMIN, timeout=60)
                assert r.status_code == 503, r.text
                assert int(r.headers["retry-after"]) >= 1
                assert "database" in r.json()["detail"]
            w = httpx.post(f"{base}/api/v1/mines", headers=ADMIN, json=MINE, timeout=60)
            assert w.status_code == 503 and "retry-after" in w.headers
            assert _status(f"{base}/api/v1/health") == 200
            ready = httpx.get(f"{base}/api/v1/health/ready", timeout=60)
            assert ready.status_code == 503 and "retry-after" in ready.headers

            proxy.restore()
            back = lambda: _status(f"{base}/api/v1/mines", headers=ADMIN) == 200  # noqa: E731
            _until(back, 60, "no recovery", log)
            assert _status(f"{base}/api/v1/health/ready") == 200
            mines = httpx.get(f"{base}/api/v1/mines", headers=ADMIN, timeout=30).json()["items"]
            assert [m["name"] for m in mines] == ["m"]
            assert "Traceback" not in log().split("PitWatch listening")[0]  # waited cleanly
    finally:
        proxy.cut()


def test_ready_is_200_when_the_database_answers(client: TestClient) -> None:
    r = client.get("/api/v1/health/ready")
    assert r.status_code == 200 and r.json()["database"] == "ok"


def test_several_workers_on_sqlite_are_refused(tmp_path: Path) -> None:
    env = server_env(f"sqlite:///{tmp_path / 'w.db'}", tmp_path)
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(free_port()), "--workers", "2"],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "PostgreSQL" in r.stderr and "--workers" in r.stderr
    assert "Traceback" not in r.stderr
