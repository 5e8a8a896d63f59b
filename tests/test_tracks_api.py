"""Site tracks read back (GET /tracks, GET /tracks/{id}) and an alarm's evidence from each
of its cameras (GET /alarms/{id}/evidence.jpg?camera_id=N): fields, ordering, paging,
filters, 404s, 422s and scopes. The camera tracks, detections, frames and alarms come from
real requests to two cameras on the Aletsch DEM; the site track rows are written straight
through the models (as app/services/fusion.py writes them), so the numbers they carry are
known here and checked against independent computations."""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from pyproj import Geod
from sqlalchemy import create_engine, update
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import Detection, SiteTrack, SiteTrackPoint, Track
from tests.conftest import ADMIN
from tests.ingest_helpers import PTZ, SPOTS, Site, batch, box, fast_alarms, jpeg, make_site, t0
from tests.test_spatial_api import CAL

# the second tower, south of the licence, looking north at it (1280x720 pictures)
CAM2 = {"latitude": 46.405, "longitude": 8.065, "width": 1280, "height": 720}
PTZ2 = {"pan": 356.1, "tilt": -2.0, "zoom": 1.0}
CAL2 = {
    **CAL,
    "intrinsics": {**CAL["intrinsics"], "fx1": 1200.0, "fy1": 1200.0, "cx": 639.5, "cy": 359.5},
}
BOX_BGR = (0, 200, 255)  # app.services.evidence.COLORS["box"]


@contextmanager
def _db(client: TestClient) -> Iterator[Session]:
    """A session on the app's own database (committed on leaving)."""
    eng = create_engine(client.app.state.settings.resolved_database_url())  # type: ignore[attr-defined]
    try:
        with Session(eng) as s, s.begin():
            yield s
    finally:
        eng.dispose()


def _key(client: TestClient, scopes: list[str]) -> dict[str, str]:
    """Headers of a new API key with these scopes."""
    r = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "k", "scopes": scopes})
    assert r.status_code == 201, r.text
    return {"Authorization": f"Bearer {r.json()['key']}"}


def _second_camera(client: TestClient, s: Site, name: str = "二号塔 <b>") -> tuple[int, dict]:  # type: ignore[type-arg]
    """A calibrated second camera watching the same ground; (id, pixel of each spot)."""
    dem_id = client.get(f"/api/v1/cameras/{s.camera_id}", headers=ADMIN).json()["dem_id"]
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={
            "name": name,
            "latitude": CAM2["latitude"],
            "longitude": CAM2["longitude"],
            "mast_height_m": 30,
            "image_width": CAM2["width"],
            "image_height": CAM2["height"],
            "dem_id": dem_id,
            "mine_ids": [s.mine_id],
        },
    )
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    r = client.post(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN, json=CAL2)
    assert r.status_code == 201, r.text
    res = client.post(
        f"/api/v1/cameras/{cid}/project",
        headers=ADMIN,
        json={"ptz": PTZ2, "points": [list(p) for p in SPOTS.values()]},
    ).json()["results"]
    px = {k: (q["u"], q["v"]) for k, q in zip(SPOTS, res, strict=True)}
    assert all(0 <= px["cross"][i] < (CAM2["width"], CAM2["height"])[i] for i in (0, 1)), px
    return cid, px


def _frame(client: TestClient, cid: int, ptz: dict, at: datetime, w: int, h: int, seed: int) -> str:  # type: ignore[type-arg]
    """Upload a textured frame of w x h; its id."""
    r = client.post(
        f"/api/v1/cameras/{cid}/frames",
        headers=ADMIN,
        data={"captured_at": at.isoformat(), **{k: str(v) for k, v in ptz.items()}},
        files={"file": ("f.jpg", jpeg(w, h, seed=seed), "image/jpeg")},
    )
    assert r.status_code == 201, r.text
    return r.json()["frame_id"]  # type: ignore[no-any-return]


def _detect(client: TestClient, body: dict[str, Any]) -> dict[str, Any]:
    """Post a batch of one object; its detection."""
    r = client.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]  # type: ignore[no-any-return]


