"""Tracks and the alarm lifecycle over HTTP: inertia and dwell, episodes, workflow,
evidence, exports and statistics."""

from __future__ import annotations

import csv
import io
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import numpy as np
from fastapi.testclient import TestClient

from app.main import create_app
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import batch, box, fast_alarms, make_site, post_frame, t0


def _post(client: TestClient, body: dict) -> list[dict]:  # type: ignore[type-arg]
    """Post a batch; its detections."""
    r = client.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"]


def _key(client: TestClient, scopes: list[str]) -> dict[str, str]:
    """Headers of a new API key."""
    r = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "k", "scopes": scopes})
    return {"Authorization": f"Bearer {r.json()['key']}"}


def test_alarm_opens_after_inertia_and_dwell_then_workflow(client: TestClient) -> None:
    """3 detections over 12 s open one cross_border alarm; later ones update it; back
    inside ends the episode; acknowledge and resolve are audited."""
    s = make_site(client)
    t = t0()
    frame = post_frame(client, s, t + timedelta(seconds=12))
    # 8 x 5 px: an 8 x 5 m machine at the cross spot's 1.95 km (its outline is checked below)
    obj = {"class": "excavator", "bbox": box(s.px["cross"], 8, 5), "track_id": "exc-7"}
    got = [_post(client, batch(s, [obj], t + timedelta(seconds=6 * k)))[0] for k in range(3)]
    assert [g["alarm_id"] for g in got[:2]] == [None, None]
    alarm_id = got[2]["alarm_id"]
    assert alarm_id is not None and len({g["track_id"] for g in got}) == 1
    fourth = _post(client, batch(s, [obj], t + timedelta(seconds=18), frame_id=frame))[0]
    assert fourth["alarm_id"] == alarm_id
    a = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()
    al = a["alarm"]
    assert al["kind"] == "cross_border" and al["mine_id"] == s.mine_id and al["status"] == "open"
    assert al["detection_count"] == 4 and len(a["detections"]) == 4
    assert 350 < al["max_distance_outside_m"] < 420 and al["ended_at"] is None
    assert al["evidence_frame_id"] == frame and a["evidence_url"]
    assert len(a["track_path"]["coordinates"]) == 4
    assert [e["action"] for e in a["audit"]] == ["alarm.raise"]
    assert a["detections"][0]["class"] == "excavator"

    # back inside: the episode ends; a new excursion is a new alarm
    inside = {**obj, "bbox": box(s.px["inside"])}
    _post(client, batch(s, [inside], t + timedelta(seconds=24)))
    al = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()["alarm"]
    assert al["ended_at"] is not None and al["end_reason"] == "back_inside"

    # workflow: a read key may not, an operate key may; every step is in the trail
    read, op = _key(client, ["read"]), _key(client, ["read", "operate"])
    url = f"/api/v1/alarms/{alarm_id}"
    assert client.post(f"{url}/acknowledge", headers=read, json={}).status_code == 403
    r = client.post(f"{url}/acknowledge", headers=op, json={"note": "crew sent"})
    assert r.status_code == 200 and r.json()["status"] == "acknowledged"
    assert client.post(f"{url}/acknowledge", headers=op, json={}).status_code == 409
    bad = client.post(f"{url}/resolve", headers=op, json={"disposition": "maybe"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "disposition"]
    r = client.post(
        f"{url}/resolve", headers=op, json={"disposition": "confirmed", "note": "fined"}
    )
    assert r.status_code == 200 and r.json()["disposition"] == "confirmed"
    assert (
        client.post(f"{url}/resolve", headers=op, json={"disposition": "confirmed"}).status_code
        == 409
    )
    trail = client.get(url, headers=ADMIN).json()["audit"]
    assert [e["action"] for e in trail] == [
        "alarm.raise",
        "alarm.episode_end",
        "alarm.acknowledge",
        "alarm.resolve",
    ]
    assert trail[2]["details"]["note"] == "crew sent" and trail[3]["actor"].startswith("key:")

    # evidence: the frame with the box (orange) and the licence boundary (green) drawn
    ev = client.get(f"{url}/evidence.jpg", headers=ADMIN)
    assert ev.status_code == 200 and ev.headers["content-type"] == "image/jpeg"
    img = cv2.imdecode(np.frombuffer(ev.content, np.uint8), cv2.IMREAD_COLOR).astype(int)
    x1, y1, x2, _ = (int(round(c)) for c in obj["bbox"])
    edge = img[y1 - 1 : y1 + 2, x1 + 2 : x2 - 2]
    assert (np.abs(edge - [0, 200, 255]).sum(axis=2) < 120).mean() > 0.5
    green = (img[:, :, 1] > 150) & (img[:, :, 0] < 110) & (img[:, :, 2] < 110)
    assert green.sum() > 500


def test_short_or_interrupted_streaks_open_nothing(client: TestClient) -> None:
    """2 detections, or 3 within 5 s, or a streak broken by 'uncertain', open no alarm."""
    s = make_site(client)
    t = t0()
    cross = {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "a"}
    for k in range(2):
        assert (
            _post(client, batch(s, [cross], t + timedelta(seconds=10 * k)))[0]["alarm_id"] is None
        )
    quick = {**cross, "track_id": "b"}
    for k in range(3):
        assert _post(client, batch(s, [quick], t + timedelta(seconds=2 * k)))[0]["alarm_id"] is None
    mixed = {**cross, "track_id": "c"}
    edge = {**mixed, "bbox": box(s.px["edge"])}
    seq = [mixed, mixed, edge, mixed, mixed]
    out = [_post(client, batch(s, [o], t + timedelta(seconds=6 * k)))[0] for k, o in enumerate(seq)]
    assert out[2]["relation"] == "uncertain"
    assert all(o["alarm_id"] is None for o in out)
    assert client.get("/api/v1/alarms", headers=ADMIN).json()["items"] == []


def test_per_mine_rules_and_server_side_tracks(client: TestClient) -> None:
    """A mine with inertia 1 and no dwell alarms at once; detections without track ids are
    linked by distance and class."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    t = t0()
    a = {"class": "excavator", "bbox": box(s.px["cross"])}
    b = {"class": "bulldozer", "bbox": box(s.px["cross"])}
    first = _post(client, batch(s, [a, b], t))
    assert (
        first[0]["alarm_id"]
        and first[1]["alarm_id"]
        and first[0]["track_id"] != first[1]["track_id"]
    )
    moved = {**a, "bbox": box((s.px["cross"][0] + 1, s.px["cross"][1]))}
    second = _post(client, batch(s, [moved], t + timedelta(seconds=5)))[0]
    assert second["track_id"] == first[0]["track_id"] and second["alarm_id"] == first[0]["alarm_id"]
    far_later = _post(client, batch(s, [moved], t + timedelta(seconds=500)))[0]
    assert far_later["track_id"] != first[0]["track_id"]  # outside the 60 s gate


def test_unseen_episode_ends_and_a_new_one_opens(db_url: str, tmp_path: Path) -> None:
    """With a 60 s episode timeout, a track seen again after 5 min gets a second alarm."""
    app = create_app(
        make_settings(db_url, tmp_path, episode_timeout_s=60, alarm_inertia=1, alarm_min_dwell_s=0)
    )
    with TestClient(app) as client:
        s = make_site(client)
        t = t0()
        obj = {"class": "excavator", "bbox": box(s.px["far"]), "track_id": "z"}
        one = _post(client, batch(s, [obj], t))[0]
        two = _post(client, batch(s, [obj], t + timedelta(seconds=300)))[0]
        assert one["alarm_id"] and two["alarm_id"] and one["alarm_id"] != two["alarm_id"]
        first = client.get(f"/api/v1/alarms/{one['alarm_id']}", headers=ADMIN).json()["alarm"]
        assert first["end_reason"] == "unseen"
        assert first["ended_at"].startswith((t + timedelta(seconds=60)).strftime("%Y-%m-%dT%H:%M"))


def test_list_filters_pagination_exports_and_stats(client: TestClient) -> None:
    """Filters by kind, mine, status and time; cursors; CSV (formula-safe) and GeoJSON;
    per-mine per-day counts."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    t = t0()
    objs = [
        {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": f"c{i}"} for i in range(3)
    ]
    objs.append({"class": "excavator", "bbox": box(s.px["zone"]), "track_id": "z"})
    objs.append({"class": "excavator", "bbox": box(s.px["far"]), "track_id": "f"})
    for k in range(3):  # the zone and illegal ones need the global inertia of 3
        _post(client, batch(s, objs, t + timedelta(seconds=6 * k)))
    every = client.get("/api/v1/alarms", headers=ADMIN).json()["items"]
    assert sorted(a["kind"] for a in every) == ["cross_border"] * 3 + [
        "illegal_mining",
        "restricted_zone",
    ]
    q = lambda **p: client.get("/api/v1/alarms", headers=ADMIN, params=p).json()  # noqa: E731
    assert len(q(kind="cross_border")["items"]) == 3
    assert len(q(mine_id=s.mine_id)["items"]) == 3
    assert q(status="resolved")["items"] == []
    assert (
        len(
            q(
                since=(t - timedelta(seconds=1)).isoformat(),
                until=(t + timedelta(hours=1)).isoformat(),
            )["items"]
        )
        == 5
    )
    assert q(since=(t + timedelta(hours=1)).isoformat())["items"] == []
    page1 = q(limit=2)
    page2 = q(limit=2, cursor=page1["next_cursor"])
    page3 = q(limit=2, cursor=page2["next_cursor"])
    ids = [a["id"] for p in (page1, page2, page3) for a in p["items"]]
    assert ids == sorted(ids, reverse=True) and len(set(ids)) == 5 and page3["next_cursor"] is None
    assert (
        client.get("/api/v1/alarms", headers=ADMIN, params={"kind": "nonsense"}).status_code == 422
    )

    aid = every[0]["id"]
    client.post(
        f"/api/v1/alarms/{aid}/acknowledge", headers=ADMIN, json={"note": '=HYPERLINK("x")'}
    )
    text = client.get("/api/v1/alarms/export.csv", headers=ADMIN).text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) == 5 and {r["kind"] for r in rows} >= {"cross_border", "restricted_zone"}
    noted = next(r for r in rows if r["id"] == str(aid))
    assert noted["note"].startswith("'=")
    gj = client.get("/api/v1/alarms/export.geojson", headers=ADMIN, params={"kind": "cross_border"})
    assert gj.headers["content-type"].startswith("application/geo+json")
    feats = gj.json()["features"]
    assert len(feats) == 3 and feats[0]["geometry"]["type"] == "Point"
    assert abs(feats[0]["geometry"]["coordinates"][0] - 8.07) < 0.001

    st = client.get("/api/v1/stats/alarms", headers=ADMIN, params={"days": 30}).json()
    assert len(st["days"]) == 30 and st["days"][-1] == datetime.now(UTC).date().isoformat()
    by = {x["mine_id"]: x for x in st["series"]}
    assert by[s.mine_id]["total"] == 3 and sum(by[s.mine_id]["counts"]) == 3
    assert by[None]["total"] == 2
    assert client.get("/api/v1/alarms/999", headers=ADMIN).status_code == 404
    assert client.get(f"/api/v1/alarms/{aid}/evidence.jpg", headers=ADMIN).status_code == 404


def test_evidence_frames_never_expire(db_url: str, tmp_path: Path) -> None:
    """With a 1 s frame lifetime, the alarm's evidence frame outlives later frames."""
    app = create_app(
        make_settings(db_url, tmp_path, frame_ttl_s=1, alarm_inertia=1, alarm_min_dwell_s=0)
    )
    with TestClient(app) as client:
        s = make_site(client)
        t = t0()
        first = post_frame(client, s, t)
        obj = {"class": "excavator", "bbox": box(s.px["far"]), "track_id": "e"}
        alarm_id = _post(client, batch(s, [obj], t + timedelta(seconds=2)))[0]["alarm_id"]
        assert (
            client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()["alarm"][
                "evidence_frame_id"
            ]
            == first
        )
        time.sleep(1.5)  # frames expire by server receive time
        second = post_frame(client, s, t + timedelta(seconds=120))
        time.sleep(1.5)
        third = post_frame(client, s, t + timedelta(seconds=240))
        status = {
            f: client.get(f"/api/v1/frames/{f}.jpg", headers=ADMIN).status_code
            for f in (first, second, third)
        }
        assert status == {first: 200, second: 404, third: 200}
        assert (
            client.get(f"/api/v1/alarms/{alarm_id}/evidence.jpg", headers=ADMIN).status_code == 200
        )


def test_announcements_of_one_batch_carry_the_alarm_as_it_stood_at_each_step(
    db_url: str, tmp_path: Path
) -> None:
    """A client track seen twice in one batch: raised with one detection, then updated with
    two; raised then ended when the second is back inside (announcements are made after the
    batch is stored, each with the alarm as it stood at its step)."""
    settings = make_settings(db_url, tmp_path, webhook_allow_private=True)
    with TestClient(create_app(settings)) as client:
        _one_batch_twice(client, db_url)


def _one_batch_twice(client: TestClient, db_url: str) -> None:
    """The body of the test above, on an app that may enqueue to a local address."""
    from sqlalchemy import create_engine, select
    from sqlalchemy.orm import Session

    from app.db.event_models import LiveEvent
    from app.db.webhook_models import OutboxMessage

    s = make_site(client)
    fast_alarms(client, s.mine_id)
    hook = client.post(
        "/api/v1/webhooks",
        headers=ADMIN,
        json={"url": "http://127.0.0.1:9/hook", "event_types": ["alarm.raised", "alarm.updated"]},
    )
    assert hook.status_code == 201, hook.text
    cross = {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "twice"}
    inside = {"class": "excavator", "bbox": box(s.px["inside"]), "track_id": "back"}
    t = t0()
    r = client.post("/api/v1/detections", headers=ADMIN, json=batch(s, [cross, cross], t))
    assert r.status_code == 201, r.text
    first = r.json()["detections"]
    assert first[0]["alarm_id"] == first[1]["alarm_id"] is not None
    back = [{**cross, "track_id": "back"}, inside]
    r = client.post("/api/v1/detections", headers=ADMIN, json=batch(s, back, t))
    assert r.status_code == 201, r.text
    eng = create_engine(db_url)
    with Session(eng) as db:
        live = [
            e for row in db.scalars(select(LiveEvent).order_by(LiveEvent.id)) for e in row.events
        ]
        hooks = list(db.scalars(select(OutboxMessage).order_by(OutboxMessage.id)))
    eng.dispose()
    steps = [
        (e["type"], e["data"]["detection_count"], e["data"]["ended_at"] is None)
        for e in live
        if e["type"].startswith("alarm.")
    ]
    assert steps == [
        ("alarm.raised", 1, True),
        ("alarm.updated", 2, True),
        ("alarm.raised", 1, True),
        ("alarm.updated", 1, False),  # the end
    ], steps
    raised = [m.payload["data"]["alarm"] for m in hooks if m.event_type == "alarm.raised"]
    assert [(a["detection_count"], a["ended_at"]) for a in raised] == [(1, None), (1, None)]


def test_evidence_label_of_a_box_at_the_right_edge_stays_in_the_picture(
    client: TestClient,
) -> None:
    """The box's label (class, relation, distance on black) is moved left to fit, rather
    than running off the frame."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    t = t0()
    post_frame(client, s, t)
    u, v = s.px["cross"]
    edge_box = [1903.0, v - 5, 1915.0, v]  # a 12 x 5 m machine at 1.95 km
    obj = {"class": "excavator", "bbox": edge_box, "ground_point": [u, v], "track_id": "edge"}
    r = client.post("/api/v1/detections", headers=ADMIN, json=batch(s, [obj], t))
    assert r.status_code == 201, r.text
    alarm_id = r.json()["detections"][0]["alarm_id"]
    assert alarm_id is not None
    ev = client.get(f"/api/v1/alarms/{alarm_id}/evidence.jpg", headers=ADMIN)
    assert ev.status_code == 200
    img = cv2.imdecode(np.frombuffer(ev.content, np.uint8), cv2.IMREAD_COLOR).astype(int)
    y1 = int(round(edge_box[1]))
    # left of the box, on the label's row: the label's black ground (the frame is 60..120)
    strip = img[y1 - 14 : y1 - 9, 1820:1870]
    assert (strip.max(axis=2) < 40).mean() > 0.5, strip.mean()


def test_csv_export_leaves_empty_text_empty_and_still_guards_formulas(
    client: TestClient,
) -> None:
    """An alarm without a note exports an empty note cell (not a lone apostrophe); a note
    that looks like a formula is still quoted."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    objs = [
        {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": f"n{i}"} for i in range(2)
    ]
    _post(client, batch(s, objs, t0()))
    plain, formula = sorted(
        a["id"] for a in client.get("/api/v1/alarms", headers=ADMIN).json()["items"]
    )
    r = client.post(f"/api/v1/alarms/{formula}/acknowledge", headers=ADMIN, json={"note": "=1+1"})
    assert r.status_code == 200, r.text
    text = client.get("/api/v1/alarms/export.csv", headers=ADMIN).text
    rows = {r["id"]: r for r in csv.DictReader(io.StringIO(text))}
    assert rows[str(plain)]["note"] == ""
    assert rows[str(formula)]["note"] == "'=1+1"
    assert "'" not in {v for r in rows.values() for v in r.values()}
