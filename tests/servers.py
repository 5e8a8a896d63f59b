"""Real `pitwatch serve` processes for tests."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.conftest import ADMIN, ADMIN_KEY, ROOT


def demo_process(data: Path, port: int, *extra: str) -> subprocess.Popen[str]:
    """`pitwatch demo` in a subprocess (no PITWATCH_ settings inherited), output piped."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PITWATCH_")}
    cmd = [sys.executable, "-m", "app.cli", "demo", "--data-dir", str(data), "--port", str(port)]
    return subprocess.Popen(
        [*cmd, *extra],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


PIDS: dict[str, int] = {}  # base URL -> process id of the running `pitwatch serve`


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process and its threads (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    """An unused TCP port on loopback."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def server_env(db_url: str, tmp_path: Path, **extra: str) -> dict[str, str]:
    """Environment of a PitWatch process on this database."""
    return {
        **os.environ,
        "PITWATCH_DATA_DIR": str(tmp_path / "data"),
        "PITWATCH_DATABASE_URL": db_url,
        "PITWATCH_BOOTSTRAP_ADMIN_KEY": ADMIN_KEY,
        **extra,
    }


@contextlib.contextmanager
def running_server(
    env: dict[str, str], workers: int = 1, port: int | None = None, log_path: Path | None = None
) -> Iterator[str]:
    """Start `pitwatch serve` on a free port (or `port`, e.g. to restart one that was
    stopped); yields its base URL; stops it after. Its log goes to `log_path` if given."""
    port = port or free_port()
    # the log goes to a file: a pipe nobody reads would block the server once full
    with log_path.open("w+") if log_path else tempfile.TemporaryFile(mode="w+") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "app.cli",
                "serve",
                "--port",
                str(port),
                "--workers",
                str(workers),
            ],
            env=env,
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
        )
        base = f"http://127.0.0.1:{port}"
        try:
            for _ in range(200):
                try:
                    if httpx.get(f"{base}/api/v1/health", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.1)
            else:
                proc.kill()
                proc.wait()
                log.seek(0)
                pytest.fail(f"server did not start: {log.read()[-4000:]}")
            PIDS[base] = proc.pid
            yield base
        finally:
            PIDS.pop(base, None)
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


class EventReader:
    """Reads an SSE stream in a thread, recording (arrival time, type, data)."""

    def __init__(self, base: str, headers: dict[str, str] = ADMIN) -> None:
        self.events: list[tuple[float, str, dict[str, Any]]] = []
        self.connected = threading.Event()
        self._stop = threading.Event()
        self._client: httpx.Client | None = None
        self._thread = threading.Thread(target=self._run, args=(base, headers), daemon=True)
        self._thread.start()
        assert self.connected.wait(10), "the event stream did not open"

    def _run(self, base: str, headers: dict[str, str]) -> None:
        kind = None
        with httpx.stream(
            "GET", f"{base}/api/v1/events", headers=headers, timeout=httpx.Timeout(10, read=60)
        ) as r:
            for line in r.iter_lines():
                if line.startswith(": connected"):
                    self.connected.set()
                elif line.startswith("event: "):
                    kind = line[7:]
                elif line.startswith("data: ") and kind:
                    self.events.append((time.monotonic(), kind, json.loads(line[6:])))
                if self._stop.is_set():
                    return

    def wait_for(
        self, kind: str, timeout: float, **match: Any
    ) -> tuple[float, dict[str, Any]] | None:
        """The first event of this type whose data has these values, waiting up to timeout."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for at, k, d in list(self.events):
                if k == kind and all(d.get(a) == b for a, b in match.items()):
                    return at, d
            time.sleep(0.02)
        return None

    def close(self) -> None:
        """Stop reading and drop the connection."""
        self._stop.set()
        with contextlib.suppress(Exception):
            self._client.close()
        self._thread.join(timeout=5)
