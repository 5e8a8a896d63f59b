"""Undo of a disposition: the resolver may put an alarm back within the window (to open or
acknowledged), audited and announced; others get 403, a late or second undo 409, and two
undos at once put it back once."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.webhook_models import OutboxMessage
from app.main import create_app
from app.services import alarms as alarm_service
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import fast_alarms, make_site, raise_alarm


def _alarms(client: TestClient, n: int = 1) -> list[int]:
    """`n` open cross-border alarms (one per track); their ids."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    ids = [raise_alarm(client, s, f"t{k}")["alarm_id"] for k in range(n)]
    assert all(ids)
    return [int(i) for i in ids]


def _resolve(client: TestClient, alarm_id: int, headers: dict[str, str] = ADMIN) -> None:
    """Resolve as confirmed."""
    r = client.post(
        f"/api/v1/alarms/{alarm_id}/resolve",
        headers=headers,
        json={"disposition": "confirmed", "note": "fined"},
    )
    assert r.status_code == 200 and r.json()["status"] == "resolved", r.text


def _undo(client: TestClient, alarm_id: int, headers: dict[str, str] = ADMIN, **kw: Any) -> Any:
    """POST undo-resolve."""
    return client.post(f"/api/v1/alarms/{alarm_id}/undo-resolve", headers=headers, **kw)


def test_undo_puts_back_open_and_acknowledged(hooked: TestClient, db_url: str) -> None:
    """From open and from acknowledged: back to that status, disposition and resolver gone,
    audited as alarm.resolve_undo, announced as a forced alarm.updated; a second undo is
    409, and so is an undo of an alarm never resolved."""
    c = hooked
    opened, acked = _alarms(c, 2)
    assert _undo(c, opened).status_code == 409  # not resolved
    r = c.post(f"/api/v1/alarms/{acked}/acknowledge", headers=ADMIN, json={"note": "crew"})
    assert r.status_code == 200, r.text
    for alarm_id, before in ((opened, "open"), (acked, "acknowledged")):
        _resolve(c, alarm_id)
        r = _undo(c, alarm_id) if alarm_id == opened else _undo(c, alarm_id, json={"note": "oops"})
        assert r.status_code == 200, r.text
        a = r.json()
        assert a["status"] == before
        assert (a["disposition"], a["resolved_by"], a["resolved_at"]) == (None, None, None)
        trail = c.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()["audit"]
        assert trail[-1]["action"] == "alarm.resolve_undo"
        assert trail[-1]["details"]["status"] == before
        assert trail[-1]["details"]["disposition"] == "confirmed"
        again = _undo(c, alarm_id)
        assert again.status_code == 409 and before in again.json()["detail"], again.text
    assert c.get(f"/api/v1/alarms/{acked}", headers=ADMIN).json()["alarm"]["note"] == "oops"
    listed = c.get("/api/v1/alarms", headers=ADMIN, params={"status": "resolved"}).json()
    assert listed["items"] == []

    engine = create_engine(db_url)
    with Session(engine) as s:
        msgs = list(s.scalars(select(OutboxMessage).order_by(OutboxMessage.id)))
    engine.dispose()
    msgs = [m for m in msgs if m.event_type.startswith("alarm.")]  # incident.* go too
    # the last message of each alarm: alarm.updated, sent although one came just before
    last = {m.payload["data"]["alarm"]["id"]: m for m in msgs}
    assert {i: (m.event_type, m.payload["data"]["alarm"]["status"]) for i, m in last.items()} == {
        opened: ("alarm.updated", "open"),
        acked: ("alarm.updated", "acknowledged"),
    }
    assert [m.event_type for m in msgs if m.payload["data"]["alarm"]["id"] == opened][-2:] == [
        "alarm.resolved",
        "alarm.updated",
    ]


def test_only_the_resolver_may_undo(client: TestClient) -> None:
    """Another operator gets 403 and the alarm stays resolved; a read key cannot undo."""
    (alarm_id,) = _alarms(client)
    _resolve(client, alarm_id)
    for scopes, status in ((["read", "operate"], 403), (["read"], 403)):
        key = client.post(
            "/api/v1/api-keys", headers=ADMIN, json={"name": "k", "scopes": scopes}
        ).json()["key"]
        r = _undo(client, alarm_id, {"Authorization": f"Bearer {key}"})
        assert r.status_code == status, r.text
    al = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()["alarm"]
    assert al["status"] == "resolved" and al["disposition"] == "confirmed"


def test_undo_after_the_window_is_refused(db_url: str, tmp_path: Path) -> None:
    """With PITWATCH_RESOLVE_UNDO_S=0.5: an undo 0.7 s later is 409 naming the window."""
    with TestClient(create_app(make_settings(db_url, tmp_path, resolve_undo_s=0.5))) as c:
        assert c.get("/api/v1/auth/ui-config", headers=ADMIN).json()["resolve_undo_s"] == 0.5
        (alarm_id,) = _alarms(c)
        _resolve(c, alarm_id)
        time.sleep(0.7)
        r = _undo(c, alarm_id)
        assert r.status_code == 409 and "within 0.5 s" in r.json()["detail"], r.text
        assert c.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()["alarm"]["status"] == (
            "resolved"
        )


def test_two_undos_at_once_put_back_once(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Both requests have read the alarm as resolved before either writes: one is 200, the
    other 409, and the trail has one alarm.resolve_undo."""
    (alarm_id,) = _alarms(client)
    _resolve(client, alarm_id)
    both_read = threading.Barrier(2, timeout=20)
    load = alarm_service.get_alarm

    def get_then_wait(session: Session, i: int) -> Alarm:
        """Load, then wait for the other request to have loaded too."""
        a = load(session, i)
        both_read.wait()
        return a

    with monkeypatch.context() as m, ThreadPoolExecutor(2) as ex:
        m.setattr(alarm_service, "get_alarm", get_then_wait)
        answers: list[httpx.Response] = list(ex.map(lambda _: _undo(client, alarm_id), range(2)))
    assert sorted(r.status_code for r in answers) == [200, 409], [r.text for r in answers]
    trail = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()["audit"]
    assert [e["action"] for e in trail].count("alarm.resolve_undo") == 1
