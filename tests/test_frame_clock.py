"""Frame times: a client clock cannot put a frame in the future, delete a camera's other
frames or pin "latest"; retention runs on the server's clock (issue 14, defect 8)."""

from __future__ import annotations

import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

from fastapi.testclient import TestClient

from app.db.frame_models import Frame
from app.main import create_app
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import jpeg, make_site, post_frame
from tests.test_spatial_api import PTZ


def _latest(client: TestClient, camera_id: int) -> str:
    """The id of the camera's latest frame."""
    r = client.get(f"/api/v1/cameras/{camera_id}/frames/latest", headers=ADMIN)
    assert r.status_code == 200, r.text
    return str(r.json()["frame_id"])


def test_a_frame_from_the_future_is_refused(client: TestClient) -> None:
    """Frames dated 2999 or a day ahead (past max_future_s) are a 422 naming captured_at and
    delete nothing; one a minute ahead is stored; a 2999 row already stored never counts as
    latest."""
    s = make_site(client)
    now = datetime.now(UTC)
    first = post_frame(client, s, now - timedelta(minutes=5))
    for ahead_of_now in ("2999-01-01T00:00:00+00:00", (now + timedelta(days=1)).isoformat()):
        form = {"captured_at": ahead_of_now, **{k: str(v) for k, v in PTZ.items()}}
        files = {"file": ("f.jpg", jpeg(), "image/jpeg")}
        url = f"/api/v1/cameras/{s.camera_id}/frames"
        r = client.post(url, headers=ADMIN, data=form, files=files)
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["loc"] == ["body", "captured_at"], r.text
        assert _latest(client, s.camera_id) == first
    ahead = post_frame(client, s, now + timedelta(seconds=60))
    assert _latest(client, s.camera_id) == ahead
    assert client.get(f"/api/v1/frames/{first}.jpg", headers=ADMIN).status_code == 200
    # a row from before the check (received two days ago, dated 2999) neither pins "latest"
    # nor survives the next frame's pruning
    with client.app.state.session_factory() as db:  # type: ignore[attr-defined]
        old = datetime.now(UTC) - timedelta(days=2)
        db.add(
            Frame(
                id="f" * 32,
                camera_id=s.camera_id,
                captured_at=datetime(2999, 1, 1, tzinfo=UTC),
                pan=0,
                tilt=0,
                zoom=1,
                width=1920,
                height=1080,
                bytes=3,
                jpeg=b"\xff\xd8\xff",
                created_at=old,
            )
        )
        db.commit()
    assert _latest(client, s.camera_id) == ahead
    post_frame(client, s, now)
    assert client.get(f"/api/v1/frames/{'f' * 32}.jpg", headers=ADMIN).status_code == 404


def test_frame_retention_runs_on_the_server_clock(db_url: str, tmp_path: Path) -> None:
    """A back-filled frame (captured 2 h ago) lives frame_ttl_s from its arrival, not from
    its capture time; frames received longer ago than that expire."""
    with TestClient(create_app(make_settings(db_url, tmp_path, frame_ttl_s=5))) as client:
        s = make_site(client)
        now = datetime.now(UTC)
        backfill = post_frame(client, s, now - timedelta(hours=2))
        recent = post_frame(client, s, now - timedelta(minutes=1))
        for f in (backfill, recent):
            assert client.get(f"/api/v1/frames/{f}.jpg", headers=ADMIN).status_code == 200
        time.sleep(5.5)
        newest = post_frame(client, s, datetime.now(UTC))
        status = {
            f: client.get(f"/api/v1/frames/{f}.jpg", headers=ADMIN).status_code
            for f in (backfill, recent, newest)
        }
        assert status == {backfill: 404, recent: 404, newest: 200}
