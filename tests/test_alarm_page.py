"""The alarm page's server side: the detail's facts (mine, licence validity, camera,
hillshade, position in the licence's own CRS, duration, signed distances), the zoomed crop
of the machine, the replay of the episode, the printable evidence sheet and the JSON
export; their auth and 404s."""

from __future__ import annotations

import base64
import json
import re
from datetime import timedelta
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
from fastapi.testclient import TestClient
from pyproj import Transformer

from app.services.alarm_sheet import Words, distance_text
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import PTZ, Site, batch, box, fast_alarms, make_site, post_frame, t0

XSS = "<img src=x onerror=alert(1)>"
NOTE = '<script>alert("note")</script> & "quoted"'
# the licence square of the site's mine (tests/test_spatial_api.py), WGS84
SQUARE = [(8.055, 46.425), (8.065, 46.425), (8.065, 46.435), (8.055, 46.435), (8.055, 46.425)]


def _key(client: TestClient, scopes: list[str]) -> dict[str, str]:
    """Headers of a new API key."""
    r = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "k", "scopes": scopes})
    assert r.status_code == 201, r.text
    return {"Authorization": f"Bearer {r.json()['key']}"}


def _post(client: TestClient, site: Site, spot: str, at, track: str = "exc-1", **kw) -> dict:  # type: ignore[no-untyped-def]
    """One excavator at a spot; its detection."""
    obj = {"class": "excavator", "bbox": box(site.px[spot]), "track_id": track}
    r = client.post("/api/v1/detections", headers=ADMIN, json=batch(site, [obj], at, **kw))
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]  # type: ignore[no-any-return]


def _alarm_with_evidence(client: TestClient) -> tuple[Site, int, str]:
    """A cross-border alarm whose opening detection came with a frame; (site, id, frame)."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    t = t0()
    frame = post_frame(client, s, t)
    det = _post(client, s, "cross", t, frame_id=frame)
    assert det["alarm_id"] is not None
    return s, det["alarm_id"], frame


def _decode(jpeg: bytes) -> np.ndarray:  # type: ignore[type-arg]
    """A JPEG as a BGR array."""
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img


def test_detail_facts_and_the_position_in_the_licence_crs(client: TestClient) -> None:
    """The licence given in CH1903+ / LV95 (EPSG:2056): the detail names the mine, its
    licence and validity, the camera and its DEM's hillshade, and the position in EPSG:2056
    equal to a direct pyproj transform; duration and distances follow the detections."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    to_lv95 = Transformer.from_crs("EPSG:4326", "EPSG:2056", always_xy=True)
    ring = [list(to_lv95.transform(lon, lat)) for lon, lat in SQUARE]
    r = client.put(
        f"/api/v1/mines/{s.mine_id}",
        headers=ADMIN,
        json={
            "licensed_area": {"type": "Polygon", "coordinates": [ring]},
            "crs": "EPSG:2056",
            "valid_from": "2020-01-01",
            "valid_to": "2099-12-31",
        },
    )
    assert r.status_code == 200 and r.json()["crs"] == "EPSG:2056", r.text
    t = t0()
    first = _post(client, s, "cross", t)
    second = _post(client, s, "cross", t + timedelta(seconds=42))
    alarm_id = first["alarm_id"]
    assert alarm_id and second["alarm_id"] == alarm_id
    d = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()
    a = d["alarm"]

    m = d["mine"]
    assert (m["id"], m["name"], m["licence_no"], m["crs"]) == (s.mine_id, XSS, "AL-1", "EPSG:2056")
    assert (m["valid_from"], m["valid_to"]) == ("2020-01-01", "2099-12-31")
    assert m["licence_valid_today"] is True and m["licence_valid_at_opening"] is True
    assert m["licensed_area"]["type"] == "Polygon"
    cam = client.get(f"/api/v1/cameras/{s.camera_id}", headers=ADMIN).json()
    assert d["camera"] == {
        "id": s.camera_id,
        "name": "Eggishorn",
        "latitude": cam["latitude"],
        "longitude": cam["longitude"],
        "dem_id": cam["dem_id"],
    }
    dem = client.get(f"/api/v1/dems/{cam['dem_id']}", headers=ADMIN).json()
    assert d["hillshade"] == {
        "dem_id": dem["id"],
        "url": f"/api/v1/dems/{dem['id']}/hillshade.png",
        "bounds_wgs84": dem["bounds_wgs84"],
    }
    assert client.get(d["hillshade"]["url"], headers=ADMIN).status_code == 200

    # the position in the licence's CRS: a direct pyproj transform of the alarm's lat/lon
    p = d["position_in_licence_crs"]
    x, y = to_lv95.transform(a["longitude"], a["latitude"])
    assert p["crs"] == "EPSG:2056" and p["unit"] == "metre"
    assert abs(p["x"] - x) < 0.01 and abs(p["y"] - y) < 0.01, (p, x, y)
    assert 2_600_000 < p["x"] < 2_700_000 and 1_100_000 < p["y"] < 1_200_000

    assert d["ongoing"] is True and a["ended_at"] is None
    assert d["duration_s"] == 42.0
    assert d["opening_detection_id"] == first["id"]
    assert d["boundary_distance_m"] == first["boundary_distance_m"] > 300
    assert d["last_boundary_distance_m"] == second["boundary_distance_m"] > 300
    assert d["evidence_crop"] is None  # no frame within the window: no evidence
    assert d["sheet_url"] == f"/api/v1/alarms/{alarm_id}/sheet.html"
    assert d["replay_url"] == f"/api/v1/alarms/{alarm_id}/replay"

    # back inside: ended, with its reason
    _post(client, s, "inside", t + timedelta(seconds=60))
    d = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()
    assert d["ongoing"] is False and d["alarm"]["end_reason"] == "back_inside"


