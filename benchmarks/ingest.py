"""Ingest throughput and latency against a real `pitwatch serve` process.

Run: python3 benchmarks/ingest.py [--requests 300] [--backends sqlite,postgresql]

For each backend: POST /detections with batches of 1 and of 20 objects (sequential, one
client; then 4 concurrent clients for throughput), printing objects/s and p50/p99
latency. The baseline, measured in the same run, is POST /cameras/{id}/locate of the same
pixels: the geometry alone, without classification, tracking, alarms and storage.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
from sqlalchemy import create_engine, text

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.conftest import ADMIN, PG_SERVER
from tests.ingest_helpers import batch, box, make_site
from tests.servers import running_server, server_env
from tests.test_spatial_api import PTZ

SPOTS = ("inside", "cross", "far", "expired", "zone")


def _pct(xs: list[float], p: float) -> float:
    """The p-th percentile in milliseconds."""
    s = sorted(xs)
    return 1000 * s[min(len(s) - 1, int(round(p / 100 * (len(s) - 1))))]


def _bodies(site, n: int, size: int) -> list[dict]:  # type: ignore[no-untyped-def]
    """n batches of `size` objects on 20 tracks, a second apart."""
    t = datetime.now(UTC) - timedelta(hours=2)
    out = []
    for k in range(n):
        objs = []
        for j in range(size):
            spot = SPOTS[(k + j) % len(SPOTS)]
            u, v = site.px[spot]
            objs.append(
                {
                    "class": "excavator",
                    "confidence": 0.8,
                    "track_id": f"t{(k * size + j) % 20}",
                    "bbox": box((u + (j % 7) - 3, v + (j % 5) - 2)),
                }
            )
        out.append(batch(site, objs, t + timedelta(seconds=k)))
    return out


def _run(base: str, bodies: list[dict], workers: int) -> tuple[float, list[float]]:  # type: ignore[type-arg]
    """Wall time and per-request latencies."""
    lat: list[float] = []

    def one(c: httpx.Client, b: dict) -> None:  # type: ignore[type-arg]
        t = time.perf_counter()
        r = c.post("/api/v1/detections", headers=ADMIN, json=b)
        lat.append(time.perf_counter() - t)
        assert r.status_code == 201, r.text

    clients = [httpx.Client(base_url=base, timeout=60) for _ in range(workers)]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(workers) as ex:
        list(ex.map(lambda ib: one(clients[ib[0] % workers], ib[1]), enumerate(bodies)))
    wall = time.perf_counter() - t0
    for c in clients:
        c.close()
    return wall, lat


def _baseline(base: str, site, n: int, size: int) -> list[float]:  # type: ignore[no-untyped-def]
    """Latencies of /locate for the same pixels."""
    lat = []
    with httpx.Client(base_url=base, timeout=60) as c:
        for b in _bodies(site, n, size):
            pts = [[(o["bbox"][0] + o["bbox"][2]) / 2, o["bbox"][3]] for o in b["objects"]]
            t = time.perf_counter()
            r = c.post(
                f"/api/v1/cameras/{site.camera_id}/locate",
                headers=ADMIN,
                json={"ptz": PTZ, "points": pts},
            )
            lat.append(time.perf_counter() - t)
            assert r.status_code == 200
    return lat


def bench(name: str, url: str, tmp: Path, requests: int, workers: int = 1) -> None:
    """All figures for one backend."""
    env = server_env(url, tmp)
    with running_server(env, workers) as base, httpx.Client(base_url=base, timeout=60) as c:
        site = make_site(c)
        _run(base, _bodies(site, 20, 5), 1)  # warm up caches and numba
        print(f"\n{name}, {workers} API process(es)")
        for size in (1, 20):
            n = requests if size == 1 else max(requests // 4, 20)
            base_lat = _baseline(base, site, n, size)
            wall, lat = _run(base, _bodies(site, n, size), 1)
            cwall, _ = _run(base, _bodies(site, n, size), 4)
            print(
                f"  batch {size:>2}: {n * size / wall:8.0f} objects/s sequential, "
                f"{n * size / cwall:8.0f} with 4 clients; p50 {_pct(lat, 50):6.1f} ms, "
                f"p99 {_pct(lat, 99):6.1f} ms; baseline /locate p50 {_pct(base_lat, 50):6.1f} ms "
                f"(ingest/locate {statistics.median(lat) / statistics.median(base_lat):.2f}x)"
            )


def main() -> None:
    """Run the chosen backends."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--requests", type=int, default=300)
    ap.add_argument("--backends", default="sqlite,postgresql")
    args = ap.parse_args()
    for be in args.backends.split(","):
        for workers in (1,) if be == "sqlite" else (1, 2):
            with tempfile.TemporaryDirectory() as d:
                tmp = Path(d)
                if be == "sqlite":
                    bench("SQLite", f"sqlite:///{tmp / 'bench.db'}", tmp, args.requests)
                    continue
                name = f"pitwatch_bench_{uuid.uuid4().hex[:8]}"
                admin = create_engine(f"{PG_SERVER}/postgres", isolation_level="AUTOCOMMIT")
                with admin.connect() as conn:
                    conn.execute(text(f'CREATE DATABASE "{name}"'))
                try:
                    bench("PostgreSQL", f"{PG_SERVER}/{name}", tmp, args.requests, workers)
                finally:
                    with admin.connect() as conn:
                        conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))


if __name__ == "__main__":
    main()
