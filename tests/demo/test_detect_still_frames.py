"""`pitwatch detect` sends a still frame every `--still-every` seconds even with nothing
detected, so the server's camera checks see a quiet (or covered) camera."""

from __future__ import annotations

import json
import sqlite3
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx

from app.detect.run import Options, run
from tests.conftest import ADMIN
from tests.ingest_helpers import jpeg, make_site
from tests.servers import running_server, server_env
from tests.test_spatial_api import PTZ


def _folder(tmp: Path, n: int, start: datetime) -> Path:
    """n identical pictures one second apart, each with its PTZ sidecar."""
    d = tmp / "frames"
    d.mkdir()
    img = jpeg(seed=5)
    for i in range(n):
        (d / f"{i:03d}.jpg").write_bytes(img)
        side = {**PTZ, "captured_at": (start + timedelta(seconds=i)).isoformat()}
        (d / f"{i:03d}.json").write_text(json.dumps(side))
    return d


def test_a_quiet_camera_still_sends_a_frame_now_and_then(tmp_path: Path) -> None:
    db = tmp_path / "d.db"
    start = datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=10)
    folder = _folder(tmp_path, 12, start)
    env = server_env(f"sqlite:///{db}", tmp_path, PITWATCH_RUN_CHECKS="false")
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60, headers=ADMIN) as c:
        cid = make_site(c).camera_id  # type: ignore[arg-type]
        key = c.post("/api/v1/api-keys", json={"name": "det", "scopes": ["ingest"]}).json()["key"]
        common = {"source": str(folder), "server": base, "api_key": key, "camera_id": cid}
        up = run(Options(**common, still_every_s=5.0), log=lambda *a, **k: None)
        assert up.stats.sent == 0  # nothing moved: no detections
        with sqlite3.connect(db) as s:
            times = [t for (t,) in s.execute("select captured_at from frames order by 1")]
        assert len(times) == 3, times  # seconds 0, 5 and 10 of the 12
        up = run(Options(**common, still_every_s=0.0), log=lambda *a, **k: None)
        with sqlite3.connect(db) as s:
            (n,) = s.execute("select count(*) from frames").fetchone()
        assert n == 3  # with 0, a quiet camera sends nothing
