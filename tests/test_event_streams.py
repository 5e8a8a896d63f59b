"""Live-event streams under load: no pooled connection held, caps, Last-Event-ID replay."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import create_engine, text

from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import Site, batch, box, make_site, t0
from tests.servers import PIDS, cpu_seconds, running_server, server_env

SPOTS = ("inside", "cross", "far", "zone")


def _key(c: httpx.Client, name: str, scopes: list[str]) -> str:
    """A new API key's secret."""
    r = c.post("/api/v1/api-keys", headers=ADMIN, json={"name": name, "scopes": scopes})
    assert r.status_code == 201, r.text
    return str(r.json()["key"])


def _bodies(site: Site, n: int, start: int, size: int = 20) -> list[dict[str, Any]]:
    """n batches of `size` located objects on 20 tracks, a second apart."""
    out = []
    for k in range(start, start + n):
        objs = [
            {
                "class": "excavator",
                "track_id": f"t{j}",
                "bbox": box(
                    (site.px[SPOTS[(k + j) % 4]][0] + j % 5, site.px[SPOTS[(k + j) % 4]][1])
                ),
            }
            for j in range(size)
        ]
        out.append(batch(site, objs, t0() + timedelta(seconds=k)))
    return out


def _ingest(c: httpx.Client, bodies: list[dict[str, Any]]) -> tuple[float, float, int]:
    """Post the batches one after another: objects per second, server CPU milliseconds
    per object, and detections located."""
    located = 0
    pid = PIDS[str(c.base_url).rstrip("/")]
    cpu, start = cpu_seconds(pid), time.perf_counter()
    for b in bodies:
        r = c.post("/api/v1/detections", headers=ADMIN, json=b)
        assert r.status_code == 201, r.text
        located += sum(d["status"] == "located" for d in r.json()["detections"])
    n = sum(len(b["objects"]) for b in bodies)
    wall, cpu = time.perf_counter() - start, cpu_seconds(pid) - cpu
    return n / wall, 1000 * cpu / n, located


def _busy_connections(db_url: str) -> list[tuple[str, int]]:
    """PostgreSQL: (state, count) of the other sessions on this database."""
    eng = create_engine(db_url)
    with eng.connect() as conn:
        rows = conn.execute(
            text(
                "SELECT state, count(*) FROM pg_stat_activity WHERE datname = current_database()"
                " AND pid <> pg_backend_pid() GROUP BY state"
            )
        ).all()
    eng.dispose()
    return [(str(s), int(n)) for s, n in rows]


