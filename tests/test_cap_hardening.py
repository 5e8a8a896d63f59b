"""The CAP feed after review: control characters neither reach a message nor are accepted
in names and notes; licences too small for 6 decimals, 50,000-point licences, unknown
uncertainty; resolved incidents' Cancel in the feed for 24 h; the root alias /alerts.cap.
Every message is checked against the OASIS CAP 1.2 schema."""

from __future__ import annotations

import math
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from lxml import etree
from shapely.geometry import Polygon, box, mapping
from sqlalchemy import create_engine
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm, Incident
from app.db.models import Mine
from app.main import create_app
from app.services import cap, cap_area, cap_feed, mine_import
from tests.conftest import ADMIN, make_settings
from tests.test_cap_feed import NS, SCHEMA, _feed, _incident, _info, _see, _single, _site, _valid

T = datetime(2026, 5, 1, 2, 0, 0, tzinfo=UTC)


@pytest.fixture
def pub(db_url: str, tmp_path: Path) -> Iterator[TestClient]:
    """A client of an app with query keys on and a public URL."""
    settings = make_settings(
        db_url, tmp_path, query_keys=True, public_url="https://pitwatch.example.org"
    )
    with TestClient(create_app(settings)) as c:
        yield c


def _doc(f: cap_area.Facts) -> etree._Element:
    doc = etree.fromstring(cap.document(f, cap.Origin("https://pw.example.cn")))
    assert SCHEMA.validate(doc), SCHEMA.error_log
    return doc


def _mine(area: Any, name: str = "Pit", licence: str = "L-1", mine_id: int = 5) -> Mine:
    return Mine(id=mine_id, name=name, licence_no=licence, licensed_area=area, updated_at=T)


def _alarm(semi_major_m: float | None) -> Alarm:
    unc = None if semi_major_m is None else {"semi_major_m": semi_major_m}
    return Alarm(id=1, latitude=46.43, longitude=8.07, last_seen_at=T, uncertainty=unc, camera_id=3)


def test_control_characters_in_stored_text_leave_the_messages_well_formed() -> None:
    """Names and notes stored before the API refused controls: dropped from the message."""
    area = mapping(box(8.06, 46.42, 8.08, 46.44))
    mine = _mine(area, name="X\x01Y\x0b\ufffe", licence="L\x1f-\ud8001")
    inc = _incident(mine_id=5, note="fined\x07\tin full\nnow")
    doc = _doc(cap_area.Facts(inc, mine, None, [_alarm(10.0)]))
    assert doc.findtext("cap:note", namespaces=NS) == "fined\tin full\nnow"
    info = _info(doc, "en-US")
    assert info.findtext("cap:area/cap:areaDesc", namespaces=NS) == "XY"
    assert "XY" in info.findtext("cap:headline", namespaces=NS)


def test_a_control_character_in_a_stored_name_keeps_the_feed_xml(
    pub: TestClient, db_url: str
) -> None:
    """The Atom side too (title, summary of an entry): the feed parses and validates."""
    c, s = pub, _site(pub)
    _see(c, s, "cross")
    with Session(create_engine(db_url)) as db:
        db.get(Mine, s.mine_id).name = "Bad\x01Pit"  # as an older version let it in
        db.commit()
    (entry,) = _feed(c, headers=ADMIN).findall("a:entry", NS)
    assert "BadPit" in entry.findtext("a:title", namespaces=NS)
    alert = _valid(entry.find("a:content/cap:alert", NS))
    assert _info(alert, "zh-CN").findtext("cap:area/cap:areaDesc", namespaces=NS) == "BadPit"


