"""The physics through the API (issue 21 §1): each stored detection's verdict and measured
values in GET /detections with a `plausibility` filter; each site track's speed,
acceleration and hint in GET /tracks; a truck standing 10 minutes inside a licence hinted
`suspected_excavator`, which raises an alarm only where the mine's rule says so."""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Any, get_args

from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select, update
from sqlalchemy.orm import Session

from app.api.physics_schemas import HintName, PlausibilityFilter, PlausibilityName
from app.db.detection_models import Detection
from app.db.event_models import LiveEvent
from app.rules.physics import IMPLAUSIBLE, SUSPECTED_EXCAVATOR, UNJUDGED, Plausibility
from tests.conftest import ADMIN
from tests.ingest_helpers import Site, batch, box, fast_alarms, make_site, t0

STEP_S = 30  # a batch every 30 s of capture time
STILL_BATCHES = 24  # 11.5 minutes: past the 10 minutes of standing that give the hint


def _post(client: TestClient, site: Site, objs: list[dict[str, Any]], t: datetime) -> list[dict]:
    r = client.post("/api/v1/detections", headers=ADMIN, json=batch(site, objs, t))
    assert r.status_code == 201, r.text
    return r.json()["detections"]


def _listed(client: TestClient, query: str = "") -> list[dict[str, Any]]:
    r = client.get(f"/api/v1/detections?limit=500{query}", headers=ADMIN)
    assert r.status_code == 200, r.text
    return r.json()["items"]


def test_the_literals_are_the_rules_own() -> None:
    assert set(get_args(PlausibilityName)) == {p.value for p in Plausibility}
    assert get_args(HintName) == (SUSPECTED_EXCAVATOR,)
    assert get_args(PlausibilityFilter) == (*get_args(PlausibilityName), IMPLAUSIBLE, UNJUDGED)


