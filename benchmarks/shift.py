"""A supervisor's shift of `pitwatch demo`, fast-forwarded: what a supervisor is asked to
handle with incidents, against what alerted before them (one alert per alarm).

The demo's scripted site (two towers, an excavator that crosses the licence boundary and
back, trucks on a haul road out of the licence, an excavator in an expired licence, a
bulldozer at legal work) runs through the real ingest path in process (FastAPI TestClient
on a fresh SQLite database, the demo's own site set-up and simulator), with capture times
`--minutes` long at the demo's frame interval, as fast as the machine allows. Pictures are
not uploaded (the counts do not depend on them).

Printed: alarms opened (each alerted before incidents: the baseline), incidents, the
alerts a supervisor gets now (incident.raised + incident.escalated), incidents needing
action at the end, and the check that no violation is lost (every violation alarm belongs
to a violation incident).

Run: python3 benchmarks/shift.py [--minutes 37] [--runs 1]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections import Counter
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from app.config import Settings
from app.db.alarm_models import Alarm, Incident
from app.db.event_models import LiveEvent
from app.db.migrate import upgrade
from app.demo.render import world_for
from app.demo.simulator import Simulator
from app.demo.site import ensure_site
from app.main import create_app
from app.rules.incidents import level_of

KEY = "shift-bench-admin-key-0123456789"


class Direct:
    """The simulator's uplink, posting detections straight to the in-process app."""

    def __init__(self, client: TestClient) -> None:
        self.client = client
        self.batches = 0

    def send(self, item: Any) -> None:
        """POST the item's detections (no picture)."""
        if not item.objects:
            return
        body = {
            "camera_id": item.camera_id,
            "captured_at": item.captured_at,
            "ptz": item.ptz,
            "objects": item.objects,
        }
        r = self.client.post("/api/v1/detections", json=body)
        if r.status_code >= 300:
            raise RuntimeError(f"POST /detections: {r.status_code} {r.text[:300]}")
        self.batches += 1


def shift(minutes: float, interval_s: float = 2.0) -> dict[str, Any]:
    """Run the scripted site for `minutes` of capture time; the counts."""
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/shift.db"
        upgrade(url)
        settings = Settings(
            data_dir=Path(tmp), database_url=url, bootstrap_admin_key=KEY, run_worker=False
        )  # type: ignore[call-arg]
        t_start = time.perf_counter()
        with TestClient(create_app(settings)) as c:
            c.headers["Authorization"] = f"Bearer {KEY}"
            world = world_for()
            ids = ensure_site(c, world)
            up = Direct(c)
            sim = Simulator(world, ids.camera_ids, up, interval_s=interval_s)  # type: ignore[arg-type]
            t0 = datetime.now(UTC) - timedelta(minutes=minutes + 1)
            for k in range(int(minutes * 60 / interval_s)):
                wall = k * interval_s
                sim.tick(wall, t0 + timedelta(seconds=wall))
        wall_s = time.perf_counter() - t_start
        engine = create_engine(url)
        with Session(engine) as s:
            alarms = list(s.scalars(select(Alarm)))
            incidents = {i.id: i for i in s.scalars(select(Incident))}
            alerts: Counter[str] = Counter()
            for row in s.scalars(select(LiveEvent)):
                for e in row.events:
                    if e["type"] in ("incident.raised", "incident.escalated"):
                        alerts[e["type"]] += 1
        engine.dispose()
    lost = [
        a.id
        for a in alarms
        if level_of(a.kind) == "violation"
        and (a.incident_id not in incidents or incidents[a.incident_id].level != "violation")
    ]
    return {
        "alarms": len(alarms),
        "alarm_kinds": dict(Counter(a.kind for a in alarms)),
        "incidents": len(incidents),
        "violation_incidents": sum(i.level == "violation" for i in incidents.values()),
        "alerts": dict(alerts),
        "needs_action_at_end": sum(
            i.status == "open" and i.level == "violation" for i in incidents.values()
        ),
        "violations_lost": lost,
        "batches": up.batches,
        "wall_s": wall_s,
    }


def main() -> None:
    """Run the shift and print the figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=37.0)
    ap.add_argument("--runs", type=int, default=1)
    args = ap.parse_args()
    results = [shift(args.minutes) for _ in range(args.runs)]
    for r in results:
        print(r)
    alerts = [sum(r["alerts"].values()) for r in results]
    print(
        f"{args.minutes:g} min of the demo: {results[0]['alarms']} alarms (each an alert before"
        f" incidents) -> {results[0]['incidents']} incidents, "
        f"{results[0]['violation_incidents']} needing action, alerts median "
        f"{statistics.median(alerts):g} (range {min(alerts)}-{max(alerts)}); "
        f"violations lost: {sum(len(r['violations_lost']) for r in results)}"
    )


if __name__ == "__main__":
    main()