def test_the_api_refuses_control_characters_in_names_and_notes(pub: TestClient) -> None:
    c, s = pub, _site(pub)
    cases = [
        (f"/api/v1/mines/{s.mine_id}", "put", {"name": "X\u0001Y"}, "name"),
        (f"/api/v1/mines/{s.mine_id}", "put", {"licence_no": "L\nM"}, "licence_no"),
        (f"/api/v1/restricted-zones/{s.zone_id}", "put", {"name": "Z\u007f"}, "name"),
        (f"/api/v1/cameras/{s.camera_id}", "put", {"name": "cam\tB"}, "name"),
    ]
    _see(c, s, "cross")
    (inc,) = c.get("/api/v1/incidents", headers=ADMIN).json()["items"]
    base = f"/api/v1/incidents/{inc['id']}"
    cases.append((f"{base}/acknowledge", "post", {"note": "seen\u0000"}, "note"))
    cases.append(
        (f"{base}/resolve", "post", {"disposition": "confirmed", "note": "a\x1bb"}, "note")
    )
    for url, method, body, field in cases:
        r = getattr(c, method)(url, headers=ADMIN, json=body)
        assert r.status_code == 422, (url, body, r.text)
        (err,) = r.json()["detail"]
        assert err["loc"] == ["body", field] and "control character" in err["msg"], err
    # names stay as they were; a note may hold tabs and line breaks
    assert c.get(f"/api/v1/mines/{s.mine_id}", headers=ADMIN).json()["name"] != "X\u0001Y"
    r = c.post(f"{base}/acknowledge", headers=ADMIN, json={"note": "seen\tby\r\nme"})
    assert r.status_code == 200, r.text
    assert r.json()["note"] == "seen\tby\r\nme"


def test_names_read_from_files_lose_their_control_characters() -> None:
    rec = mine_import._mine_fields({"name": " Pit\x01 A\x7f", "licence_no": "C\x0b1"}, [])
    assert (rec["name"], rec["licence_no"]) == ("Pit A", "C1")


def test_a_licence_too_small_for_6_decimals_has_no_polygon() -> None:
    """Under 1e-6° the ring rounds to one point: no <polygon>; a sliver rounding to two
    distinct points neither; the circle remains and the alert validates."""
    tiny = box(8.0700001, 46.4300001, 8.0700003, 46.4300003)
    sliver = Polygon([(8.07, 46.43), (8.07001, 46.43), (8.0700100004, 46.4300000004)])
    assert cap_area.rings(mapping(tiny)) == [] and cap_area.rings(mapping(sliver)) == []
    doc = _doc(cap_area.Facts(_incident(mine_id=5), _mine(mapping(tiny)), None, [_alarm(4.0)]))
    area = _info(doc, "en-US").find("cap:area", NS)
    assert area.find("cap:polygon", NS) is None
    assert area.findtext("cap:circle", namespaces=NS) == "46.430000,8.070000 0.0098"
    # a small licence that does survive has no repeated points and is closed
    (ring,) = cap_area.rings(mapping(box(8.07, 46.43, 8.070003, 46.430003)))
    pts = ring.split(" ")
    assert len(pts) == 5 and pts[0] == pts[-1] and len(set(pts)) == 4


def test_circle_radius_floor_and_unknown_uncertainty() -> None:
    """A sub-metre uncertainty gets a 1 m circle, never 0.0000; none known: no circle."""
    f = cap_area.Facts(_incident(), None, None, [_alarm(0.01)])
    circle = _info(_doc(f), "zh-CN").findtext("cap:area/cap:circle", namespaces=NS)
    assert circle == "46.430000,8.070000 0.0010"
    f = cap_area.Facts(_incident(), None, None, [_alarm(None)])
    assert _info(_doc(f), "en-US").find("cap:area/cap:circle", NS) is None


def _jagged(n: int) -> Polygon:
    """A rough n-point licence outline (like a surveyed boundary): star-shaped, so simple."""
    pts = []
    for i in range(n):
        a = 2 * math.pi * i / n
        r = 0.05 * (1 + 0.1 * math.sin(7 * a)) + 5e-4 * ((i * 7919) % 13 - 6) / 6
        pts.append((8.0 + r * math.cos(a), 46.0 + r * math.sin(a)))
    return Polygon(pts)


