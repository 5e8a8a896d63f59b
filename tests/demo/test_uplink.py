"""The detector client's uplink: nothing is lost while the server is down (disk queue,
kept across a restart), nothing is counted twice (idempotency keys), refusals are kept."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import httpx

from app.detect.uplink import Item, Uplink
from tests.conftest import ADMIN
from tests.ingest_helpers import PTZ, box, jpeg, make_site, t0
from tests.servers import free_port, running_server, server_env


def _item(s, k: int, with_frame: bool = True) -> Item:  # type: ignore[no-untyped-def]
    when = (t0().replace(second=0).isoformat()).replace("+00:00", f".{k:06d}+00:00")
    return Item(
        s.camera_id,
        when,
        dict(PTZ),
        [{"class": "excavator", "bbox": box(s.px["inside"]), "track_id": f"q{k}"}],
        jpeg() if with_frame else None,
    )


def test_queue_survives_an_outage_and_a_restart_without_duplicates(tmp_path: Path) -> None:
    env = server_env(f"sqlite:///{tmp_path / 'u.db'}", tmp_path)
    queue = tmp_path / "queue"
    with running_server(env) as base, httpx.Client(base_url=base, headers=ADMIN, timeout=60) as c:
        s = make_site(c)
        key = c.post("/api/v1/api-keys", json={"name": "det", "scopes": ["ingest"]}).json()["key"]
        # the server is "down": a port nobody listens on
        down = Uplink(f"http://127.0.0.1:{free_port()}", key, queue, timeout_s=2)
        for k in range(3):
            down.send(_item(s, k))
        assert down.pending() == 3 and down.stats.retries >= 1 and down.stats.sent == 0
        assert "ConnectError" in down.last_error
        assert len(list(queue.glob("*.jpg"))) == 3
        down.close()
        # the client restarts, the server is back: the queue drains in order, once
        up = Uplink(base, key, queue, keep_results=True)
        assert up.flush() and up.pending() == 0 and up.stats.sent == 3 and up.stats.frames == 3
        assert len(up.stats.results) == 3
        stored = c.get("/api/v1/detections", params={"camera_id": s.camera_id}).json()["items"]
        by_id = [
            datetime.fromisoformat(d["captured_at"]) for d in sorted(stored, key=lambda d: d["id"])
        ]
        assert by_id == sorted(by_id)  # delivered in capture order
        # a batch whose answer was lost is sent again with its key: stored once
        again = _item(s, 9, with_frame=False)
        assert up._deliver(again) == "done"
        assert up._deliver(again) == "done"
        dets = c.get("/api/v1/detections", params={"camera_id": s.camera_id}).json()["items"]
        assert len(dets) == 4 and sum(d["frame_id"] is not None for d in dets) == 3
        # a batch the server refuses is kept aside with the reason, not retried forever
        bad = _item(s, 10, with_frame=False)
        bad.objects[0]["bbox"] = [1, 2, 3]
        up.send(bad)
        assert up.pending() == 0 and up.stats.rejected == 1
        reason = next((queue / "rejected").glob("*.error.txt")).read_text()
        assert reason.startswith("HTTP 422") and "bbox" in reason
        up.close()
