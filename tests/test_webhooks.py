"""Webhooks against a real receiver that verifies with the `standardwebhooks` package."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from tests.conftest import ADMIN, ROOT, make_settings
from tests.ingest_helpers import batch, box, fast_alarms, make_site, raise_alarm, t0
from tests.receiver import Receiver
from tests.servers import free_port, server_env

FAST = {
    "webhook_allow_private": True,
    "webhook_retry_schedule_s": "0,0.3,0.6,1,1,1,1,1",
    "webhook_poll_s": 0.1,
}


@pytest.fixture
def app_client(db_url: str, tmp_path: Path) -> Iterator[TestClient]:
    """An app whose in-process worker retries fast and may call localhost."""
    with TestClient(create_app(make_settings(db_url, tmp_path, **FAST))) as c:
        yield c


def _hook(c: TestClient, rec: Receiver, types: list[str] | None = None, **kw) -> dict:  # type: ignore[no-untyped-def,type-arg]
    """Register the receiver; give it the secret."""
    r = c.post(
        "/api/v1/webhooks",
        headers=ADMIN,
        json={"url": rec.url, "event_types": types or ["*"], **kw},
    )
    assert r.status_code == 201, r.text
    rec.secret = r.json()["secret"]
    return r.json()


def test_crud_secret_once_ssrf_and_signed_lifecycle(
    app_client: TestClient, db_url: str, tmp_path: Path
) -> None:
    """Alarm raised, acknowledged, resolved arrive signed; a retried message keeps its id."""
    c = app_client
    rec = Receiver().start()
    try:
        ep = _hook(c, rec, ["alarm.raised", "alarm.acknowledged", "alarm.resolved"])
        assert ep["secret"].startswith("whsec_")
        listed = c.get("/api/v1/webhooks", headers=ADMIN).json()["items"]
        assert len(listed) == 1 and "secret" not in listed[0]
        assert "secret" not in c.get(f"/api/v1/webhooks/{ep['id']}", headers=ADMIN).json()
        # the first try of the first message fails: the retry carries the same webhook-id
        seen: set[str] = set()

        def flaky(r: dict) -> tuple[int, dict]:  # type: ignore[type-arg]
            if r["id"] not in seen:
                seen.add(r["id"])
                return 500, {}
            return 204, {}

        rec.answer = flaky
        s = make_site(c)
        fast_alarms(c, s.mine_id)
        alarm_id = raise_alarm(c, s, "w")["alarm_id"]
        c.post(f"/api/v1/alarms/{alarm_id}/acknowledge", headers=ADMIN, json={"note": "on it"})
        c.post(
            f"/api/v1/alarms/{alarm_id}/resolve", headers=ADMIN, json={"disposition": "confirmed"}
        )
        assert rec.wait(lambda r: len(r.accepted()) == 3, 15), (rec.got, rec.bad)
        assert rec.bad == []
        types = [m["type"] for m in rec.accepted()]
        assert sorted(types) == ["alarm.acknowledged", "alarm.raised", "alarm.resolved"]
        raised = next(m for m in rec.accepted() if m["type"] == "alarm.raised")
        data = raised["payload"]["data"]
        assert data["alarm"]["id"] == alarm_id and data["alarm"]["kind"] == "cross_border"
        assert data["mine"]["licence_no"] == "AL-1" and data["camera"]["name"] == "Eggishorn"
        assert data["alarm"]["url"].endswith(f"/api/v1/alarms/{alarm_id}")
        assert 350 < data["alarm"]["max_distance_outside_m"] < 420
        ids = [r["id"] for r in rec.got]
        assert len(ids) == 6 and len(set(ids)) == 3  # each message failed once, then landed
        for _ in range(100):  # the worker records an attempt just after the receiver answers
            log = c.get(f"/api/v1/webhooks/{ep['id']}/deliveries", headers=ADMIN).json()["items"]
            if len(log) == 6:
                break
            time.sleep(0.05)
        assert sorted(a["status_code"] for a in log) == [204, 204, 204, 500, 500, 500]
        assert all(a["duration_ms"] >= 0 and a["worker"] for a in log)
    finally:
        rec.stop()
    # URLs that reach inside are refused unless allowed
    with TestClient(create_app(make_settings(db_url, tmp_path / "strict"))) as strict:
        for url in (
            "http://127.0.0.1:9/x",
            "http://localhost/x",
            "http://10.1.2.3/x",
            "http://169.254.169.254/latest",
            "http://[::1]/x",
            "ftp://example.com/x",
        ):
            r = strict.post(
                "/api/v1/webhooks", headers=ADMIN, json={"url": url, "event_types": ["*"]}
            )
            assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "url"], (
                url,
                r.text,
            )


def test_receiver_down_for_50_alarms_then_back(app_client: TestClient) -> None:
    """All 50 arrive once the receiver is back; no alarm under two message ids."""
    c = app_client
    rec = Receiver()
    _hook(c, rec, ["alarm.raised"])
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    objs = [
        {
            "class": "excavator",
            "bbox": box((s.px["cross"][0] + 40 * (i % 10), s.px["cross"][1])),
            "track_id": f"d{i}",
        }
        for i in range(50)
    ]
    for k in range(5):
        r = c.post(
            "/api/v1/detections", headers=ADMIN, json=batch(s, objs[10 * k : 10 * k + 10], t0())
        )
        assert r.status_code == 201
    alarms = c.get("/api/v1/alarms", headers=ADMIN, params={"limit": 100}).json()["items"]
    assert len(alarms) == 50
    time.sleep(1.0)  # the worker tries and fails while nobody listens
    rec.start()
    try:
        assert rec.wait(lambda r: len(r.accepted()) >= 50, 20), len(rec.accepted())
        time.sleep(0.5)
        got = rec.accepted()
        per_alarm: dict[int, set[str]] = defaultdict(set)
        for m in got:
            per_alarm[m["payload"]["data"]["alarm"]["id"]].add(m["id"])
        assert len(per_alarm) == 50 and all(len(v) == 1 for v in per_alarm.values())
        assert rec.bad == []
    finally:
        rec.stop()


def test_410_disables_and_429_retry_after_is_honoured(app_client: TestClient) -> None:
    """A 429 with Retry-After: 2 waits at least 2 s (the schedule says 0.3 s); 410 disables."""
    c = app_client
    rec = Receiver().start()
    try:
        ep = _hook(c, rec)
        calls: list[float] = []

        def busy(r: dict) -> tuple[int, dict]:  # type: ignore[type-arg]
            calls.append(r["at"])
            return (429, {"Retry-After": "2"}) if len(calls) == 1 else (200, {})

        rec.answer = busy
        c.post(f"/api/v1/webhooks/{ep['id']}/test", headers=ADMIN)
        assert rec.wait(lambda r: len(r.accepted()) == 1, 10)
        assert calls[1] - calls[0] >= 2.0
        rec.answer = lambda r: (410, {})
        m = c.post(f"/api/v1/webhooks/{ep['id']}/test", headers=ADMIN).json()
        assert rec.wait(lambda r: r.got[-1]["answered"] == 410, 10)
        time.sleep(0.3)
        state = c.get(f"/api/v1/webhooks/{ep['id']}", headers=ADMIN).json()
        assert state["enabled"] is False and "410" in state["disabled_reason"]
        msgs = {
            x["id"]: x
            for x in c.get(f"/api/v1/webhooks/{ep['id']}/messages", headers=ADMIN).json()["items"]
        }
        assert msgs[m["id"]]["status"] == "failed"
        n = len(rec.got)
        c.post(f"/api/v1/webhooks/{ep['id']}/test", headers=ADMIN)
        time.sleep(0.6)
        assert len(rec.got) == n  # disabled: nothing is sent
        # enabling again and resending the failed message delivers it, same id
        rec.answer = lambda r: (200, {})
        c.put(f"/api/v1/webhooks/{ep['id']}", headers=ADMIN, json={"enabled": True})
        r = c.post(f"/api/v1/webhooks/{ep['id']}/messages/{m['id']}/resend", headers=ADMIN)
        assert r.status_code == 200
        assert rec.wait(
            lambda r: any(x["id"] == m["msg_id"] and x["answered"] == 200 for x in r.got), 10
        )
    finally:
        rec.stop()


def test_rotation_signs_with_both_secrets_during_grace(app_client: TestClient) -> None:
    """After rotation both old and new secrets verify; the new one is shown once."""
    c = app_client
    rec = Receiver().start()
    try:
        ep = _hook(c, rec)
        old = rec.secret
        r = c.post(
            f"/api/v1/webhooks/{ep['id']}/rotate-secret", headers=ADMIN, json={"grace_s": 3600}
        )
        new = r.json()["secret"]
        assert new != old and r.json()["previous_secret_until"]
        rec.secret = new
        c.post(f"/api/v1/webhooks/{ep['id']}/test", headers=ADMIN)
        assert rec.wait(lambda r: len(r.accepted()) == 1, 10)
        rec.secret = old
        c.post(f"/api/v1/webhooks/{ep['id']}/test", headers=ADMIN)
        assert rec.wait(lambda r: len(r.accepted()) == 2, 10) and rec.bad == []
        assert len(rec.got[-1]["signature"].split(" ")) == 2
    finally:
        rec.stop()


def test_slow_receiver_does_not_hold_up_ingest(app_client: TestClient) -> None:
    """While a delivery hangs in the receiver, detection batches still complete."""
    c = app_client
    release = threading.Event()
    rec = Receiver().start()
    try:
        _hook(c, rec, ["alarm.raised"])
        in_flight = threading.Event()

        def stuck(r: dict) -> tuple[int, dict]:  # type: ignore[type-arg]
            in_flight.set()
            release.wait(10)
            return 200, {}

        rec.answer = stuck
        s = make_site(c)
        fast_alarms(c, s.mine_id)
        obj = {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "slow"}
        c.post("/api/v1/detections", headers=ADMIN, json=batch(s, [obj], t0()))
        assert in_flight.wait(10)
        for k in range(5):  # the receiver is still holding the first delivery
            r = c.post(
                "/api/v1/detections",
                headers=ADMIN,
                json=batch(s, [{**obj, "track_id": f"s{k}"}], t0() + timedelta(seconds=k)),
            )
            assert r.status_code == 201
        assert not release.is_set() and len(rec.got) == 0
    finally:
        release.set()
        rec.stop()


def _serve(env: dict[str, str], port: int) -> subprocess.Popen:  # type: ignore[type-arg]
    """A `pitwatch serve` process; waits until it answers."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port)],
        env=env,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    for _ in range(200):
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.1)
    proc.kill()
    pytest.fail("server did not start")