def test_a_50000_point_licence_is_simplified_near_the_limit_once_per_version() -> None:
    """The tolerance is bisected (close to 500 points, not a tenth of them) and the result
    kept across requests by (kind, id, updated_at) in a bounded LRU."""
    big = _jagged(50_001)
    assert big.is_valid and len(big.exterior.coords) > 50_000
    area = mapping(big)
    key = ("Mine", 999_001, T)
    first = cap_area.cached_rings(key, area)
    (ring,) = first
    pts = ring.split(" ")
    assert 0.8 * cap_area.POLYGON_MAX_POINTS <= len(pts) <= cap_area.POLYGON_MAX_POINTS
    shape = Polygon([(float(x), float(y)) for y, x in (p.split(",") for p in pts)])
    assert (
        shape.is_valid and shape.symmetric_difference(big).area / big.area < 0.03
    )  # the noise is ±1 %
    again = cap_area.cached_rings(key, area)  # not simplified again: the kept list itself
    assert again is first and again == [ring]
    # a new version is computed again; the cache keeps at most RINGS_CACHED versions
    small = mapping(box(8.0, 46.0, 8.1, 46.1))
    assert cap_area.cached_rings(("Mine", 999_001, T + timedelta(1)), small) != [ring]
    for i in range(cap_area.RINGS_CACHED):
        cap_area.cached_rings(("Zone", 999_002 + i, T), small)
    assert len(cap_area._RINGS) <= cap_area.RINGS_CACHED
    assert (key, cap_area._fingerprint(area)) not in cap_area._RINGS  # the oldest evicted


def test_resolved_incidents_stay_in_the_feed_as_cancel_for_24_hours(
    pub: TestClient, db_url: str
) -> None:
    c, s = pub, _site(pub)
    _see(c, s, "cross")
    (inc,) = c.get("/api/v1/incidents", headers=ADMIN).json()["items"]
    r = c.post(
        f"/api/v1/incidents/{inc['id']}/resolve", headers=ADMIN, json={"disposition": "confirmed"}
    )
    assert r.status_code == 200, r.text
    (entry,) = _feed(c, headers=ADMIN).findall("a:entry", NS)
    alert = _valid(entry.find("a:content/cap:alert", NS))
    assert alert.findtext("cap:msgType", namespaces=NS) == "Cancel"
    assert alert.findtext("cap:references", namespaces=NS)
    info = _info(alert, "en-US")
    assert info.findtext("cap:responseType", namespaces=NS) == "AllClear"
    assert etree.tostring(_single(c, inc["id"], headers=ADMIN)) == etree.tostring(alert)
    with Session(create_engine(db_url)) as db:  # resolved 25 h ago: out of the feed
        row = db.get(Incident, inc["id"])
        row.resolved_at = datetime.now(UTC) - cap_feed.CANCEL_KEPT - timedelta(hours=1)
        db.commit()
    assert _feed(c, headers=ADMIN).findall("a:entry", NS) == []
    cancel = _single(c, inc["id"], headers=ADMIN)  # its own URL still answers
    assert cancel.findtext("cap:msgType", namespaces=NS) == "Cancel"


def test_root_alias_serves_the_feed(pub: TestClient) -> None:
    c, s = pub, _site(pub)
    _see(c, s, "cross")
    assert c.get("/alerts.cap").status_code == 401
    root = c.get("/alerts.cap", headers=ADMIN)
    assert root.status_code == 200 and root.headers["content-type"].startswith(
        "application/atom+xml"
    )
    assert root.content == c.get("/api/v1/alerts.cap", headers=ADMIN).content
    r = c.post("/api/v1/api-keys", headers=ADMIN, json={"name": "gw", "scopes": ["read"]})
    key = r.json()["key"]
    feed = etree.fromstring(c.get("/alerts.cap", params={"key": key}).content)
    (entry,) = feed.findall("a:entry", NS)
    _valid(entry.find("a:content/cap:alert", NS))
    assert "/alerts.cap" not in c.get("/openapi.json").json()["paths"]  # the API's path is
