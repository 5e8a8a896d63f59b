"""Incidents over the API on real databases: episodes of one machine or mine group into one
incident, near_boundary is a warning inside it, acknowledged incidents alert again only
when they get worse, the workflow reaches the alarms, bulk actions, undo, webhooks."""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from app.db.webhook_models import OutboxMessage
from tests.conftest import ADMIN
from tests.ingest_helpers import PTZ, Site, batch, box, fast_alarms, make_site, t0

# two more ground points of the licence square's east edge (about lon 8.0650): 77 m inside,
# in a 150 m warning band, and 115 m outside (the cross-border spot is 384 m outside)
EXTRA = {"near": (8.0640, 46.430), "out": (8.0665, 46.430)}


def _site(c: TestClient) -> Site:
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    r = c.put(f"/api/v1/mines/{s.mine_id}", headers=ADMIN, json={"warning_band_m": 150})
    assert r.status_code == 200, r.text
    res = c.post(
        f"/api/v1/cameras/{s.camera_id}/project",
        headers=ADMIN,
        json={"ptz": PTZ, "points": [list(p) for p in EXTRA.values()]},
    ).json()["results"]
    s.px.update({k: (q["u"], q["v"]) for k, q in zip(EXTRA, res, strict=True)})
    return s


def _see(c: TestClient, s: Site, spot: str, at: datetime, track: str = "ex-1") -> dict[str, Any]:
    """One excavator at a spot; its detection."""
    body = batch(s, [{"class": "excavator", "bbox": box(s.px[spot]), "track_id": track}], at)
    r = c.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]


def _incidents(c: TestClient, **q: Any) -> list[dict[str, Any]]:
    r = c.get("/api/v1/incidents", headers=ADMIN, params=q)
    assert r.status_code == 200, r.text
    return r.json()["items"]


def _messages(db_url: str, prefix: str = "incident.") -> list[tuple[str, dict[str, Any]]]:
    engine = create_engine(db_url)
    with Session(engine) as s:
        msgs = list(s.scalars(select(OutboxMessage).order_by(OutboxMessage.id)))
    engine.dispose()
    return [(m.event_type, m.payload["data"]) for m in msgs if m.event_type.startswith(prefix)]


def test_excursions_of_one_machine_are_one_incident(hooked: TestClient, db_url: str) -> None:
    c, s, t = hooked, _site(hooked), t0()
    near = _see(c, s, "near", t)
    assert near["relation"] == "near_boundary" and near["alarm_id"]
    (inc,) = _incidents(c)
    assert (inc["level"], inc["status"], inc["needs_action"]) == ("warning", "open", False)
    cross = _see(c, s, "cross", t + timedelta(seconds=20))
    assert cross["relation"] == "cross_border" and cross["alarm_id"] != near["alarm_id"]
    (inc,) = _incidents(c)
    assert (inc["level"], inc["kind"], inc["needs_action"]) == ("violation", "cross_border", True)
    assert set(inc["kinds"]) == {"near_boundary", "cross_border"}
    assert inc["episode_count"] == 2 and inc["ongoing"] is True
    assert inc["max_distance_outside_m"] > 300
    _see(c, s, "cross", t + timedelta(seconds=50))
    inside = _see(c, s, "inside", t + timedelta(seconds=80))
    assert inside["relation"] == "inside" and inside["alarm_id"] is None
    (inc,) = _incidents(c)
    assert inc["ongoing"] is False and inc["ended_at"] is not None
    assert inc["time_outside_s"] == pytest.approx(30.0)  # cross-border from +20 s to +50 s
    # the supervisor acknowledges; the machine goes out again 10 minutes later: same
    # incident, ongoing again, no new alert (not further out than at the alert)
    r = c.post(f"/api/v1/incidents/{inc['id']}/acknowledge", headers=ADMIN, json={"note": "seen"})
    assert r.status_code == 200 and r.json()["status"] == "acknowledged", r.text
    again = _see(c, s, "cross", t + timedelta(minutes=10))
    (inc,) = _incidents(c)
    assert (inc["status"], inc["ongoing"], inc["episode_count"]) == ("acknowledged", True, 3)
    detail = c.get(f"/api/v1/incidents/{inc['id']}", headers=ADMIN).json()
    ids = [a["id"] for a in detail["alarms"]]
    assert ids == sorted([near["alarm_id"], cross["alarm_id"], again["alarm_id"]])
    assert {a["incident_id"] for a in detail["alarms"]} == {inc["id"]}
    assert [e["action"] for e in detail["audit"]][:2] == ["incident.escalate", "incident.end"]
    # webhooks: per-alarm messages stay, and the incident's own: one escalation alerted
    types = [ty for ty, _ in _messages(db_url)]
    assert types.count("incident.raised") == 0 and types.count("incident.escalated") == 1
    assert types.count("incident.ended") == 1 and types.count("incident.acknowledged") == 1
    raised = _messages(db_url, "alarm.raised")
    assert [ty for ty, _ in raised] == ["alarm.raised"] * 3
    # each alarm is announced naming its incident (a receiver or page groups by it)
    assert {d["alarm"]["incident_id"] for _, d in raised} == {inc["id"]}
    body = dict(_messages(db_url))["incident.escalated"]
    assert body["incident"]["id"] == inc["id"] and body["mine"]["id"] == s.mine_id
    assert body["incident"]["url"].endswith(f"/api/v1/incidents/{inc['id']}")