def test_an_expired_licence_says_so(client: TestClient) -> None:
    """An alarm in the expired licence: not valid today, nor when it opened; its evidence
    draws that licence (which the camera does not watch) in the expired colour."""
    s = make_site(client)
    fast_alarms(client, s.expired_id)
    frame = post_frame(client, s, t0())
    det = _post(client, s, "expired", t0(), frame_id=frame)
    d = client.get(f"/api/v1/alarms/{det['alarm_id']}", headers=ADMIN).json()
    assert d["alarm"]["kind"] == "expired_licence"
    m = d["mine"]
    assert m["licence_no"] == "AL-OLD" and m["valid_to"] == "2020-12-31"
    assert m["licence_valid_today"] is False and m["licence_valid_at_opening"] is False
    ev = _decode(
        client.get(f"/api/v1/alarms/{det['alarm_id']}/evidence.jpg", headers=ADMIN).content
    )
    pink = (np.abs(ev.astype(int) - [177, 143, 255]).sum(axis=2) < 90).sum()
    assert pink > 300, pink
    # EPSG:4326 licence: its own CRS is lon/lat
    p = d["position_in_licence_crs"]
    assert p["crs"] == "EPSG:4326" and p["unit"] == "degree"
    assert (
        abs(p["x"] - d["alarm"]["longitude"]) < 1e-9 and abs(p["y"] - d["alarm"]["latitude"]) < 1e-9
    )


def test_crop_of_the_machine(client: TestClient) -> None:
    """The crop is the opening box with margin, centred on it, at least 480 px wide (over
    the 200 the page needs), its pixels OpenCV's own bicubic resize of that frame region."""
    s, alarm_id, frame = _alarm_with_evidence(client)
    d = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()
    crop = d["evidence_crop"]
    bbox = box(s.px["cross"])
    assert crop["url"] == f"/api/v1/alarms/{alarm_id}/evidence-crop.jpg"
    assert crop["detection_id"] == d["opening_detection_id"]
    r = client.get(crop["url"], headers=ADMIN)
    assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
    got = _decode(r.content).astype(float)
    h, w = got.shape[:2]
    assert (w, h) == (crop["width"], crop["height"]) and w >= 480 > 200
    x0, y0, x1, y1 = crop["source_box"]
    # centred on the box (the box is far from the frame's edges), with margin all round
    assert abs((x0 + x1) / 2 - (bbox[0] + bbox[2]) / 2) <= 1
    assert abs((y0 + y1) / 2 - (bbox[1] + bbox[3]) / 2) <= 1
    assert x0 < bbox[0] - 10 and x1 > bbox[2] + 10 and y0 < bbox[1] - 10 and y1 > bbox[3] + 10
    # the pixels: OpenCV's crop and resize of the stored frame
    src = _decode(client.get(f"/api/v1/frames/{frame}.jpg", headers=ADMIN).content)
    want = cv2.resize(src[y0:y1, x0:x1], (w, h), interpolation=cv2.INTER_CUBIC).astype(float)
    scale = w / (x1 - x0)
    # the box in crop pixels (pixel centres: (p - origin + 0.5) * scale - 0.5)
    bx1, by1, bx2, by2 = (
        int(round((c - o + 0.5) * scale - 0.5)) for c, o in zip(bbox, (x0, y0, x0, y0), strict=True)
    )
    inner = (slice(by1 + 6, by2 - 6), slice(bx1 + 6, bx2 - 6))  # inside the drawn box
    assert np.abs(got[inner] - want[inner]).mean() < 3
    shifted = cv2.resize(src[y0 + 12 : y1 + 12, x0 + 12 : x1 + 12], (w, h)).astype(float)
    assert np.abs(got[inner] - shifted[inner]).mean() > 3 * np.abs(got[inner] - want[inner]).mean()
    # the box is drawn (orange) around the machine in the crop's middle
    edge = got[by1 - 1 : by1 + 2, bx1 + 6 : bx2 - 6]
    assert (np.abs(edge - [0, 200, 255]).sum(axis=2) < 120).mean() > 0.5
    # (within the half source pixel the crop's whole-pixel placement allows)
    assert abs((bx1 + bx2) / 2 - w / 2) <= scale and abs((by1 + by2) / 2 - h / 2) <= scale