def _fast_env(db_url: str, tmp_path: Path) -> dict[str, str]:
    """Server environment with fast retries to localhost."""
    return server_env(
        db_url, tmp_path, **{f"PITWATCH_{k.upper()}": str(v) for k, v in FAST.items()}
    )


def test_sigkill_with_pending_messages_loses_nothing(db_url: str, tmp_path: Path) -> None:
    """Messages pending when the process is SIGKILLed are delivered after a restart."""
    env = _fast_env(db_url, tmp_path)
    rec = Receiver()
    port = free_port()
    proc = _serve(env, port)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as c:
            _hook(c, rec, ["alarm.raised"])  # type: ignore[arg-type]
            s = make_site(c)  # type: ignore[arg-type]
            fast_alarms(c, s.mine_id)
            objs = [
                {
                    "class": "excavator",
                    "bbox": box((s.px["cross"][0] + 30 * i, s.px["cross"][1])),
                    "track_id": f"k{i}",
                }
                for i in range(12)
            ]
            assert (
                c.post("/api/v1/detections", headers=ADMIN, json=batch(s, objs, t0())).status_code
                == 201
            )
        time.sleep(0.5)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        rec.start()
        proc = _serve(env, free_port())
        assert rec.wait(lambda r: len({m["id"] for m in r.accepted()}) == 12, 60), len(
            rec.accepted()
        )
        assert rec.bad == []
    finally:
        proc.kill()
        proc.wait()
        rec.stop()