def test_an_acknowledged_incident_alerts_again_when_it_gets_worse(
    hooked: TestClient, db_url: str
) -> None:
    c, s, t = hooked, _site(hooked), t0()
    first = _see(c, s, "out", t)
    (inc,) = _incidents(c)
    assert inc["needs_action"] and 100 < inc["max_distance_outside_m"] < 140
    c.post(f"/api/v1/incidents/{inc['id']}/acknowledge", headers=ADMIN, json={})
    assert _incidents(c, needs_action=True) == []
    _see(c, s, "out", t + timedelta(seconds=30))
    assert _incidents(c)[0]["status"] == "acknowledged"
    worse = _see(c, s, "cross", t + timedelta(seconds=60))  # 384 m: far beyond 115 + 50 m
    assert worse["alarm_id"] == first["alarm_id"]  # the same episode, now further out
    (inc,) = _incidents(c)
    assert (inc["status"], inc["needs_action"]) == ("open", True)
    types = [ty for ty, _ in _messages(db_url)]
    assert types == ["incident.raised", "incident.acknowledged", "incident.escalated"]


def test_other_machines_join_within_the_gap_and_other_kinds_do_not(client: TestClient) -> None:
    c, s, t = client, _site(client), t0() - timedelta(hours=1)
    _see(c, s, "cross", t, track="ex-1")
    _see(c, s, "cross", t + timedelta(minutes=5), track="ex-2")  # same mine, within 15 min
    for k in range(3):  # a restricted zone (the global rule: 3 detections, 10 s)
        _see(c, s, "zone", t + timedelta(minutes=6, seconds=10 * k), track="ex-3")
    _see(c, s, "cross", t + timedelta(minutes=40), track="ex-4")  # after the gap
    items = sorted(_incidents(c), key=lambda i: i["id"])
    assert [(i["kind"], len(i["track_ids"])) for i in items] == [
        ("cross_border", 2),
        ("restricted_zone", 1),
        ("cross_border", 1),
    ]
    assert _incidents(c, level="warning") == []
    assert len(_incidents(c, mine_id=s.mine_id)) == 2


def test_resolve_reaches_the_alarms_and_undo_puts_them_back(client: TestClient) -> None:
    c, s, t = client, _site(client), t0()
    a1 = _see(c, s, "near", t)["alarm_id"]
    a2 = _see(c, s, "cross", t + timedelta(seconds=10))["alarm_id"]
    (inc,) = _incidents(c)
    c.post(f"/api/v1/alarms/{a1}/acknowledge", headers=ADMIN, json={})
    r = c.post(
        f"/api/v1/incidents/{inc['id']}/resolve",
        headers=ADMIN,
        json={"disposition": "confirmed", "note": "fined <b>"},
    )
    assert r.status_code == 200 and r.json()["disposition"] == "confirmed", r.text
    for a in (a1, a2):
        got = c.get(f"/api/v1/alarms/{a}", headers=ADMIN).json()["alarm"]
        assert (got["status"], got["disposition"], got["note"]) == (
            "resolved",
            "confirmed",
            "fined <b>",
        )
    again = c.post(
        f"/api/v1/incidents/{inc['id']}/resolve", headers=ADMIN, json={"disposition": "confirmed"}
    )
    assert again.status_code == 409
    # a new excursion does not join a resolved incident
    _see(c, s, "cross", t + timedelta(seconds=60), track="ex-9")
    assert len(_incidents(c)) == 2
    r = c.post(f"/api/v1/incidents/{inc['id']}/undo-resolve", headers=ADMIN, json={})
    assert r.status_code == 200 and r.json()["status"] == "open", r.text
    statuses = {
        a: c.get(f"/api/v1/alarms/{a}", headers=ADMIN).json()["alarm"]["status"] for a in (a1, a2)
    }
    assert statuses == {a1: "acknowledged", a2: "open"}
    assert c.post(f"/api/v1/incidents/{inc['id']}/undo-resolve", headers=ADMIN).status_code == 409


