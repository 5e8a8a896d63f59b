"""What the physics check (issue 21) costs per detection on ingest.

Run: python benchmarks/physics_cost.py [--batches 150] [--runs 3]

An in-process app on a fresh SQLite file per run, the Aletsch scene of the tests, batches
of 20 excavators on 20 tracks a second apart (`benchmarks/ingest.py`'s bodies). Each run
times the same batches twice on fresh databases: with the physics check as shipped, and
with `app.services.physics.judge` replaced by one that judges nothing (the pipeline before
issue 21, the baseline), alternating which goes first. Prints objects/s of each and the
ratio, median (min-max) of the runs, and the physics' own time per object.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fastapi.testclient import TestClient

from app.db.migrate import upgrade
from app.main import create_app
from app.services import physics
from benchmarks.ingest import _bodies
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import make_site

REAL_JUDGE = physics.judge


def _no_judge(*args: Any, **kwargs: Any) -> list[physics.Judged]:
    """The baseline: nothing judged (as before issue 21)."""
    return [physics.NOT_JUDGED] * len(args[1])


class _Timed:
    """The real judge, its time summed."""

    def __init__(self) -> None:
        self.seconds, self.objects = 0.0, 0

    def __call__(self, *args: Any, **kwargs: Any) -> list[physics.Judged]:
        t = time.perf_counter()
        out = REAL_JUDGE(*args, **kwargs)
        self.seconds += time.perf_counter() - t
        self.objects += len(args[1])
        return out


def one(batches: int, judge: Any) -> float:
    """Objects/s of `batches` 20-object batches with `judge` in place."""
    physics.judge = judge
    try:
        with tempfile.TemporaryDirectory() as tmp:
            url = f"sqlite:///{tmp}/b.db"
            upgrade(url)
            settings = make_settings(url, Path(tmp), run_worker=False)
            with TestClient(create_app(settings)) as c:
                site = make_site(c)
                bodies = _bodies(site, batches, 20)
                for b in bodies[:5]:  # warm the caches and numba
                    assert c.post("/api/v1/detections", headers=ADMIN, json=b).status_code == 201
                t = time.perf_counter()
                for b in bodies[5:]:
                    r = c.post("/api/v1/detections", headers=ADMIN, json=b)
                    assert r.status_code == 201, r.text
                return 20 * (len(bodies) - 5) / (time.perf_counter() - t)
    finally:
        physics.judge = REAL_JUDGE


def _fmt(xs: list[float], spec: str) -> str:
    """median (min-max)."""
    return f"{statistics.median(xs):{spec}} ({min(xs):{spec}}-{max(xs):{spec}})"


def main() -> None:
    """Run and print."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, default=150)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    with_p, without, ratio, per_obj = [], [], [], []
    for k in range(a.runs):
        timed = _Timed()
        if k % 2:
            base = one(a.batches, _no_judge)
            got = one(a.batches, timed)
        else:
            got = one(a.batches, timed)
            base = one(a.batches, _no_judge)
        with_p.append(got)
        without.append(base)
        ratio.append(got / base)
        per_obj.append(1e6 * timed.seconds / max(timed.objects, 1))
        print(f"run {k + 1}: {got:.0f} obj/s with physics, {base:.0f} without", flush=True)
    print(f"with physics:    {_fmt(with_p, '.0f')} objects/s")
    print(f"without physics: {_fmt(without, '.0f')} objects/s (baseline, same run)")
    print(f"ratio with/without: {_fmt(ratio, '.3f')}")
    print(f"physics per object: {_fmt(per_obj, '.0f')} µs")


if __name__ == "__main__":
    main()
