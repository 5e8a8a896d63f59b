"""How fast a newcomer sees PitWatch work: `pitwatch demo --reset` from start to the
dashboard URL being printed, to the first frame stored, and to the first alarm.

Run: python3 benchmarks/demo.py [--runs 3]

Baseline, same run: `pitwatch serve` on an empty SQLite database from start to its health
check answering (process start, imports, migrations, no site).
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.servers import demo_process, free_port


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("PITWATCH_")}


def _count(db: Path, sql: str) -> int:
    try:
        with sqlite3.connect(db, timeout=1) as c:
            return int(c.execute(sql).fetchone()[0])
    except sqlite3.Error:
        return 0


def demo_run(tmp: Path) -> tuple[float, float, float]:
    """Seconds to the banner, the first frame and the first alarm."""
    data, port = tmp / "demo", free_port()
    t0 = time.perf_counter()
    p = demo_process(data, port, "--reset")
    assert p.stdout is not None
    banner = frame = alarm = float("nan")
    try:
        for line in p.stdout:
            if "Ctrl-C stops everything" in line:
                banner = time.perf_counter() - t0
                break
        db = data / "pitwatch-demo.db"
        while time.perf_counter() - t0 < 300:
            if frame != frame and _count(db, "select count(*) from frames"):
                frame = time.perf_counter() - t0
            if _count(db, "select count(*) from alarms"):
                alarm = time.perf_counter() - t0
                break
            time.sleep(0.25)
    finally:
        p.terminate()
        p.wait(30)
    return banner, frame, alarm


def serve_run(tmp: Path) -> float:
    """Seconds from `pitwatch serve` to a healthy server on an empty database."""
    port = free_port()
    env = {**_env(), "PITWATCH_DATA_DIR": str(tmp / "serve"), "PITWATCH_PORT": str(port)}
    t0 = time.perf_counter()
    p = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1).is_success:
                    return time.perf_counter() - t0
            except httpx.TransportError:
                time.sleep(0.05)
    finally:
        p.terminate()
        p.wait(30)


def main() -> None:
    """Measure and print."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    runs = ap.parse_args().runs
    demo, serve = [], []
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as d:
            demo.append(demo_run(Path(d)))
            serve.append(serve_run(Path(d)))
    med = [statistics.median(x[i] for x in demo) for i in range(3)]
    base = statistics.median(serve)
    print(f"runs: {runs}")
    print(
        f"demo: dashboard URL printed after {med[0]:.1f} s, first frame {med[1]:.1f} s, "
        f"first alarm {med[2]:.1f} s (median)"
    )
    print(
        f"baseline `pitwatch serve` to healthy: {base:.1f} s; demo URL / baseline: "
        f"{med[0] / base:.2f}x"
    )


if __name__ == "__main__":
    main()