def test_bulk_actions_report_each_incident(client: TestClient) -> None:
    c, s, t = client, _site(client), t0()
    _see(c, s, "cross", t, track="a")
    for k in range(3):
        _see(c, s, "zone", t + timedelta(seconds=5 + 10 * k), track="b")
    i1, i2 = sorted(i["id"] for i in _incidents(c))
    r = c.post("/api/v1/incidents/bulk", headers=ADMIN, json={"ids": [i1, i2], "action": "resolve"})
    assert r.status_code == 422 and "disposition" in r.text
    r = c.post("/api/v1/incidents/bulk", headers=ADMIN, json={"ids": [i1], "action": "acknowledge"})
    assert r.status_code == 200 and r.json()["errors"] == [], r.text
    # i1 is acknowledged now: acknowledging both again changes i2 and reports i1
    r = c.post(
        "/api/v1/incidents/bulk",
        headers=ADMIN,
        json={"ids": [i1, i2, i2, 999999], "action": "acknowledge", "note": "shift 2"},
    )
    assert r.status_code == 200, r.text
    out = r.json()
    assert [i["id"] for i in out["items"]] == [i2]
    assert [(e["id"], e["status"]) for e in out["errors"]] == [(i1, 409), (999999, 404)]
    r = c.post(
        "/api/v1/incidents/bulk",
        headers=ADMIN,
        json={"ids": [i1, i2], "action": "resolve", "disposition": "false_positive"},
    )
    assert {i["status"] for i in r.json()["items"]} == {"resolved"}
    assert _incidents(c, status="resolved", needs_action=False)[0]["note"] == "shift 2"
    assert (
        c.post(
            "/api/v1/incidents/bulk", headers=ADMIN, json={"ids": [], "action": "resolve"}
        ).status_code
        == 422
    )


def test_worse_after_a_decision_is_not_lost(client: TestClient) -> None:
    """Acknowledged, then worse: open again, and an undo of a later resolution puts it back
    to open (not to the acknowledgement the escalation undid)."""
    c, s, t = client, _site(client), t0()
    _see(c, s, "out", t)
    (inc,) = _incidents(c)
    c.post(f"/api/v1/incidents/{inc['id']}/acknowledge", headers=ADMIN, json={})
    _see(c, s, "cross", t + timedelta(seconds=30))
    (inc,) = _incidents(c)
    assert (inc["status"], inc["acknowledged_at"]) == ("open", None)
    r = c.post(
        f"/api/v1/incidents/{inc['id']}/resolve", headers=ADMIN, json={"disposition": "confirmed"}
    )
    assert r.status_code == 200, r.text
    r = c.post(f"/api/v1/incidents/{inc['id']}/undo-resolve", headers=ADMIN)
    assert r.status_code == 200 and r.json()["status"] == "open", r.text


def test_worse_after_a_resolution_opens_a_new_incident(client: TestClient) -> None:
    """Resolved, then worse: the episode goes on in a new incident that needs action."""
    c2, s2, t = client, _site(client), t0()
    first = _see(c2, s2, "out", t, track="ex-2")
    resolved = next(i for i in _incidents(c2) if first["track_id"] in i["track_ids"])
    r = c2.post(
        f"/api/v1/incidents/{resolved['id']}/resolve",
        headers=ADMIN,
        json={"disposition": "false_positive"},
    )
    assert r.status_code == 200, r.text
    worse = _see(c2, s2, "cross", t + timedelta(seconds=30), track="ex-2")
    assert worse["alarm_id"] == first["alarm_id"]  # the same episode, 270 m further out
    now = next(i for i in _incidents(c2, needs_action=True) if first["track_id"] in i["track_ids"])
    assert now["id"] != resolved["id"] and now["max_distance_outside_m"] > 300
    alarm = c2.get(f"/api/v1/alarms/{first['alarm_id']}", headers=ADMIN).json()["alarm"]
    assert alarm["incident_id"] == now["id"]
    assert _incidents(c2, status="resolved")[0]["id"] == resolved["id"]