def test_replay_lists_the_episode_in_time_order_with_its_frames(client: TestClient) -> None:
    """Four detections, three with frames (one sent, one found nearest, one of another PTZ
    that does not count), one with none kept: listed oldest first with their boxes."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    t = t0()
    f0 = post_frame(client, s, t)
    f2 = post_frame(client, s, t + timedelta(seconds=20))
    # a frame at another zoom near the fourth detection: its boxes would be elsewhere
    r = client.post(
        f"/api/v1/cameras/{s.camera_id}/frames",
        headers=ADMIN,
        data={
            "captured_at": (t + timedelta(seconds=300)).isoformat(),
            **{**{k: str(v) for k, v in PTZ.items()}, "zoom": "2.0"},
        },
        files={
            "file": (
                "f.jpg",
                client.get(f"/api/v1/frames/{f0}.jpg", headers=ADMIN).content,
                "image/jpeg",
            )
        },
    )
    assert r.status_code == 201, r.text
    dets = [
        _post(client, s, "cross", t, frame_id=f0),
        _post(client, s, "cross", t + timedelta(seconds=6)),  # no frame sent: f0 is nearest
        _post(client, s, "cross", t + timedelta(seconds=20), frame_id=f2),
        _post(client, s, "cross", t + timedelta(seconds=300)),  # no frame at its PTZ
    ]
    alarm_id = dets[0]["alarm_id"]
    assert {d["alarm_id"] for d in dets} == {alarm_id}
    r = client.get(f"/api/v1/alarms/{alarm_id}/replay", headers=ADMIN)
    assert r.status_code == 200, r.text
    rp = r.json()
    assert rp["alarm_id"] == alarm_id and rp["camera_id"] == s.camera_id
    steps = rp["steps"]
    assert [st["detection_id"] for st in steps] == [d["id"] for d in dets]
    times = [st["captured_at"] for st in steps]
    assert times == sorted(times)
    assert all(st["bbox"] == box(s.px["cross"]) and st["class"] == "excavator" for st in steps)
    frames = [st["frame"] and (st["frame"]["frame_id"], st["frame"]["source"]) for st in steps]
    assert frames == [(f0, "reported"), (f0, "nearest"), (f2, "reported"), None]
    assert (rp["frames_kept"], rp["frames_missing"]) == (3, 1)
    assert steps[0]["frame"]["url"] == f"/api/v1/frames/{f0}.jpg"
    assert (steps[0]["frame"]["width"], steps[0]["frame"]["height"]) == (1920, 1080)
    assert client.get(steps[0]["frame"]["url"], headers=ADMIN).status_code == 200
    assert steps[0]["boundary_distance_m"] == dets[0]["boundary_distance_m"]


class _Tags(HTMLParser):
    """Every start tag and its attributes."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))


