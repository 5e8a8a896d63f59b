"""The camera checker's claim: a camera with a new still frame is checked once per period,
by one process, never for a moving head's frame alone."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.db.pose_models import CameraCheck
from app.main import create_app
from app.services import checker
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import jpeg, make_site, t0
from tests.test_spatial_api import PTZ


def _frame(c: TestClient, cid: int, moving: bool = False) -> None:
    r = c.post(
        f"/api/v1/cameras/{cid}/frames",
        headers=ADMIN,
        data={
            "captured_at": t0().isoformat(),
            **{k: str(v) for k, v in PTZ.items()},
            "moving": str(moving).lower(),
        },
        files={"file": ("f.jpg", jpeg(), "image/jpeg")},
    )
    assert r.status_code == 201, r.text


def test_each_camera_is_checked_once_per_period(db_url: str, tmp_path: Path) -> None:
    settings = make_settings(db_url, tmp_path, check_every_s=1.0)
    with TestClient(create_app(settings)) as c:
        factory = c.app.state.session_factory  # type: ignore[attr-defined]
        cid = make_site(c).camera_id
        _frame(c, cid, moving=True)
        assert checker.run_once(factory, settings) == 0  # a moving head's frame is not checked
        _frame(c, cid)
        # two checkers at once (two processes on PostgreSQL): one claims the camera
        got: list[int] = []
        barrier = threading.Barrier(2)

        def claim() -> None:
            with factory() as s:
                barrier.wait()
                got.extend(checker.claim(s, checker.datetime.now(checker.UTC), 1.0))

        threads = [threading.Thread(target=claim) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert got == [cid]
        time.sleep(1.1)
        _frame(c, cid)
        assert checker.run_once(factory, settings) == 1
        assert checker.run_once(factory, settings) == 0  # no new frame since
        time.sleep(1.1)
        assert checker.run_once(factory, settings) == 0  # due, but nothing new to look at
        _frame(c, cid)
        assert checker.run_once(factory, settings) == 1
        assert checker.run_once(factory, settings) == 0  # checked a moment ago
        with factory() as s:
            n = s.scalar(select(func.count(CameraCheck.id)).where(CameraCheck.camera_id == cid))
        assert n == 2
        h = c.get(f"/api/v1/cameras/{cid}/health", headers=ADMIN).json()
        assert h["latest_check"] is not None and h["online"] is True
        assert h["frames_per_minute"] > 0