def _cov(a: float, b: float, az_deg: float, sz: float | None = None) -> list[list[float]]:
    """The ENU covariance of an ellipse with semi axes a (major) and b, the major axis at
    az_deg clockwise from north (and sz vertical): R diag(a², b²) Rᵀ."""
    th = math.radians(az_deg)
    major = np.array([math.sin(th), math.cos(th)])  # east, north
    minor = np.array([math.cos(th), -math.sin(th)])
    h = a * a * np.outer(major, major) + b * b * np.outer(minor, minor)
    if sz is None:
        return h.tolist()  # type: ignore[no-any-return]
    out = np.zeros((3, 3))
    out[:2, :2] = h
    out[2, 2] = sz * sz
    return out.tolist()  # type: ignore[no-any-return]


def _site_track(
    db: Session, cls: str, seen: list[datetime], cams: list[int], tracks: list[int] = ()
) -> SiteTrack:
    """A site track last seen at seen[-1], its members `tracks`."""
    st = SiteTrack(
        cls=cls,
        first_seen_at=seen[0],
        last_seen_at=seen[-1],
        camera_ids=cams,
        last_latitude=46.43,
        last_longitude=8.07,
        last_height_m=2300.0,
        last_source="fused" if len(cams) > 1 else "single",
        point_count=0,
    )
    db.add(st)
    db.flush()
    if tracks:
        db.execute(update(Track).where(Track.id.in_(tracks)).values(site_track_id=st.id))
    return st