def _with_streams(
    c: httpx.Client, db_url: str, key: str, n: int, bodies: list[dict[str, Any]]
) -> tuple[tuple[float, float, int], list[list[int]]]:
    """Ingest the batches while n streams are open; what each stream received."""
    base = str(c.base_url).rstrip("/")
    clients = subprocess.Popen(
        [sys.executable, "-m", "tests.sse_clients", base, key, str(n)],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert clients.stdout and clients.stdin
        assert clients.stdout.readline().strip() == "ready"
        t = time.perf_counter()
        assert c.get("/api/v1/mines", headers=ADMIN).status_code == 200
        assert time.perf_counter() - t < 5, "a read waited for a pooled connection"
        if db_url.startswith("postgresql"):
            states = dict(_busy_connections(db_url))
            assert "idle in transaction" not in states, states
        measured = _ingest(c, bodies)
        clients.stdin.write(f"stop {measured[2]}\n")
        clients.stdin.flush()
        return measured, json.loads(clients.stdout.readline())
    finally:
        clients.kill()
        clients.wait()


def stream_flood(
    db_url: str, tmp_path: Path, phases: int = 3, m: int = 40
) -> tuple[int, list[tuple[float, float, int]], list[tuple[float, float, int]]]:
    """Alternate ingest phases without and with pool_size + max_overflow + 50 streams
    (checking every stream gets every event); (streams, quiet phases, streamed phases)."""
    n = (10 + 20 if db_url.startswith("postgresql") else 5 + 10) + 50
    env = server_env(db_url, tmp_path, PITWATCH_MAX_EVENT_STREAMS_PER_PRINCIPAL="1000")
    quiet: list[tuple[float, float, int]] = []
    loaded: list[tuple[float, float, int]] = []
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        site = make_site(c)
        key = _key(c, "dashboards", ["read"])
        _ingest(c, _bodies(site, 20, 0))  # warm-up: caches, first alarms
        for k in range(phases):
            bodies = _bodies(site, m, 100 * (k + 1))
            if k % 2 == 0:
                quiet.append(_ingest(c, bodies))
                continue
            measured, got = _with_streams(c, db_url, key, n, bodies)
            loaded.append(measured)
            located = measured[2]
            assert len(got) == n
            counts = [len(g) for g in got]
            assert min(counts) == located == max(counts), (located, statistics.mean(counts))
            assert all(g == got[0] for g in got), "every stream got the same events"
            assert len(set(got[0])) == located, "no event twice"
    return n, quiet, loaded


def test_streams_beyond_the_pool_hold_no_connection_and_ingest_keeps_going(
    db_url: str, tmp_path: Path
) -> None:
    """pool_size + max_overflow + 50 streams open during full-rate ingest: reads answer at
    once, no connection idles in a transaction, every stream gets every event, and ingest
    keeps going. Before the fix 15 streams (SQLite) or 30 (PostgreSQL) exhausted the pool:
    the streams themselves and every request behind them waited 30 s and failed. (The rate
    with and without streams is measured by benchmarks/streams.py.)"""
    n, quiet, loaded = stream_flood(db_url, tmp_path)
    rate_q = statistics.median(q[0] for q in quiet)
    rate_s = statistics.median(x[0] for x in loaded)
    print(f"{n} streams: {rate_s:.0f} obj/s; without: {rate_q:.0f} obj/s")
    assert rate_s >= 0.5 * rate_q, f"{rate_s:.0f} obj/s with {n} streams, {rate_q:.0f} without"


def test_stream_caps_per_caller_and_per_process(tmp_path: Path) -> None:
    """Past the per-caller cap a stream is a 429, past the process cap a 503, both with
    Retry-After; closing one frees its place."""
    db = f"sqlite:///{tmp_path / 'caps.db'}"
    env = server_env(
        db,
        tmp_path,
        PITWATCH_MAX_EVENT_STREAMS="5",
        PITWATCH_MAX_EVENT_STREAMS_PER_PRINCIPAL="3",
    )
    with running_server(env) as base, httpx.Client(base_url=base, timeout=30) as c:
        a = {"Authorization": f"Bearer {_key(c, 'a', ['read'])}"}
        b = {"Authorization": f"Bearer {_key(c, 'a', ['read'])}"}  # same name, other key
        opened = []

        def open_stream(h: dict[str, str]) -> httpx.Response:
            r = c.send(c.build_request("GET", "/api/v1/events", headers=h), stream=True)
            if r.status_code == 200:
                opened.append(r)
            return r

        try:
            assert [open_stream(a).status_code for _ in range(3)] == [200, 200, 200]
            over = open_stream(a)
            assert over.status_code == 429 and over.headers["retry-after"]
            assert "streams" in json.loads(over.read())["detail"]
            assert [open_stream(b).status_code for _ in range(2)] == [200, 200]
            full = open_stream(b)
            assert full.status_code == 503 and full.headers["retry-after"]
            opened.pop(0).close()
            for _ in range(50):  # the server notices the close
                r = open_stream(b)
                if r.status_code == 200:
                    break
                time.sleep(0.1)
            assert r.status_code == 200
        finally:
            for r in opened:
                r.close()


class _Reader:
    """A blocking SSE reader that returns (id, type, data) frames."""

    def __init__(self, base: str, headers: dict[str, str]) -> None:
        self._client = httpx.Client(base_url=base, timeout=httpx.Timeout(30, read=30))
        self._r = self._client.send(
            self._client.build_request("GET", "/api/v1/events", headers=headers), stream=True
        )
        assert self._r.status_code == 200, self._r.read()
        self._lines = self._r.iter_lines()

    def take(self, n: int, kinds: tuple[str, ...]) -> list[tuple[int | None, str, Any]]:
        """The next n frames of these types (control frames included when asked for)."""
        out: list[tuple[int | None, str, Any]] = []
        eid: int | None = None
        kind = ""
        for line in self._lines:
            if line.startswith("id: "):
                eid = int(line[4:])
            elif line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: "):
                if kind in kinds:
                    out.append((eid, kind, json.loads(line[6:])))
                eid, kind = None, ""
                if len(out) == n:
                    return out
        raise AssertionError(f"stream ended after {out}")

    def close(self) -> None:
        """Drop the connection."""
        self._r.close()
        self._client.close()


def _post(c: httpx.Client, site: Site, k: int, n: int = 3) -> list[int]:
    """A batch of n located objects; their detection ids."""
    r = c.post("/api/v1/detections", headers=ADMIN, json=_bodies(site, 1, k, n)[0])
    assert r.status_code == 201, r.text
    return [d["id"] for d in r.json()["detections"]]


def test_a_stream_resumes_with_last_event_id_and_misses_nothing(
    db_url: str, tmp_path: Path
) -> None:
    """A client that was away for two batches gets exactly those, in order, on reconnect;
    one that was away longer than the replay window is told to resync."""
    env = server_env(db_url, tmp_path, PITWATCH_EVENT_REPLAY_WINDOW_S="4")
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        site = make_site(c)
        located = ("detection.located",)
        first = _Reader(base, ADMIN)
        ids1 = _post(c, site, 0)
        seen = first.take(3, located)
        first.close()
        assert [d["id"] for _, _, d in seen] == ids1
        last = seen[-1][0]
        assert isinstance(last, int)
        missed = _post(c, site, 1) + _post(c, site, 2)
        again = _Reader(base, {**ADMIN, "Last-Event-ID": str(last)})
        replayed = again.take(6, located)
        assert [d["id"] for _, _, d in replayed] == missed
        eids = [e for e, _, _ in replayed]
        assert eids == sorted(eids) and eids[0] > last  # type: ignore[type-var]
        live = _post(c, site, 3)
        assert [d["id"] for _, _, d in again.take(3, located)] == live
        again.close()
        time.sleep(4.5)  # the first batches fall out of the window
        recent = _post(c, site, 4)
        late = _Reader(base, {**ADMIN, "Last-Event-ID": str(last)})
        got = late.take(4, ("stream.resync", *located))
        late.close()
        assert got[0][1] == "stream.resync" and got[0][0] is None
        assert [d["id"] for _, _, d in got[1:]] == recent
        for junk in (b"x1", b"\xb2", b"1" * 19):
            bad = c.get("/api/v1/events", headers={**ADMIN, "Last-Event-ID": junk})
            assert bad.status_code == 422 and "Last-Event-ID" in bad.text, junk


def test_a_long_absence_is_replayed_in_rounds_in_order(tmp_path: Path) -> None:
    """With the replay bounded at 100 events per read, a client 200 events behind gets all
    of them, in order, over several reads, then the live ones."""
    db = f"sqlite:///{tmp_path / 'rounds.db'}"
    env = server_env(db, tmp_path, PITWATCH_EVENT_REPLAY_MAX="100")
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        site = make_site(c)
        located = ("detection.located",)
        first = _Reader(base, ADMIN)
        _post(c, site, 0, 1)
        last = first.take(1, located)[0][0]
        first.close()
        missed = [i for k in range(1, 11) for i in _post(c, site, k, 20)]
        again = _Reader(base, {**ADMIN, "Last-Event-ID": str(last)})
        got = again.take(200, located)
        assert [d["id"] for _, _, d in got] == missed
        assert [e for e, _, _ in got] == sorted(e for e, _, _ in got)  # type: ignore[type-var]
        live = _post(c, site, 11, 2)
        assert [d["id"] for _, _, d in again.take(2, located)] == live
        again.close()


def test_a_stream_ends_when_its_key_is_revoked(tmp_path: Path) -> None:
    """Streams re-check their credentials: a revoked key's stream is closed."""
    db = f"sqlite:///{tmp_path / 'revoke.db'}"
    env = server_env(db, tmp_path, PITWATCH_EVENT_RECHECK_S="1")
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        site = make_site(c)
        r = c.post("/api/v1/api-keys", headers=ADMIN, json={"name": "tab", "scopes": ["read"]})
        key, kid = r.json()["key"], r.json()["id"]
        reader = _Reader(base, {"Authorization": f"Bearer {key}"})
        _post(c, site, 0, 1)
        assert reader.take(1, ("detection.located",))
        assert c.delete(f"/api/v1/api-keys/{kid}", headers=ADMIN).status_code == 200
        time.sleep(1.2)
        _post(c, site, 1, 1)  # wakes the stream, which re-checks and closes
        got = reader.take(1, ("stream.closed", "detection.located"))
        if got[0][1] == "detection.located":
            got = reader.take(1, ("stream.closed",))
        assert got[0][1] == "stream.closed" and "revoked" in got[0][2]["reason"]
        reader.close()
