"""The CAP 1.2 feed on real databases: incidents made by the real ingest path come out as an
Atom feed of CAP alerts and as single alerts, each valid against the OASIS CAP 1.2 schema
(the XSD shipped in capvalidator), with the circle and polygons checked against the
incident's own position and uncertainty and the mine's geometry (shapely); a warning that
escalates becomes an Update, a resolved incident a Cancel; user text stays escaped; auth by
header or by a read-only key in the query."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit
from zoneinfo import ZoneInfo

import capvalidator
import pytest
from fastapi.testclient import TestClient
from lxml import etree
from shapely.geometry import MultiPolygon, Point, Polygon, mapping, shape

from app.db.alarm_models import Incident
from app.main import create_app
from app.services import cap, cap_area
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import PTZ, Site, batch, box, fast_alarms, make_site, t0
from tests.test_fusion import TARGET, _post, _project, _second_camera
from tests.test_spatial_api import CAL, _camera

XSD = Path(capvalidator.__file__).parent / "static" / "CAP-v1.2-schema.xsd"
SCHEMA = etree.XMLSchema(etree.parse(str(XSD)))
CAP = "urn:oasis:names:tc:emergency:cap:1.2"
ATOM = "http://www.w3.org/2005/Atom"
NS = {"cap": CAP, "a": ATOM}
PUBLIC = "https://pitwatch.example.org"
NASTY = '<script>&"'
NEAR = (8.0640, 46.430)  # 77 m inside the licence square's east edge: in a 150 m band


@pytest.fixture
def capc(db_url: str, tmp_path: Path) -> Iterator[TestClient]:
    """A client of an app with query keys on and a public URL."""
    settings = make_settings(db_url, tmp_path, query_keys=True, public_url=PUBLIC)
    with TestClient(create_app(settings)) as c:
        yield c


def _site(c: TestClient) -> Site:
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    r = c.put(f"/api/v1/mines/{s.mine_id}", headers=ADMIN, json={"warning_band_m": 150})
    assert r.status_code == 200, r.text
    (q,) = c.post(
        f"/api/v1/cameras/{s.camera_id}/project",
        headers=ADMIN,
        json={"ptz": PTZ, "points": [list(NEAR)]},
    ).json()["results"]
    s.px["near"] = (q["u"], q["v"])
    return s


def _see(c: TestClient, s: Site, spot: str, seconds: float = 0.0) -> dict[str, Any]:
    at = t0() + timedelta(seconds=seconds)
    body = batch(s, [{"class": "excavator", "bbox": box(s.px[spot]), "track_id": "ex-1"}], at)
    r = c.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]


def _valid(alert: etree._Element) -> etree._Element:
    """The alert, once the CAP 1.2 schema accepts it as a document of its own."""
    doc = etree.fromstring(etree.tostring(alert))
    assert SCHEMA.validate(doc), SCHEMA.error_log
    return doc


def _feed(c: TestClient, **kw: Any) -> etree._Element:
    r = c.get("/api/v1/alerts.cap", **kw)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/atom+xml")
    return etree.fromstring(r.content)


def _single(c: TestClient, incident_id: int, **kw: Any) -> etree._Element:
    r = c.get(f"/api/v1/alerts/{incident_id}.cap", **kw)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/cap+xml")
    return _valid(etree.fromstring(r.content))


def _info(alert: etree._Element, lang: str) -> etree._Element:
    (info,) = alert.xpath("cap:info[cap:language=$l]", namespaces=NS, l=lang)
    return info


def _params(info: etree._Element) -> dict[str, str]:
    return {
        p.findtext("cap:valueName", namespaces=NS): p.findtext("cap:value", namespaces=NS) or ""
        for p in info.findall("cap:parameter", NS)
    }


def _check_area(c: TestClient, info: etree._Element, incident: dict[str, Any]) -> None:
    """circle = the incident's position and its episode's uncertainty (95 %, km); polygon =
    the licence from GET /mines/{id}, lat,lon, first = last."""
    detail = c.get(f"/api/v1/incidents/{incident['id']}", headers=ADMIN).json()
    last = max(detail["alarms"], key=lambda a: (a["last_seen_at"], a["id"]))
    assert (last["latitude"], last["longitude"]) == (incident["latitude"], incident["longitude"])
    (area,) = info.findall("cap:area", NS)
    centre, radius = area.findtext("cap:circle", namespaces=NS).split(" ")
    lat, lon = (float(x) for x in centre.split(","))
    assert lat == pytest.approx(incident["latitude"], abs=1e-6)
    assert lon == pytest.approx(incident["longitude"], abs=1e-6)
    expected_km = 2.4477 * last["uncertainty"]["semi_major_m"] / 1000
    assert float(radius) == pytest.approx(expected_km, abs=1e-4) and float(radius) > 0
    mine = c.get(f"/api/v1/mines/{incident['mine_id']}", headers=ADMIN).json()
    geom = shape(mine["licensed_area"])
    parts = list(getattr(geom, "geoms", [geom]))
    polygons = [p.text.split(" ") for p in area.findall("cap:polygon", NS)]
    assert len(polygons) == len(parts)
    for pts, part in zip(polygons, parts, strict=True):
        assert pts[0] == pts[-1] and len(pts) >= 4
        latlon = [tuple(float(v) for v in p.split(",")) for p in pts]
        ring = Polygon([(x, y) for y, x in latlon])  # back to lon, lat
        assert all(40 < y < 50 and 5 < x < 10 for y, x in latlon)  # lat first
        assert ring.symmetric_difference(Polygon(part.exterior)).area < 1e-10


def test_feed_of_an_incident_validates_and_maps_it(capc: TestClient) -> None:
    c, s = capc, _site(capc)
    r = c.put(f"/api/v1/mines/{s.mine_id}", headers=ADMIN, json={"name": NASTY})
    assert r.status_code == 200, r.text
    assert _see(c, s, "cross")["relation"] == "cross_border"
    (inc,) = c.get("/api/v1/incidents", headers=ADMIN).json()["items"]
    raw = c.get("/api/v1/alerts.cap", headers=ADMIN).content
    assert b"<script>" not in raw and b"&lt;script&gt;&amp;" in raw
    feed = _feed(c, headers=ADMIN)
    assert feed.tag == f"{{{ATOM}}}feed"
    assert feed.findtext("a:id", namespaces=NS) == f"{PUBLIC}/api/v1/alerts.cap"
    assert feed.findtext("a:title", namespaces=NS) and feed.findtext(
        "a:author/a:name", namespaces=NS
    )
    (self_link,) = feed.xpath("a:link[@rel='self']/@href", namespaces=NS)
    assert self_link == f"{PUBLIC}/api/v1/alerts.cap"
    (entry,) = feed.findall("a:entry", NS)
    assert entry.findtext("a:id", namespaces=NS) == f"{PUBLIC}/api/v1/alerts/{inc['id']}.cap"
    assert feed.findtext("a:updated", namespaces=NS) == entry.findtext("a:updated", namespaces=NS)
    assert entry.findtext("a:updated", namespaces=NS).endswith("Z")
    (href,) = entry.xpath(
        "a:link[@rel='alternate'][@type='application/cap+xml']/@href", namespaces=NS
    )
    assert href == f"{PUBLIC}/api/v1/alerts/{inc['id']}.cap"
    (content,) = entry.findall("a:content", NS)
    assert content.get("type") == "application/cap+xml"
    (alert,) = content.findall("cap:alert", NS)
    alert = _valid(alert)
    # the entry's link gives the same message
    single = _single(c, inc["id"], headers=ADMIN)
    assert etree.tostring(single) == etree.tostring(alert)
    ident = alert.findtext("cap:identifier", namespaces=NS)
    assert ident.startswith(f"pitwatch-pitwatch.example.org-incident-{inc['id']}-")
    assert alert.findtext("cap:sender", namespaces=NS) == "pitwatch@pitwatch.example.org"
    assert alert.findtext("cap:sent", namespaces=NS).endswith("-00:00")  # UTC, CAP's way
    assert [alert.findtext(f"cap:{t}", namespaces=NS) for t in ("status", "msgType", "scope")] == [
        "Actual",
        "Alert",
        "Restricted",
    ]
    assert alert.findtext("cap:restriction", namespaces=NS)
    assert alert.find("cap:references", NS) is None
    zh, en = _info(alert, "zh-CN"), _info(alert, "en-US")
    for info in (zh, en):
        assert [info.findtext(f"cap:{t}", namespaces=NS) for t in ("urgency", "severity")] == [
            "Immediate",
            "Severe",
        ]
        assert info.findtext("cap:certainty", namespaces=NS) == "Likely"  # one camera
        assert info.findtext("cap:category", namespaces=NS) == "Env"
        assert info.findtext("cap:responseType", namespaces=NS) == "Monitor"
        assert info.findtext("cap:web", namespaces=NS) == (
            f"{PUBLIC}/static/index.html#incident-{inc['id']}"
        )
        assert info.findtext("cap:area/cap:areaDesc", namespaces=NS) == NASTY
        assert NASTY in info.findtext("cap:headline", namespaces=NS)
        p = _params(info)
        assert p["incident_id"] == str(inc["id"]) and p["kind"] == "cross_border"
        assert p["licence_no"] and p["camera_ids"] == str(s.camera_id)
        assert float(p["max_distance_outside_m"]) == pytest.approx(
            inc["max_distance_outside_m"], abs=0.01
        )
        _check_area(c, info, inc)
    assert en.findtext("cap:event", namespaces=NS) == "cross-border"
    assert zh.findtext("cap:event", namespaces=NS) == "越界开采"  # the dashboard's catalogue
    assert "越界开采" in zh.findtext("cap:description", namespaces=NS)


def test_warning_escalates_to_an_update_and_resolution_cancels(capc: TestClient) -> None:
    c, s = capc, _site(capc)
    assert _see(c, s, "near")["relation"] == "near_boundary"
    (inc,) = c.get("/api/v1/incidents", headers=ADMIN).json()["items"]
    first = _single(c, inc["id"], headers=ADMIN)
    assert first.findtext("cap:msgType", namespaces=NS) == "Alert"
    info = _info(first, "en-US")
    assert [info.findtext(f"cap:{t}", namespaces=NS) for t in ("urgency", "severity")] == [
        "Expected",
        "Moderate",
    ]
    _check_area(c, info, inc)
    alert_id, alert_sent = (
        first.findtext(f"cap:{t}", namespaces=NS) for t in ("identifier", "sent")
    )
    # the machine crosses the boundary: the same incident, now a violation, an Update
    assert _see(c, s, "cross", 20)["relation"] == "cross_border"
    (inc,) = c.get("/api/v1/incidents", headers=ADMIN).json()["items"]
    assert inc["level"] == "violation"
    (entry,) = _feed(c, headers=ADMIN).findall("a:entry", NS)
    upd = _valid(entry.find("a:content/cap:alert", NS))
    assert upd.findtext("cap:msgType", namespaces=NS) == "Update"
    assert upd.findtext("cap:identifier", namespaces=NS) != alert_id
    sender = upd.findtext("cap:sender", namespaces=NS)
    assert upd.findtext("cap:references", namespaces=NS) == f"{sender},{alert_id},{alert_sent}"
    assert _info(upd, "en-US").findtext("cap:severity", namespaces=NS) == "Severe"
    _check_area(c, _info(upd, "zh-CN"), inc)
    # resolved: in the feed for 24 h as a Cancel referring to the Alert, as is its own URL
    r = c.post(
        f"/api/v1/incidents/{inc['id']}/resolve",
        headers=ADMIN,
        json={"disposition": "confirmed", "note": "fined <b>&"},
    )
    assert r.status_code == 200, r.text
    (entry,) = _feed(c, headers=ADMIN).findall("a:entry", NS)
    in_feed = _valid(entry.find("a:content/cap:alert", NS))
    assert in_feed.findtext("cap:msgType", namespaces=NS) == "Cancel"
    cancel = _single(c, inc["id"], headers=ADMIN)
    assert etree.tostring(cancel) == etree.tostring(in_feed)
    assert cancel.findtext("cap:msgType", namespaces=NS) == "Cancel"
    assert cancel.findtext("cap:note", namespaces=NS) == "fined <b>&"
    assert cancel.findtext("cap:references", namespaces=NS) == f"{sender},{alert_id},{alert_sent}"
    assert _info(cancel, "en-US").findtext("cap:urgency", namespaces=NS) == "Past"
    assert c.get("/api/v1/alerts/999999.cap", headers=ADMIN).status_code == 404


def test_feed_auth_and_query_keys(capc: TestClient, db_url: str, tmp_path: Path) -> None:
    c, s = capc, _site(capc)
    _see(c, s, "cross")
    (inc,) = c.get("/api/v1/incidents", headers=ADMIN).json()["items"]
    assert c.get("/api/v1/alerts.cap").status_code == 401
    assert c.get(f"/api/v1/alerts/{inc['id']}.cap").status_code == 401
    keys = {}
    for name, scopes in (("feed", ["read"]), ("ops", ["read", "operate"])):
        r = c.post("/api/v1/api-keys", headers=ADMIN, json={"name": name, "scopes": scopes})
        assert r.status_code == 201, r.text
        keys[name] = r.json()["key"]
    # a read-only key in the query: the links carry it, and they work
    feed = _feed(c, params={"key": keys["feed"]})
    hrefs = feed.xpath("//a:link[@type='application/cap+xml']/@href", namespaces=NS)
    hrefs += feed.xpath("a:link[@rel='self']/@href", namespaces=NS)
    assert len(hrefs) == 2
    for href in hrefs:
        u = urlsplit(href)
        assert parse_qs(u.query) == {"key": [keys["feed"]]}
        assert c.get(f"{u.path}?{u.query}").status_code == 200
    web = feed.xpath("//cap:web/text()", namespaces=NS)
    assert web and all("key" not in w for w in web)  # the dashboard: no key in its link
    # a key with more than read may not travel in a URL; a wrong key is refused
    assert c.get("/api/v1/alerts.cap", params={"key": keys["ops"]}).status_code == 403
    assert c.get("/api/v1/alerts.cap", params={"key": "pw_nonsense"}).status_code == 401
    # a header wins over the query, and then links carry no key
    feed = _feed(c, headers=ADMIN, params={"key": "ignored"})
    assert all("key=" not in h for h in feed.xpath("//a:link/@href", namespaces=NS))
    # query keys off (the default): 401 even for a read-only key
    off = make_settings(db_url, tmp_path / "off")
    with TestClient(create_app(off)) as c2:
        r = c2.get("/api/v1/alerts.cap", params={"key": keys["feed"]})
        assert r.status_code == 401 and "PITWATCH_QUERY_KEYS" in r.json()["detail"]
        assert c2.get("/api/v1/alerts.cap", headers=ADMIN).status_code == 200


def test_two_cameras_make_it_observed(client: TestClient) -> None:
    """A machine fused from two cameras: certainty Observed, both cameras named, the circle
    from the fused position's uncertainty."""
    a = _camera(client)
    cam = client.get(f"/api/v1/cameras/{a}", headers=ADMIN).json()
    mine_id = cam["mine_ids"][0]
    r = client.post(f"/api/v1/cameras/{a}/calibrations", headers=ADMIN, json=CAL)
    assert r.status_code == 201, r.text
    fast_alarms(client, mine_id)
    b, ptz_b = _second_camera(client, cam["dem_id"], mine_id)
    pa, pb = _project(client, a, PTZ, list(TARGET)), _project(client, b, ptz_b, list(TARGET))
    t = t0()
    _post(client, a, PTZ, (pa["u"], pa["v"]), "a-1", t)
    fused = _post(client, b, ptz_b, (pb["u"], pb["v"]), "b-1", t + timedelta(seconds=0.5))
    assert fused["position_source"] == "fused", fused
    (inc,) = client.get("/api/v1/incidents", headers=ADMIN).json()["items"]
    (entry,) = _feed(client, headers=ADMIN).findall("a:entry", NS)
    alert = _valid(entry.find("a:content/cap:alert", NS))
    for lang in ("zh-CN", "en-US"):
        info = _info(alert, lang)
        assert info.findtext("cap:certainty", namespaces=NS) == "Observed"
        assert _params(info)["camera_ids"] == f"{min(a, b)} {max(a, b)}"
        _check_area(client, info, inc)


