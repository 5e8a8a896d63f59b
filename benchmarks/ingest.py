"""Ingest throughput and latency against a real `pitwatch serve` process.

Run: python3 benchmarks/ingest.py [--requests 200] [--runs 3] [--backends sqlite,postgresql]

For each backend and process count, each run: POST /detections with batches of 1 and of
20 objects (sequential, one client; then 4 concurrent clients), objects/s and p50/p99
latency. Two baselines in the same run: POST /cameras/{id}/locate of the same pixels (the
geometry alone), and the ceiling: the same stored rows INSERTed again with plain
SQLAlchemy Core from this process, one multi-row INSERT and commit per 20 rows (rows/s).
Every figure is printed as the median (min-max) of the runs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import create_engine, insert, select, text

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.db import models as _models  # noqa: F401  (registers every table)
from app.db.detection_models import Detection
from tests.conftest import ADMIN, PG_SERVER
from tests.ingest_helpers import batch, box, make_site
from tests.servers import running_server, server_env
from tests.test_spatial_api import PTZ

SPOTS = ("inside", "cross", "far", "expired", "zone")


def _pct(xs: list[float], p: float) -> float:
    """The p-th percentile in milliseconds."""
    s = sorted(xs)
    return 1000 * s[min(len(s) - 1, int(round(p / 100 * (len(s) - 1))))]


def _bodies(site: Any, n: int, size: int, k0: int = 0) -> list[dict[str, Any]]:
    """n batches of `size` objects on 20 tracks, a second apart."""
    t = datetime.now(UTC) - timedelta(hours=2)
    out = []
    for k in range(k0, k0 + n):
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


def _run(base: str, bodies: list[dict[str, Any]], workers: int) -> tuple[float, list[float]]:
    """Wall time and per-request latencies."""
    lat: list[float] = []

    def one(c: httpx.Client, b: dict[str, Any]) -> None:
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


def _locate(base: str, site: Any, bodies: list[dict[str, Any]]) -> list[float]:
    """Latencies of /locate for the same pixels."""
    lat = []
    with httpx.Client(base_url=base, timeout=60) as c:
        for b in bodies:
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


def core_ceiling(url: str, n: int, size: int = 20) -> float:
    """Rows/s of plain Core INSERTs of stored detection rows, `size` rows a transaction."""
    table = Detection.__table__
    eng = create_engine(url)
    try:
        with eng.connect() as c:
            cols = [col for col in table.c if col.name != "id"]
            rows = [dict(r._mapping) for r in c.execute(select(*cols).limit(size))]
        t0 = time.perf_counter()
        for _ in range(n):
            with eng.begin() as c:
                c.execute(insert(table), rows)
        return n * len(rows) / (time.perf_counter() - t0)
    finally:
        eng.dispose()


def one_run(url: str, tmp: Path, requests: int, workers: int, run: int) -> dict[str, float]:
    """Every figure of one run on a fresh server."""
    out: dict[str, float] = {}
    env = server_env(url, tmp / f"run{run}")
    with running_server(env, workers) as base, httpx.Client(base_url=base, timeout=60) as c:
        site = make_site(c)
        k = 0
        _run(base, _bodies(site, 20, 5, k), 1)  # warm up caches and numba
        k += 20
        for size in (1, 20):
            n = requests if size == 1 else max(requests // 4, 20)
            loc = _locate(base, site, _bodies(site, n, size, k))
            wall, lat = _run(base, _bodies(site, n, size, k), 1)
            k += n
            cwall, clat = _run(base, _bodies(site, n, size, k), 4)
            k += n
            out |= {
                f"{size}:seq": n * size / wall,
                f"{size}:conc": n * size / cwall,
                f"{size}:p50": _pct(lat, 50),
                f"{size}:p99": _pct(lat, 99),
                f"{size}:conc_p99": _pct(clat, 99),
                f"{size}:ratio_locate": statistics.median(lat) / statistics.median(loc),
            }
        out["ceiling"] = core_ceiling(url, max(requests // 4, 20))
        out["20:ratio_ceiling"] = out["20:seq"] / out["ceiling"]
        out["20:conc_ratio_ceiling"] = out["20:conc"] / out["ceiling"]
    return out


def _fmt(xs: list[float], spec: str) -> str:
    """Median (min-max)."""
    return f"{statistics.median(xs):{spec}} ({min(xs):{spec}}-{max(xs):{spec}})"


def bench(name: str, make_url: Callable[[], Any], requests: int, runs: int, workers: int) -> None:
    """All figures for one backend and process count, over `runs` fresh databases."""
    got: list[dict[str, float]] = []
    for run in range(runs):
        with tempfile.TemporaryDirectory() as d, make_url(Path(d)) as url:
            got.append(one_run(url, Path(d), requests, workers, run))
    col = {k: [g[k] for g in got] for k in got[0]}
    print(f"\n{name}, {workers} API process(es); median (min-max) of {runs} runs")
    for size in (1, 20):
        print(
            f"  batch {size:>2}: {_fmt(col[f'{size}:seq'], '.0f')} objects/s sequential, "
            f"{_fmt(col[f'{size}:conc'], '.0f')} with 4 clients; "
            f"p50 {_fmt(col[f'{size}:p50'], '.1f')} ms, p99 {_fmt(col[f'{size}:p99'], '.1f')} ms "
            f"(4 clients p99 {_fmt(col[f'{size}:conc_p99'], '.1f')} ms); "
            f"ingest/locate {_fmt(col[f'{size}:ratio_locate'], '.2f')}x"
        )
    print(
        f"  Core-insert ceiling {_fmt(col['ceiling'], '.0f')} rows/s; ingest batch 20 / ceiling: "
        f"{_fmt(col['20:ratio_ceiling'], '.3f')} sequential, "
        f"{_fmt(col['20:conc_ratio_ceiling'], '.3f')} with 4 clients"
    )


class _Sqlite:
    """A fresh SQLite file."""

    def __init__(self, tmp: Path) -> None:
        self.url = f"sqlite:///{tmp / 'bench.db'}"

    def __enter__(self) -> str:
        return self.url

    def __exit__(self, *exc: object) -> None:
        return None


class _Postgres:
    """A fresh PostgreSQL database, dropped after."""

    def __init__(self, tmp: Path) -> None:
        self.name = f"pitwatch_bench_{uuid.uuid4().hex[:8]}"
        self.admin = create_engine(f"{PG_SERVER}/postgres", isolation_level="AUTOCOMMIT")

    def __enter__(self) -> str:
        with self.admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{self.name}"'))
        return f"{PG_SERVER}/{self.name}"

    def __exit__(self, *exc: object) -> None:
        with self.admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{self.name}" WITH (FORCE)'))
        self.admin.dispose()


def main() -> None:
    """Run the chosen backends."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--requests", type=int, default=200)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--backends", default="sqlite,postgresql")
    ap.add_argument("--workers", default="1,2", help="PostgreSQL process counts")
    args = ap.parse_args()
    for be in args.backends.split(","):
        if be == "sqlite":
            bench("SQLite", _Sqlite, args.requests, args.runs, 1)
            continue
        for w in (int(x) for x in args.workers.split(",")):
            bench("PostgreSQL", _Postgres, args.requests, args.runs, w)


if __name__ == "__main__":
    main()
