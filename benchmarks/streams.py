"""Ingest with and without pool_size + max_overflow + 50 live-event streams.

Run: python3 benchmarks/streams.py [--runs 3] [--backends sqlite,postgresql] [--batches 40]

Each run starts a real `pitwatch serve`, then alternates five ingest phases (batches of 20
objects, one client): without streams, with the streams open (a separate process reading
them), without, with, without. Printed per backend, median and range over the runs: the
throughput ratio (with / without, medians of the phases of a run) and the server's CPU per
object ratio. The baseline is the same server in the same run without streams.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import uuid
from pathlib import Path

from sqlalchemy import create_engine, text

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.db.migrate import upgrade
from tests.conftest import PG_SERVER
from tests.test_event_streams import stream_flood


def _pg_db() -> tuple[str, str]:
    """A fresh PostgreSQL database: (url, name)."""
    name = f"pitwatch_bench_{uuid.uuid4().hex[:8]}"
    admin = create_engine(f"{PG_SERVER}/postgres", isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    admin.dispose()
    return f"{PG_SERVER}/{name}", name


def _drop(name: str) -> None:
    """Drop a benchmark database."""
    admin = create_engine(f"{PG_SERVER}/postgres", isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    admin.dispose()


def main() -> None:
    """Print the figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--batches", type=int, default=40)
    ap.add_argument("--backends", default="sqlite,postgresql")
    args = ap.parse_args()
    for backend in args.backends.split(","):
        rates, cpus = [], []
        for _ in range(args.runs):
            tmp = Path(tempfile.mkdtemp())
            name = None
            if backend == "postgresql":
                url, name = _pg_db()
            else:
                url = f"sqlite:///{tmp / 'bench.db'}"
            upgrade(url)
            try:
                n, quiet, loaded = stream_flood(url, tmp, phases=5, m=args.batches)
            finally:
                if name:
                    _drop(name)
            rq, rs = (statistics.median(x[0] for x in ph) for ph in (quiet, loaded))
            cq, cs = (statistics.median(x[1] for x in ph) for ph in (quiet, loaded))
            rates.append(rs / rq)
            cpus.append(cs / cq)
            print(
                f"  {backend} run: {n} streams {rs:.0f} obj/s, {cs:.2f} ms CPU/object;"
                f" without {rq:.0f} obj/s, {cq:.2f} ms",
                flush=True,
            )
        print(
            f"{backend}: throughput with/without streams median {statistics.median(rates):.2f}"
            f" (range {min(rates):.2f}-{max(rates):.2f}); server CPU per object"
            f" {statistics.median(cpus):.2f} ({min(cpus):.2f}-{max(cpus):.2f}); {args.runs} runs"
        )


if __name__ == "__main__":
    main()