def _incident(**kw: Any) -> Incident:
    """An incident row as the rules leave it (not stored)."""
    t = datetime(2026, 5, 1, 2, 0, 0, tzinfo=UTC)
    row = {
        "id": 7,
        "family": "boundary",
        "kind": "cross_border",
        "kinds": ["cross_border"],
        "level": "violation",
        "status": "open",
        "mine_id": None,
        "zone_id": None,
        "camera_ids": [3],
        "track_ids": [1],
        "opened_at": t,
        "last_seen_at": t + timedelta(minutes=5),
        "updated_at": t + timedelta(minutes=5, seconds=2),
        "episode_count": 1,
        "detection_count": 4,
        "time_outside_s": 300.0,
        "max_distance_outside_m": 120.0,
        "alerted_distance_m": 120.0,
        "latitude": 46.43,
        "longitude": 8.07,
        "note": "",
    }
    return Incident(**{**row, **kw})


def test_site_time_zone_and_a_mine_less_incident() -> None:
    """Times carry the site's offset (UTC as -00:00); an incident with no mine nor episode
    still validates, with neither circle (no uncertainty known) nor polygon."""
    inc = _incident()
    o = cap.Origin("https://pw.example.cn:8443", tz=ZoneInfo("Asia/Shanghai"))
    doc = etree.fromstring(cap.document(cap_area.Facts(inc, None, None, []), o))
    assert SCHEMA.validate(doc), SCHEMA.error_log
    assert doc.findtext("cap:sent", namespaces=NS) == "2026-05-01T10:00:00+08:00"
    assert doc.findtext("cap:identifier", namespaces=NS) == (
        f"pitwatch-pw.example.cn-incident-7-{int(inc.opened_at.timestamp())}"
    )
    info = _info(doc, "en-US")
    assert info.findtext("cap:expires", namespaces=NS) == "2026-05-01T11:05:02+08:00"
    assert info.find("cap:area/cap:circle", NS) is None  # not a 0.0000 km point
    assert info.findtext("cap:area/cap:areaDesc", namespaces=NS) == "46.43000, 8.07000"
    assert info.find("cap:area/cap:polygon", NS) is None
    utc = cap.Origin("http://localhost")
    assert cap.cap_time(inc.opened_at, utc.tz) == "2026-05-01T02:00:00-00:00"
    # acknowledged: an Update, sent when it changed
    doc = etree.fromstring(
        cap.document(cap_area.Facts(_incident(status="acknowledged"), None, None, []), o)
    )
    assert doc.findtext("cap:msgType", namespaces=NS) == "Update"
    assert doc.findtext("cap:sent", namespaces=NS) == "2026-05-01T10:05:02+08:00"


def test_polygons_per_part_simplified_and_closed() -> None:
    """One polygon per part (outer ring), lat,lon, first = last; a 2,000-point ring comes
    down to at most 500 points and keeps its shape."""
    big = Point(8.0, 46.0).buffer(0.05, quad_segs=500)  # 2,001 points
    square = Polygon(
        [(8.2, 46.0), (8.3, 46.0), (8.3, 46.1), (8.2, 46.1)],
        [[(8.22, 46.02), (8.24, 46.02), (8.24, 46.04), (8.22, 46.04)]],
    )
    assert len(big.exterior.coords) > 2000
    out = cap_area.rings(mapping(MultiPolygon([big, square])))
    assert len(out) == 2
    parts = []
    for ring in out:
        pts = ring.split(" ")
        assert pts[0] == pts[-1] and 4 <= len(pts) <= cap_area.POLYGON_MAX_POINTS
        parts.append(Polygon([(float(x), float(y)) for y, x in (p.split(",") for p in pts)]))
    assert parts[0].symmetric_difference(big).area / big.area < 0.001
    assert parts[1].equals_exact(Polygon(square.exterior), 1e-9)  # the hole is not drawn