def test_listing_shows_physics_and_filters_by_plausibility(client: TestClient, db_url: str) -> None:
    s = make_site(client)
    t = t0()
    ok, big = _post(
        client,
        s,
        [
            {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "ok"},
            {"class": "excavator", "bbox": box(s.px["cross"], 300, 200), "track_id": "big"},
        ],
        t,
    )
    assert ok["plausibility"] == "plausible" and big["plausibility"] == "too_large", (ok, big)
    rows = {d["id"]: d for d in _listed(client)}
    assert set(rows) == {ok["id"], big["id"]}
    good, bad = rows[ok["id"]], rows[big["id"]]
    assert good["plausibility"] == "plausible" and good["physics"]["reason"] is None
    assert bad["plausibility"] == "too_large"
    # the measured values are the ingest answer's, stored: 300 px is 75 times 4 px
    assert bad["physics"] == big["physics"] and good["physics"] == ok["physics"]
    w_ok, w_big = good["physics"]["width_m"], bad["physics"]["width_m"]
    assert 2.5 <= w_ok <= 11.0 and abs(w_big / w_ok - 75.0) < 75.0 * 0.05, (w_ok, w_big)
    assert "wide" in bad["physics"]["reason"] and "excavator" in bad["physics"]["reason"]
    assert bad["physics"]["metres_per_px"] > 0 and bad["physics"]["speed_updates"] == 1
    # the large one raised no alarm though it stands cross-border
    assert bad["relation"] == "cross_border" and bad["alarm_id"] is None

    def ids(q: str) -> set[int]:
        return {d["id"] for d in _listed(client, q)}

    assert ids("&plausibility=plausible") == {ok["id"]}
    assert ids("&plausibility=too_large") == {big["id"]}
    assert ids("&plausibility=implausible") == {big["id"]}
    assert ids("&plausibility=too_fast&plausibility=airborne") == set()
    assert ids("&plausibility=plausible&plausibility=implausible") == {ok["id"], big["id"]}
    assert ids("&plausibility=too_small&camera_id=" + str(s.camera_id)) == set()
    # a detection stored before the physics has no verdict: `unjudged` finds it
    (old,) = _post(
        client, s, [{"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "old"}], t
    )
    eng = create_engine(db_url)
    with eng.begin() as conn:
        conn.execute(update(Detection).where(Detection.id == old["id"]).values(plausibility=None))
    eng.dispose()
    assert ids("&plausibility=unjudged") == {old["id"]}
    assert ids("&plausibility=plausible&plausibility=unjudged") == {ok["id"], old["id"]}
    assert ids("&plausibility=plausible") == {ok["id"]}
    assert ids("&plausibility=implausible") == {big["id"]}
    assert ids("&plausibility=implausible&plausibility=unjudged") == {big["id"], old["id"]}
    # the OGC collection carries the verdict and the measured values flat
    r = client.get("/ogc/collections/detections/items", headers=ADMIN)
    assert r.status_code == 200, r.text
    props = {f["id"]: f["properties"] for f in r.json()["features"]}
    assert props[big["id"]]["plausibility"] == "too_large"
    assert props[big["id"]]["physics_width_m"] == w_big
    assert props[big["id"]]["physics_reason"] == bad["physics"]["reason"]
    assert props[ok["id"]]["physics_reason"] is None


def test_a_bad_plausibility_filter_names_the_parameter(client: TestClient) -> None:
    for bad in ("huge", "PLAUSIBLE", ""):
        r = client.get(f"/api/v1/detections?plausibility={bad}", headers=ADMIN)
        assert r.status_code == 422, (bad, r.text)
        locs = [e["loc"] for e in r.json()["detail"]]
        assert any(loc[:2] == ["query", "plausibility"] for loc in locs), (bad, locs)


def test_vocabulary_has_the_verdicts_and_the_hint(client: TestClient) -> None:
    v = client.get("/api/v1/vocabulary", headers=ADMIN).json()
    assert [t["value"] for t in v["plausibility"]] == [p.value for p in Plausibility]
    assert {t["value"]: t["label"] for t in v["plausibility"]}["too_fast"] == (
        "too fast for its class"
    )
    assert v["hints"] == [{"value": SUSPECTED_EXCAVATOR, "label": "suspected excavator"}]
    assert "track.hinted" in v["live_events"]


def _floor_above(client: TestClient, site: Site) -> None:
    """A licence floor 50 m above the ground at the `inside` spot: an excavator digging
    there is below the floor."""
    probe = _post(
        client, site, [{"class": "excavator", "bbox": box(site.px["inside"])}], t0() - timedelta(1)
    )[0]
    assert probe["relation"] == "inside", probe
    floor = round(probe["height_m"] + 50.0)
    r = client.put(
        f"/api/v1/mines/{site.mine_id}",
        headers=ADMIN,
        json={"min_elevation_m": floor, "max_elevation_m": floor + 2000},
    )
    assert r.status_code == 200, r.text


def _stand(client: TestClient, site: Site, start: datetime, n: int) -> list[dict[str, Any]]:
    """A truck standing at the `inside` spot, one batch every STEP_S; its detections."""
    truck = {"class": "truck", "bbox": box(site.px["inside"]), "track_id": "digger"}
    return [
        _post(client, site, [truck], start + timedelta(seconds=STEP_S * k))[0] for k in range(n)
    ]


def _site_track(client: TestClient, start: datetime, sid: int) -> dict[str, Any]:
    since = (start - timedelta(minutes=1)).isoformat().replace("+00:00", "Z")
    r = client.get("/api/v1/tracks", headers=ADMIN, params={"since": since})
    assert r.status_code == 200, r.text
    got = {tr["id"]: tr for tr in r.json()["items"]}
    assert sid in got, got
    one = client.get(f"/api/v1/tracks/{sid}", headers=ADMIN)
    assert one.status_code == 200, one.text
    assert {k: one.json()[k] for k in ("hint", "hint_since", "speed_mps")} == {
        k: got[sid][k] for k in ("hint", "hint_since", "speed_mps")
    }
    return got[sid]


def _hinted_events(db_url: str) -> list[dict[str, Any]]:
    eng = create_engine(db_url)
    with Session(eng) as db:
        rows = db.scalars(select(LiveEvent).order_by(LiveEvent.id))
        evs = [e for row in rows for e in row.events]
    eng.dispose()
    return [e["data"] for e in evs if e["type"] == "track.hinted"]


def test_a_truck_standing_in_the_licence_is_hinted_and_raises_no_alarm(
    client: TestClient, db_url: str
) -> None:
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    _floor_above(client, s)
    start = t0()
    dets = _stand(client, s, start, STILL_BATCHES)
    assert all(d["relation"] == "ignored" and d["alarm_id"] is None for d in dets), dets
    assert all(d["plausibility"] == "plausible" for d in dets)
    hinted = [k for k, d in enumerate(dets) if d["physics"].get("hint") == SUSPECTED_EXCAVATOR]
    assert hinted, [d["physics"] for d in dets]
    first = hinted[0]
    # standing from the second sighting on: hinted once 600 s of standing have passed
    assert 600 / STEP_S <= first <= 600 / STEP_S + 3, first
    assert hinted == list(range(first, STILL_BATCHES))
    tr = _site_track(client, start, dets[-1]["site_track_id"])
    assert tr["hint"] == SUSPECTED_EXCAVATOR
    assert datetime.fromisoformat(tr["hint_since"]) == start + timedelta(seconds=STEP_S * first)
    assert tr["speed_mps"] is not None and tr["speed_mps"] <= 0.3, tr
    assert tr["speed_sigma_mps"] > 0 and tr["accel_mps2"] is not None
    # sightings 30 s apart are a sparse path: the speed filter starts again at each one
    # (RESTART_S), the standing is measured from where the truck stopped
    assert tr["accel_sigma_mps2"] > 0 and tr["speed_updates"] == 1
    assert tr["open_alarm_ids"] == []
    assert client.get("/api/v1/alarms", headers=ADMIN).json()["items"] == []
    # one live event when the track got the hint, naming its detection
    evs = _hinted_events(db_url)
    assert [(e["hint"], e["detection_id"], e["class"]) for e in evs] == [
        (SUSPECTED_EXCAVATOR, dets[first]["id"], "truck")
    ]
    # the scene does alarm an excavator there: the hint alone changed nothing
    exc = {"class": "excavator", "bbox": box(s.px["inside"]), "track_id": "real"}
    d = _post(client, s, [exc], start + timedelta(seconds=STEP_S * STILL_BATCHES))[0]
    assert d["relation"] == "below_floor" and d["alarm_id"] is not None, d
    # the truck drives off (40 px, some 40 m in 30 s): the hint is cleared, and said so live
    u, v = s.px["inside"]
    off = {"class": "truck", "bbox": box((u + 40, v)), "track_id": "digger"}
    moved = _post(client, s, [off], start + timedelta(seconds=STEP_S * (STILL_BATCHES + 1)))[0]
    assert moved["plausibility"] == "plausible" and moved["physics"]["hint"] is None, moved
    assert _site_track(client, start, moved["site_track_id"])["hint"] is None
    evs = _hinted_events(db_url)
    assert [(e["hint"], e["detection_id"]) for e in evs[1:]] == [(None, moved["id"])], evs


def test_with_the_mines_rule_a_hinted_truck_is_judged_as_an_excavator(
    client: TestClient,
) -> None:
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    _floor_above(client, s)
    r = client.put(
        f"/api/v1/mines/{s.mine_id}", headers=ADMIN, json={"suspected_excavator_alarms": True}
    )
    assert r.status_code == 200 and r.json()["suspected_excavator_alarms"] is True, r.text
    assert client.get(f"/api/v1/mines/{s.mine_id}", headers=ADMIN).json()[
        "suspected_excavator_alarms"
    ]
    start = t0()
    dets = _stand(client, s, start, STILL_BATCHES)
    hinted = [k for k, d in enumerate(dets) if d["physics"].get("hint")]
    assert hinted, [d["physics"] for d in dets]
    first = hinted[0]
    # until the track carries the hint the truck is only a truck; from the next batch on
    # the rule judges it as an excavator below the floor, and one detection opens the alarm
    assert all(d["relation"] == "ignored" and d["alarm_id"] is None for d in dets[: first + 1])
    after = dets[first + 1 :]
    assert after and all(d["relation"] == "below_floor" for d in after), after
    assert "suspected_excavator" in after[0]["reason"]
    alarm = after[0]["alarm_id"]
    assert alarm is not None and all(d["alarm_id"] == alarm for d in after)
    a = client.get(f"/api/v1/alarms/{alarm}", headers=ADMIN).json()["alarm"]
    assert a["kind"] == "below_floor" and a["mine_id"] == s.mine_id
    tr = _site_track(client, start, dets[-1]["site_track_id"])
    assert tr["hint"] == SUSPECTED_EXCAVATOR and tr["open_alarm_ids"] == [alarm]
    # turned off again: the hinted truck is a truck once more (the open alarm goes on
    # until it ends as usual, but no new detection feeds it)
    r = client.put(
        f"/api/v1/mines/{s.mine_id}", headers=ADMIN, json={"suspected_excavator_alarms": False}
    )
    assert r.status_code == 200 and r.json()["suspected_excavator_alarms"] is False
    d = _stand(client, s, start + timedelta(seconds=STEP_S * STILL_BATCHES), 1)[0]
    assert d["relation"] == "ignored" and d["alarm_id"] is None, d