def test_evidence_sheet_is_self_contained_escaped_and_in_the_catalogues_words(
    client: TestClient,
) -> None:
    """The sheet carries the facts, both pictures as data URIs, the trail with the note;
    a mine name and a note made of markup stay text; zh-CN words come from the catalogue."""
    _, alarm_id, _ = _alarm_with_evidence(client)
    r = client.post(f"/api/v1/alarms/{alarm_id}/acknowledge", headers=ADMIN, json={"note": NOTE})
    assert r.status_code == 200, r.text
    r = client.get(f"/api/v1/alarms/{alarm_id}/sheet.html?lang=en", headers=ADMIN)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "default-src 'none'" in r.headers["content-security-policy"]
    assert r.headers["content-disposition"].startswith("inline")
    html = r.text
    # markup from users is text: never a tag, never an attribute
    assert XSS not in html and "<script" not in html and NOTE not in html
    assert "&lt;img src=x onerror=alert(1)&gt;" in html
    assert "&lt;script&gt;alert(&quot;note&quot;)&lt;/script&gt; &amp; &quot;quoted&quot;" in html
    parsed = _Tags()
    parsed.feed(html)
    assert not [t for t, at in parsed.tags if t in ("script", "iframe", "object", "link")]
    assert not [k for _, at in parsed.tags for k in at if k.startswith("on")]
    # self-contained: the only sources are data URIs, two JPEGs that decode
    srcs = [at.get("src") for t, at in parsed.tags if t == "img"]
    assert len(srcs) == 2 and all(x and x.startswith("data:image/jpeg;base64,") for x in srcs)
    pictures = [_decode(base64.b64decode(x.split(",", 1)[1])) for x in srcs if x]
    assert pictures[0].shape[1] == 1920 and pictures[1].shape[1] >= 480
    assert not re.search(r"""(href|src)=["']?(https?:|//|/)""", html)
    # the facts
    en = json.loads((ROOT / "static" / "i18n" / "en.json").read_text(encoding="utf-8"))
    d = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()
    for fact in ("mine", "licence", "validity", "camera", "first_seen", "distance", "position"):
        assert f'data-fact="{fact}"' in html, fact
    assert "AL-1" in html and "Eggishorn" in html and f"#{alarm_id}" in html
    lat, lon = d["alarm"]["latitude"], d["alarm"]["longitude"]
    assert f"{lat:.6f}, {lon:.6f}" in html
    n = f"{d['boundary_distance_m']:.0f}"
    assert en["detail.distance_outside"].replace("{n}", n).replace("{signed}", f"+{n}") in html
    assert "alarm.acknowledge" in html or "acknowledge" in html.lower()
    assert "@media print" in html and "@page" in html

    zh = json.loads((ROOT / "static" / "i18n" / "zh-CN.json").read_text(encoding="utf-8"))
    r = client.get(f"/api/v1/alarms/{alarm_id}/sheet.html?lang=zh-CN", headers=ADMIN)
    assert r.status_code == 200 and '<html lang="zh-CN">' in r.text
    for key in ("detail.fact_mine", "detail.fact_licence", "detail.fact_position_crs"):
        assert zh[key] != en[key] and zh[key] in r.text, key
    r = client.get(
        f"/api/v1/alarms/{alarm_id}/sheet.html", headers={**ADMIN, "Accept-Language": "zh-CN,zh"}
    )
    assert zh["detail.fact_mine"] in r.text
    bad = client.get(f"/api/v1/alarms/{alarm_id}/sheet.html?lang=fr", headers=ADMIN)
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "lang"]


def test_the_distance_sign_in_words() -> None:
    """+384: outside by 384 m; -181: 181 m inside the boundary; 0: on it; none: not measured."""
    w = Words("en")
    assert "384 m" in distance_text(w, 384.2) and "outside" in distance_text(w, 384.2)
    inside = distance_text(w, -181.0)
    assert "181 m" in inside and "inside" in inside and "-181" not in inside
    assert distance_text(w, 0.2) == w.t("detail.distance_on")
    assert distance_text(w, None) == w.t("detail.distance_none")


def test_json_export_is_the_detail_as_a_download(client: TestClient) -> None:
    """export.json: the detail answer, as an attachment named for the alarm."""
    _, alarm_id, _ = _alarm_with_evidence(client)
    r = client.get(f"/api/v1/alarms/{alarm_id}/export.json", headers=ADMIN)
    assert r.status_code == 200 and r.headers["content-type"] == "application/json"
    assert r.headers["content-disposition"] == f'attachment; filename="alarm-{alarm_id}.json"'
    assert r.json() == client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()


def test_auth_and_missing(client: TestClient, tmp_path: Path) -> None:
    """Each page endpoint: 401 without credentials, 403 without `read`, 404 for an unknown
    alarm; the crop 404s for an alarm without evidence."""
    s, alarm_id, _ = _alarm_with_evidence(client)
    ingest = _key(client, ["ingest"])
    reader = _key(client, ["read"])
    paths = ["evidence-crop.jpg", "sheet.html", "export.json", "replay", ""]
    for p in paths:
        url = f"/api/v1/alarms/{alarm_id}/{p}".rstrip("/")
        assert client.get(url).status_code == 401, url
        assert client.get(url, headers=ingest).status_code == 403, url
        assert client.get(url, headers=reader).status_code == 200, url
        missing = f"/api/v1/alarms/987654/{p}".rstrip("/")
        assert client.get(missing, headers=reader).status_code == 404, missing
    # an alarm with no frame near it: no evidence, no crop; its sheet says so
    other = _post(client, s, "cross", t0() - timedelta(hours=2), track="far-1")
    bare = other["alarm_id"]
    assert bare and bare != alarm_id
    assert client.get(f"/api/v1/alarms/{bare}/evidence-crop.jpg", headers=reader).status_code == 404
    sheet = client.get(f"/api/v1/alarms/{bare}/sheet.html", headers=reader)
    en = json.loads((ROOT / "static" / "i18n" / "en.json").read_text(encoding="utf-8"))
    assert sheet.status_code == 200 and en["detail.no_evidence"] in sheet.text