def test_two_workers_on_postgresql_deliver_200_messages_exactly_once(
    pg_url: str, tmp_path: Path
) -> None:
    """`pitwatch worker` twice on one database: 200 messages, each delivered once."""
    rec = Receiver().start()
    settings = make_settings(pg_url, tmp_path, run_worker=False, **FAST)
    with TestClient(create_app(settings)) as c:
        ep = _hook(c, rec)
        for _ in range(200):
            assert c.post(f"/api/v1/webhooks/{ep['id']}/test", headers=ADMIN).status_code == 202
    env = _fast_env(pg_url, tmp_path)
    workers = [
        subprocess.Popen(
            [sys.executable, "-m", "app.cli", "worker", "--name", f"w{i}"],
            env=env,
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for i in range(2)
    ]
    try:
        assert rec.wait(lambda r: len(r.accepted()) >= 200, 60), len(rec.accepted())
        time.sleep(1.0)
        ids = [m["id"] for m in rec.got]
        assert len(ids) == 200 and len(set(ids)) == 200 and rec.bad == []
    finally:
        for w in workers:
            w.terminate()
        for w in workers:
            w.wait(timeout=20)
        rec.stop()
    with TestClient(create_app(settings)) as c:
        log = c.get(
            f"/api/v1/webhooks/{ep['id']}/deliveries", headers=ADMIN, params={"limit": 500}
        ).json()["items"]
        assert len(log) == 200 and {a["worker"] for a in log} == {"w0", "w1"}


def test_mine_filter_dead_letters_and_camera_offline(db_url: str, tmp_path: Path) -> None:
    """A mine filter keeps other mines' alarms away; a message failing every try goes dead;
    a camera silent past the limit sends camera.offline once."""
    settings = make_settings(
        db_url, tmp_path, **{**FAST, "webhook_retry_schedule_s": "0,0.1", "camera_offline_s": 1.0}
    )
    every, other, failing = Receiver().start(), Receiver().start(), Receiver().start()
    failing.answer = lambda r: (500, {})
    try:
        with TestClient(create_app(settings)) as c:
            s = make_site(c)
            fast_alarms(c, s.mine_id)
            _hook(c, every, ["alarm.raised", "camera.offline"])
            _hook(c, other, ["*"], mine_ids=[s.expired_id])
            dead = _hook(c, failing, ["alarm.raised"])
            obj = {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "f"}
            c.post("/api/v1/detections", headers=ADMIN, json=batch(s, [obj], t0()))
            assert every.wait(lambda r: any(m["type"] == "alarm.raised" for m in r.accepted()), 10)
            assert every.wait(
                lambda r: any(m["type"] == "camera.offline" for m in r.accepted()), 10
            )
            offline = [m for m in every.accepted() if m["type"] == "camera.offline"]
            assert offline[0]["payload"]["data"]["camera"]["id"] == s.camera_id
            assert failing.wait(lambda r: len(r.got) == 2, 10)
            time.sleep(1.5)
            assert len(failing.got) == 2  # two tries, then dead
            msgs = c.get(f"/api/v1/webhooks/{dead['id']}/messages", headers=ADMIN).json()["items"]
            assert [m["status"] for m in msgs] == ["dead"] and msgs[0]["attempts"] == 2
            assert len([m for m in every.accepted() if m["type"] == "camera.offline"]) == 1
            assert other.got == []
    finally:
        for r in (every, other, failing):
            r.stop()