def test_site_tracks_list_and_fused_path(client: TestClient) -> None:
    """Two cameras' real tracks joined in one site track with a path of single and fused
    points: the list's fields, order, paging and filters; the detail's points oldest first,
    their ellipse equal to the one the covariance was built from, `limit` keeping the newest,
    `since`; 404 and 422s; a read key reads, an ingest key does not."""
    s = make_site(client)
    c2, px2 = _second_camera(client, s)
    t = t0()
    d1 = _detect(
        client,
        batch(s, [{"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "e-1"}], t),
    )
    body2 = {
        "camera_id": c2,
        "captured_at": t.isoformat(),
        "ptz": PTZ2,
        "objects": [{"class": "excavator", "bbox": box(px2["cross"]), "track_id": "A"}],
    }
    d2 = _detect(client, body2)
    now = datetime.now(UTC).replace(microsecond=0)
    pts = [  # (offset s, source, cov, sigma_z, angle, cameras, detections)
        (0, "single", _cov(40.0, 6.0, 100.0), None, None, [s.camera_id], [d1["id"]]),
        (2, "fused", _cov(3.0, 1.5, 30.0, 2.0), 2.0, 62.0, [s.camera_id, c2], [d1["id"], d2["id"]]),
        (4, "fused", _cov(2.5, 2.0, 170.0, 1.5), 1.5, 61.0, [s.camera_id, c2], [d2["id"]]),
    ]
    with _db(client) as db:
        tr1 = db.query(Track).filter_by(id=d1["track_id"]).one().id
        tr2 = db.query(Track).filter_by(id=d2["track_id"]).one().id
        old = _site_track(db, "bulldozer", [now - timedelta(hours=2)], [s.camera_id])
        main = _site_track(
            db,
            "excavator",
            [now - timedelta(seconds=50), now - timedelta(seconds=4)],
            [s.camera_id, c2],
            [tr1, tr2],
        )
        idle = _site_track(db, "loader", [now - timedelta(minutes=5)], [c2])
        newest = _site_track(db, "drill", [now - timedelta(seconds=1)], [c2])
        # inserted newest first: the path is ordered by capture time, not by id
        for off, src, cov, sz, ang, cams, dets in reversed(pts):
            a, b = ellipse_axes(cov)
            db.add(
                SiteTrackPoint(
                    site_track_id=main.id,
                    captured_at=now - timedelta(seconds=8 - off),
                    latitude=46.43 + off * 1e-5,
                    longitude=8.07,
                    height_m=2300.0 + off,
                    source=src,
                    sigma_m=a,
                    cov_enu=cov,
                    sigma_z_m=sz,
                    intersection_angle_deg=ang,
                    camera_ids=cams,
                    detection_ids=dets,
                )
            )
        main.point_count = 3
        open_alarm = Alarm(
            kind="cross_border",
            status="open",
            camera_id=s.camera_id,
            track_id=tr1,
            site_track_id=main.id,
            camera_ids=[s.camera_id, c2],
            opened_at=now,
            last_seen_at=now,
            detection_count=1,
            latitude=46.43,
            longitude=8.07,
        )
        shut = Alarm(
            kind="cross_border",
            status="resolved",
            camera_id=s.camera_id,
            track_id=tr1,
            site_track_id=main.id,
            opened_at=now,
            last_seen_at=now,
            detection_count=1,
            latitude=46.43,
            longitude=8.07,
        )
        db.add_all([open_alarm, shut])
        db.flush()
        ids = {"old": old.id, "main": main.id, "idle": idle.id, "newest": newest.id}
        open_id = open_alarm.id

    # the default: seen in the last 10 minutes, newest first
    r = client.get("/api/v1/tracks", headers=ADMIN)
    assert r.status_code == 200, r.text
    items = r.json()["items"]
    assert [i["id"] for i in items] == [ids["newest"], ids["idle"], ids["main"]]
    m = items[2]
    assert m["cls"] == "excavator" and m["camera_ids"] == [s.camera_id, c2]
    assert m["last_source"] == "fused" and m["point_count"] == 3
    assert (m["last_latitude"], m["last_longitude"], m["last_height_m"]) == (46.43, 8.07, 2300.0)
    assert m["member_tracks"] == [
        {"id": tr1, "camera_id": s.camera_id, "client_track_id": "e-1"},
        {"id": tr2, "camera_id": c2, "client_track_id": "A"},
    ]
    assert m["open_alarm_ids"] == [open_id]  # not the resolved one
    assert m["last_sigma_m"] == pytest.approx(2.5)  # the newest point in time (written first)
    assert items[0]["member_tracks"] == [] and items[0]["last_sigma_m"] is None

    # pages of two
    r1 = client.get("/api/v1/tracks", headers=ADMIN, params={"limit": 2}).json()
    assert [i["id"] for i in r1["items"]] == [ids["newest"], ids["idle"]] and r1["next_cursor"]
    r2 = client.get(
        "/api/v1/tracks", headers=ADMIN, params={"limit": 2, "cursor": r1["next_cursor"]}
    ).json()
    assert [i["id"] for i in r2["items"]] == [ids["main"]] and r2["next_cursor"] is None
    # since: the old one too; active: seen within the 60 s tracking gate
    since = (now - timedelta(hours=3)).isoformat()
    got = client.get("/api/v1/tracks", headers=ADMIN, params={"since": since}).json()["items"]
    mine = set(ids.values())  # (the ingest's own site tracks of the two detections, 30 min old)
    assert [i["id"] for i in got if i["id"] in mine] == [
        ids["newest"],
        ids["idle"],
        ids["main"],
        ids["old"],
    ]
    got = client.get("/api/v1/tracks", headers=ADMIN, params={"active": "true"}).json()["items"]
    assert [i["id"] for i in got] == [ids["newest"], ids["main"]]

    # the path, oldest first, with each point's source and ellipse
    r = client.get(f"/api/v1/tracks/{ids['main']}", headers=ADMIN)
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["id"] == ids["main"] and d["member_tracks"] == m["member_tracks"]
    assert d["points_truncated"] is False
    got_pts = d["points"]
    assert [p["source"] for p in got_pts] == ["single", "fused", "fused"]
    times = [datetime.fromisoformat(p["captured_at"]) for p in got_pts]
    assert times == sorted(times) and times[0] == now - timedelta(seconds=8)
    for p, (_, _, _, sz, ang, cams, dets), (a, b, az) in zip(
        got_pts, pts, [(40.0, 6.0, 100.0), (3.0, 1.5, 30.0), (2.5, 2.0, 170.0)], strict=True
    ):
        assert p["semi_major_m"] == pytest.approx(a, rel=1e-9)
        assert p["semi_minor_m"] == pytest.approx(b, rel=1e-9)
        assert p["azimuth_deg"] == pytest.approx(az, abs=1e-6)
        assert p["sigma_m"] == pytest.approx(a) and p["sigma_z_m"] == sz
        assert p["intersection_angle_deg"] == ang
        assert p["camera_ids"] == cams and p["detection_ids"] == dets
    assert got_pts[0]["height_m"] == 2300.0 and got_pts[2]["height_m"] == 2304.0
    # limit keeps the newest points (oldest first); since cuts the older ones
    lim = client.get(f"/api/v1/tracks/{ids['main']}", headers=ADMIN, params={"limit": 2}).json()
    assert [p["height_m"] for p in lim["points"]] == [2302.0, 2304.0] and lim["points_truncated"]
    cut = (now - timedelta(seconds=7)).isoformat()
    got = client.get(f"/api/v1/tracks/{ids['main']}", headers=ADMIN, params={"since": cut})
    assert [p["height_m"] for p in got.json()["points"]] == [2302.0, 2304.0]

    # errors name what is wrong
    assert client.get("/api/v1/tracks/999999", headers=ADMIN).status_code == 404
    for path, params, field in [
        (f"/api/v1/tracks/{ids['main']}", {"limit": 0}, "limit"),
        (f"/api/v1/tracks/{ids['main']}", {"since": "yesterday"}, "since"),
        ("/api/v1/tracks", {"since": "2026-01-01T00:00:00"}, "since"),  # no time zone
        ("/api/v1/tracks", {"cursor": "!!"}, "cursor"),
        ("/api/v1/tracks/abc", {}, "track_id"),
    ]:
        r = client.get(path, headers=ADMIN, params=params)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == field, (path, r.text)

    # scopes: read reads, ingest does not; nobody without a key
    read, ingest = _key(client, ["read"]), _key(client, ["ingest"])
    for path in ("/api/v1/tracks", f"/api/v1/tracks/{ids['main']}"):
        assert client.get(path, headers=read).status_code == 200
        assert client.get(path, headers=ingest).status_code == 403
        assert client.get(path).status_code == 401


def ellipse_axes(cov: list[list[float]]) -> tuple[float, float]:
    """Semi axes of the horizontal block, by the closed form of a 2x2 symmetric matrix."""
    a, b, c = cov[0][0], cov[0][1], cov[1][1]
    mid, rad = (a + c) / 2, math.hypot((a - c) / 2, b)
    return math.sqrt(mid + rad), math.sqrt(max(mid - rad, 0.0))


def _decode(data: bytes) -> np.ndarray:  # type: ignore[type-arg]
    """A JPEG as a BGR array."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img


def _box_pixels(img: np.ndarray, bbox: list[float]) -> int:  # type: ignore[type-arg]
    """Pixels of the box colour on the box's outline (±3 px)."""
    x1, y1, x2, y2 = (int(round(c)) for c in bbox)
    near = np.zeros(img.shape[:2], bool)
    cv2.rectangle(near.view(np.uint8), (x1, y1), (x2, y2), 1, 7)
    diff = np.abs(img.astype(int) - np.array(BOX_BGR)).sum(axis=2)
    return int(((diff < 90) & near).sum())


def test_alarm_evidence_from_each_camera(client: TestClient) -> None:
    """An alarm of a machine two cameras saw answers its site track and cameras; its
    evidence per camera is that camera's own stored frame (its size, its pixels away from
    the drawing) with that camera's box drawn; a camera not among the alarm's is a 404, a
    camera of the alarm with no frame kept a 404 (and a null url in the detail), a
    non-integer camera_id a 422 naming it."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    c2, px2 = _second_camera(client, s)
    c3, _ = _second_camera(client, s, name="三号塔")
    t = t0()
    f1 = _frame(client, s.camera_id, PTZ, t, 1920, 1080, seed=1)
    d1 = _detect(
        client,
        batch(
            s,
            [{"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "e-1"}],
            t,
            frame_id=f1,
        ),
    )
    alarm_id = d1["alarm_id"]
    assert alarm_id
    t2 = t + timedelta(seconds=1)
    f2 = _frame(client, c2, PTZ2, t2, CAM2["width"], CAM2["height"], seed=2)
    bbox2 = box(px2["cross"], w=5, h=3)
    body2 = {
        "camera_id": c2,
        "captured_at": t2.isoformat(),
        "ptz": PTZ2,
        "frame_id": f2,
        "objects": [{"class": "excavator", "bbox": bbox2, "track_id": "A"}],
    }
    d2 = _detect(client, body2)
    with _db(client) as db:
        st = _site_track(db, "excavator", [t, t2], [s.camera_id, c2], [d1["track_id"]])
        db.execute(update(Detection).where(Detection.id == d2["id"]).values(site_track_id=st.id))
        db.execute(
            update(Alarm)
            .where(Alarm.id == alarm_id)
            .values(site_track_id=st.id, camera_ids=[s.camera_id, c2, c3])
        )
        st_id = st.id

    d = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()
    assert d["alarm"]["site_track_id"] == st_id
    assert d["alarm"]["camera_ids"] == [s.camera_id, c2, c3]
    listed = client.get("/api/v1/alarms", headers=ADMIN).json()["items"]
    assert [(a["site_track_id"], a["camera_ids"]) for a in listed if a["id"] == alarm_id] == [
        (st_id, [s.camera_id, c2, c3])
    ]
    ev = {e["camera_id"]: e for e in d["camera_evidence"]}
    assert [e["camera_id"] for e in d["camera_evidence"]] == [s.camera_id, c2, c3]
    assert ev[s.camera_id]["own"] and ev[s.camera_id]["url"] == d["evidence_url"]
    assert ev[s.camera_id]["frame_id"] == f1
    assert ev[c2] == {
        "camera_id": c2,
        "camera_name": "二号塔 <b>",
        "own": False,
        "url": f"/api/v1/alarms/{alarm_id}/evidence.jpg?camera_id={c2}",
        "frame_id": f2,
        "captured_at": ev[c2]["captured_at"],
        "detection_id": d2["id"],
    }
    assert datetime.fromisoformat(ev[c2]["captured_at"]) == t2
    assert ev[c3]["url"] is None and ev[c3]["frame_id"] is None  # it sent no frame

    # the second camera's evidence: its frame, its box
    r = client.get(ev[c2]["url"], headers=ADMIN)
    assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
    img = _decode(r.content)
    stored = _decode(client.get(f"/api/v1/frames/{f2}.jpg", headers=ADMIN).content)
    assert img.shape == stored.shape == (CAM2["height"], CAM2["width"], 3)
    assert _box_pixels(img, bbox2) > 15  # a 5x3 px machine: its outline, not noise
    assert _box_pixels(stored, bbox2) < 5
    # away from the box, the licence lines and the stamp the picture is the stored frame
    diff = np.abs(img.astype(int) - stored.astype(int)).max(axis=2)
    assert np.median(diff) <= 3
    # the default stays the alarm's own camera's evidence, 1920x1080
    own = _decode(client.get(d["evidence_url"], headers=ADMIN).content)
    assert own.shape == (1080, 1920, 3)
    same = client.get(
        f"/api/v1/alarms/{alarm_id}/evidence.jpg",
        headers=ADMIN,
        params={"camera_id": s.camera_id},
    )
    assert _decode(same.content).shape == (1080, 1920, 3)

    base = f"/api/v1/alarms/{alarm_id}/evidence.jpg"
    other, _ = _second_camera(client, s, name="四号塔")  # a camera that did not see it
    for cid in (other, 999_999):
        r = client.get(base, headers=ADMIN, params={"camera_id": cid})
        assert r.status_code == 404 and "did not see" in r.text, r.text
    assert client.get(base, headers=ADMIN, params={"camera_id": c3}).status_code == 404
    for bad in ("abc", "1.5", "0"):
        r = client.get(base, headers=ADMIN, params={"camera_id": bad})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "camera_id"]
    read = _key(client, ["read"])
    assert client.get(ev[c2]["url"], headers=read).status_code == 200
    assert client.get(ev[c2]["url"]).status_code == 401


def test_two_cameras_through_ingest(client: TestClient) -> None:
    """Both towers report the excavator (POST /detections): the answers' site track is one,
    GET /tracks/{id} lists both camera tracks, the path holds every detection, a fused
    point carries both cameras, its position is the detection's and lies within 3 sigma of
    the true ground point (pyproj's geodesic), its sigma is the ellipse's major axis; the
    one alarm names both cameras and shows the second camera's own frame."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    c2, px2 = _second_camera(client, s)
    t = t0()
    answers = []
    for k in range(3):
        at = t + timedelta(seconds=10 * k)
        f1 = _frame(client, s.camera_id, PTZ, at, 1920, 1080, seed=k)
        obj1 = {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "e-1"}
        answers.append(_detect(client, batch(s, [obj1], at, frame_id=f1)))
        at2 = at + timedelta(seconds=0.5)
        f2 = _frame(client, c2, PTZ2, at2, CAM2["width"], CAM2["height"], seed=10 + k)
        obj2 = {"class": "excavator", "bbox": box(px2["cross"], w=5, h=3), "track_id": "A"}
        body = {"camera_id": c2, "captured_at": at2.isoformat(), "ptz": PTZ2, "frame_id": f2}
        answers.append(_detect(client, {**body, "objects": [obj2]}))
    ids = {a["site_track_id"] for a in answers}
    assert len(ids) == 1 and None not in ids, ids
    st_id = ids.pop()
    d = client.get(f"/api/v1/tracks/{st_id}", headers=ADMIN).json()
    assert d["cls"] == "excavator" and d["camera_ids"] == [s.camera_id, c2]
    assert {(m["camera_id"], m["client_track_id"]) for m in d["member_tracks"]} == {
        (s.camera_id, "e-1"),
        (c2, "A"),
    }
    assert d["point_count"] == len(d["points"])
    listed = {i for p in d["points"] for i in p["detection_ids"]}
    assert {a["id"] for a in answers} <= listed
    times = [datetime.fromisoformat(p["captured_at"]) for p in d["points"]]
    assert times == sorted(times)
    fused = [p for p in d["points"] if p["source"] == "fused"]
    assert fused, [p["source"] for p in d["points"]]
    geod = Geod(ellps="WGS84")
    lon0, lat0 = SPOTS["cross"]
    by_id = {a["id"]: a for a in answers}
    matched = 0
    for p in fused:
        assert p["camera_ids"] == [s.camera_id, c2]
        assert p["intersection_angle_deg"] > 5 and p["sigma_z_m"] is not None
        assert p["semi_major_m"] == pytest.approx(p["sigma_m"], rel=1e-6)
        assert p["semi_minor_m"] <= p["semi_major_m"]
        dets = [by_id[i] for i in p["detection_ids"] if i in by_id]
        for a in (a for a in dets if a.get("position_source") == "fused"):
            # the fused detection answered the point's position
            assert (a["latitude"], a["longitude"]) == pytest.approx(
                (p["latitude"], p["longitude"]), abs=1e-9
            )
            matched += 1
        _, _, err = geod.inv(lon0, lat0, p["longitude"], p["latitude"])
        assert err < 3 * p["sigma_m"] + 1.0, (err, p["sigma_m"])
    assert matched >= 1
    assert d["last_source"] == d["points"][-1]["source"]
    assert d["last_sigma_m"] == pytest.approx(d["points"][-1]["sigma_m"])

    alarms = {a["alarm_id"] for a in answers}
    assert len(alarms) == 1 and None not in alarms, alarms
    alarm_id = alarms.pop()
    assert d["open_alarm_ids"] == [alarm_id]
    detail = client.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()
    assert detail["alarm"]["site_track_id"] == st_id
    assert sorted(detail["alarm"]["camera_ids"]) == [s.camera_id, c2]
    second = [e for e in detail["camera_evidence"] if e["camera_id"] == c2]
    assert len(second) == 1 and second[0]["url"], detail["camera_evidence"]
    img = _decode(client.get(second[0]["url"], headers=ADMIN).content)
    assert img.shape == (CAM2["height"], CAM2["width"], 3)
    assert _box_pixels(img, box(px2["cross"], w=5, h=3)) > 15
