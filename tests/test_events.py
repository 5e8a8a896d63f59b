"""Live events over SSE from real servers; across two processes on one PostgreSQL."""

from __future__ import annotations

import time
from datetime import timedelta
from pathlib import Path

import httpx

from tests.conftest import ADMIN
from tests.ingest_helpers import batch, box, fast_alarms, make_site, post_frame, raise_alarm, t0
from tests.servers import EventReader, running_server, server_env


def test_sse_stream_carries_detections_alarms_and_frames(db_url: str, tmp_path: Path) -> None:
    """A stream on a real server sees camera.frame, detection.located, alarm.raised and
    alarm.updated (acknowledge) within a second of the request that caused them."""
    with (
        running_server(server_env(db_url, tmp_path)) as base,
        httpx.Client(base_url=base, timeout=60) as c,
    ):
        s = make_site(c)
        fast_alarms(c, s.mine_id)
        reader = EventReader(base)
        try:
            sent = time.monotonic()
            frame = post_frame(c, s, t0())
            got = reader.wait_for("camera.frame", 2.0, frame_id=frame)
            assert got and got[0] - sent < 1.0
            sent = time.monotonic()
            det = raise_alarm(c, s, "x")
            alarm_id = det["alarm_id"]
            raised = reader.wait_for("alarm.raised", 2.0, id=alarm_id)
            assert raised and raised[0] - sent < 1.0
            assert raised[1]["kind"] == "cross_border" and raised[1]["mine_id"] == s.mine_id
            located = reader.wait_for("detection.located", 2.0, id=det["id"])
            assert located and located[1]["relation"] == "cross_border"
            c.post(f"/api/v1/alarms/{alarm_id}/acknowledge", headers=ADMIN, json={})
            upd = reader.wait_for("alarm.updated", 2.0, id=alarm_id, status="acknowledged")
            assert upd is not None
            # a refused batch sends nothing
            bad = batch(s, [{"class": "excavator", "bbox": [5, 5, 1, 1]}], t0())
            assert c.post("/api/v1/detections", headers=ADMIN, json=bad).status_code == 422
            n = len(reader.events)
            time.sleep(0.3)
            assert len(reader.events) == n
        finally:
            reader.close()


def test_an_alarm_raised_on_one_process_reaches_a_stream_on_another(
    pg_url: str, tmp_path: Path
) -> None:
    """Two uvicorn processes on one PostgreSQL: LISTEN/NOTIFY fans events out within 1 s."""
    env = server_env(pg_url, tmp_path)
    with (
        running_server(env) as a,
        running_server(env) as b,
        httpx.Client(base_url=a, timeout=60) as ca,
    ):
        s = make_site(ca)
        fast_alarms(ca, s.mine_id)
        reader = EventReader(b)
        try:
            for k in range(3):
                sent = time.monotonic()
                body = batch(
                    s,
                    [{"class": "excavator", "bbox": box(s.px["far"]), "track_id": f"p{k}"}],
                    t0() + timedelta(seconds=k),
                )
                r = ca.post("/api/v1/detections", headers=ADMIN, json=body)
                assert r.status_code == 201, r.text
            # illegal_mining uses the global inertia (3): make the last one open via the mine
            body = batch(
                s, [{"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "q"}], t0()
            )
            sent = time.monotonic()
            alarm_id = ca.post("/api/v1/detections", headers=ADMIN, json=body).json()["detections"][
                0
            ]["alarm_id"]
            got = reader.wait_for("alarm.raised", 3.0, id=alarm_id)
            assert got is not None, reader.events
            assert got[0] - sent < 1.0
            # and the other process serves the alarm itself
            assert httpx.get(f"{b}/api/v1/alarms/{alarm_id}", headers=ADMIN).status_code == 200
        finally:
            reader.close()
