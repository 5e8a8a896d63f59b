"""Detection ingest over HTTP: locate, classify, idempotency, bad input, unlocated."""

from __future__ import annotations

import json
import time
from datetime import timedelta

from fastapi.testclient import TestClient

from tests.conftest import ADMIN
from tests.ingest_helpers import batch, box, make_site, post_frame, t0
from tests.test_spatial_api import PTZ, _camera


def _count(client: TestClient) -> int:
    """Detections stored so far (through the alarm-free track of stats: the exports)."""
    return sum(1 for _ in client.get("/api/v1/alarms/export.csv", headers=ADMIN).text.splitlines())


def test_every_relation_of_design_6(client: TestClient) -> None:
    """One batch: inside, uncertain, cross_border, illegal_mining, expired_licence,
    restricted_zone (a truck) and an ignored truck, each with distances and p_outside."""
    s = make_site(client)
    objs = [
        {"class": "excavator", "confidence": 0.9, "bbox": box(s.px["inside"])},
        {"class": "excavator", "bbox": box(s.px["edge"])},
        {"class": "bulldozer", "bbox": box(s.px["cross"])},
        {"class": "excavator", "bbox": box(s.px["far"])},
        {"class": "loader", "bbox": box(s.px["expired"])},
        {"class": "truck", "bbox": box(s.px["zone"])},
        {"class": "truck", "bbox": box(s.px["inside"])},
    ]
    r = client.post("/api/v1/detections", headers=ADMIN, json=batch(s, objs, t0()))
    assert r.status_code == 201, r.text
    d = r.json()["detections"]
    rel = [x["relation"] for x in d]
    assert rel == [
        "inside",
        "uncertain",
        "cross_border",
        "illegal_mining",
        "expired_licence",
        "restricted_zone",
        "ignored",
    ]
    assert all(x["status"] == "located" for x in d)
    inside, edge, cross, far, expired, zone, truck = d
    assert inside["mine_id"] == s.mine_id and -420 < inside["distance_to_boundary_m"] < -350
    assert inside["p_outside"] < 1e-6
    assert 0.05 < edge["p_outside"] < 0.95 and 10 < edge["distance_to_boundary_m"] < 60
    assert cross["mine_id"] == s.mine_id and 350 < cross["distance_to_boundary_m"] < 420
    assert cross["p_outside"] > 0.999
    assert far["mine_id"] is None and far["distance_to_boundary_m"] > 500
    assert expired["mine_id"] == s.expired_id
    assert zone["zone_id"] == s.zone_id
    assert "only counts in restricted zones" in truck["reason"]
    for x in d:
        assert x["uncertainty"]["semi_major_m"] > 0 and x["track_id"] is not None
        # DESIGN.md §9 name, and the old one as its deprecated alias for one release
        assert x["boundary_distance_m"] == x["distance_to_boundary_m"]
        assert x["range_m"] > 1000
        assert abs(x["latitude"] - 46.43) < 0.02 and abs(x["longitude"] - 8.05) < 0.03
    assert len({x["track_id"] for x in d}) == 7
    # the ground points land where they were projected from
    assert abs(inside["longitude"] - 8.060) < 0.0005 and abs(inside["latitude"] - 46.430) < 0.0005


def test_ground_point_overrides_the_box_bottom(client: TestClient) -> None:
    """An explicit ground_point is what gets located."""
    s = make_site(client)
    obj = {"class": "excavator", "bbox": box(s.px["far"]), "ground_point": list(s.px["cross"])}
    d = client.post("/api/v1/detections", headers=ADMIN, json=batch(s, [obj], t0())).json()
    assert d["detections"][0]["relation"] == "cross_border"


def test_idempotent_retry_and_conflicting_reuse(client: TestClient) -> None:
    """A retried batch answers as the first and stores nothing; another body is a 409."""
    s = make_site(client)
    body = batch(s, [{"class": "excavator", "bbox": box(s.px["inside"]), "track_id": "t-1"}], t0())
    key = {**ADMIN, "Idempotency-Key": "batch-0001"}
    first = client.post("/api/v1/detections", headers=key, json=body)
    again = client.post("/api/v1/detections", headers=key, json=body)
    assert first.status_code == again.status_code == 201
    assert first.json() == again.json()
    other = {**body, "captured_at": (t0() + timedelta(seconds=1)).isoformat()}
    clash = client.post("/api/v1/detections", headers=key, json=other)
    assert clash.status_code == 409 and "Idempotency-Key" in clash.json()["detail"]
    # without the key the same body is a new detection on the same track
    third = client.post("/api/v1/detections", headers=ADMIN, json=body).json()["detections"][0]
    assert third["id"] == first.json()["detections"][0]["id"] + 1
    assert third["track_id"] == first.json()["detections"][0]["track_id"]


def test_unlocated_detections_are_kept_with_the_reason(client: TestClient) -> None:
    """No calibration, or a ray into the sky: stored as unlocated, never dropped."""
    s = make_site(client)
    sky = client.post(
        "/api/v1/detections",
        headers=ADMIN,
        json=batch(s, [{"class": "excavator", "bbox": [900, 2, 940, 30], "track_id": "s"}], t0()),
    ).json()
    d = sky["detections"][0]
    assert d["status"] == "unlocated" and d["relation"] == "unlocated" and "sky" in d["reason"]
    assert d["id"] and d["latitude"] is None and d["track_id"] is not None
    bare = _camera(client, with_mine=False)
    r = client.post(
        "/api/v1/detections",
        headers=ADMIN,
        json={
            "camera_id": bare,
            "captured_at": t0().isoformat(),
            "ptz": PTZ,
            "objects": [{"class": "excavator", "bbox": [10, 10, 50, 40]}],
        },
    )
    assert r.status_code == 201, r.text
    d = r.json()["detections"][0]
    assert d["status"] == "unlocated" and "has no calibration" in d["reason"]
    zoom = client.post(
        "/api/v1/detections",
        headers=ADMIN,
        json=batch(
            s,
            [{"class": "excavator", "bbox": box(s.px["inside"])}],
            t0(),
            ptz={**PTZ, "tilt": -200},
        ),
    )
    assert zoom.status_code == 201 and "elevation" in zoom.json()["detections"][0]["reason"]


def test_bad_input_is_a_422_naming_the_object_and_field(client: TestClient) -> None:
    """Backwards box, box off the image, bad class name, future time, NaN, foreign frame."""
    s = make_site(client)
    good = {"class": "excavator", "bbox": box(s.px["inside"])}
    cases = [
        ([good, {**good, "bbox": [100, 100, 90, 120]}], {}, ["body", "objects", 1, "bbox"]),
        ([{**good, "bbox": [1900, 100, 1930, 120]}], {}, ["body", "objects", 0, "bbox"]),
        ([{**good, "class": "Excavator!"}], {}, ["body", "objects", 0, "class"]),
        ([{**good, "ground_point": [5000, 10]}], {}, ["body", "objects", 0, "ground_point"]),
        ([good], {"captured_at": (t0() + timedelta(days=2)).isoformat()}, ["body", "captured_at"]),
        ([good], {"frame_id": "0" * 32}, ["body", "frame_id"]),
    ]
    for objs, extra, loc in cases:
        r = client.post("/api/v1/detections", headers=ADMIN, json={**batch(s, objs, t0()), **extra})
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["loc"] == loc, r.text
    raw = json.dumps(batch(s, [good], t0())).replace('"confidence"', '"x"')
    raw = raw.replace('"bbox": [', '"bbox": [NaN, ', 1)
    r = client.post(
        "/api/v1/detections", headers={**ADMIN, "Content-Type": "application/json"}, content=raw
    )
    assert r.status_code == 422
    naive = {**batch(s, [good], t0()), "captured_at": "2026-01-01T00:00:00"}
    assert client.post("/api/v1/detections", headers=ADMIN, json=naive).status_code == 422
    missing = client.post(
        "/api/v1/detections", headers=ADMIN, json={**batch(s, [good], t0()), "camera_id": 999}
    )
    assert missing.status_code == 404
    # nothing of the refused batches was stored: the next detection is the first one
    ok = client.post("/api/v1/detections", headers=ADMIN, json=batch(s, [good], t0())).json()
    assert ok["detections"][0]["id"] == 1


def test_frames_are_stored_checked_and_expired(db_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A JPEG of the camera's size is stored; others are 422; old frames expire except
    the latest and evidence."""
    from app.main import create_app
    from tests.conftest import make_settings

    with TestClient(create_app(make_settings(db_url, tmp_path, frame_ttl_s=1))) as client:
        s = make_site(client)
        t = t0()
        first = post_frame(client, s, t)
        meta = client.get(f"/api/v1/cameras/{s.camera_id}/frames/latest", headers=ADMIN).json()
        assert meta["frame_id"] == first and meta["ptz"] == PTZ and meta["width"] == 1920
        img = client.get(meta["url"], headers=ADMIN)
        assert img.status_code == 200 and img.content[:2] == b"\xff\xd8"
        url = f"/api/v1/cameras/{s.camera_id}/frames"
        form = {"captured_at": t.isoformat(), **{k: str(v) for k, v in PTZ.items()}}
        bad = client.post(
            url, headers=ADMIN, data=form, files={"file": ("a.jpg", b"GIF89a", "image/jpeg")}
        )
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "file"]
        from tests.ingest_helpers import jpeg

        small = client.post(
            url, headers=ADMIN, data=form, files={"file": ("a.jpg", jpeg(640, 480), "image/jpeg")}
        )
        assert small.status_code == 422 and "640x480" in small.json()["detail"][0]["msg"]
        time.sleep(1.5)  # frames expire by server receive time
        later = post_frame(client, s, t + timedelta(seconds=120))
        assert client.get(f"/api/v1/frames/{first}.jpg", headers=ADMIN).status_code == 404
        assert client.get(f"/api/v1/frames/{later}.jpg", headers=ADMIN).status_code == 200


def test_detections_filter_names_an_unknown_relation(client: TestClient) -> None:
    """GET /detections?relation= takes a relation of the vocabulary; another is a 422 on it."""
    ok = client.get("/api/v1/detections?relation=cross_border", headers=ADMIN)
    assert ok.status_code == 200, ok.text
    bad = client.get("/api/v1/detections?relation=crossborder", headers=ADMIN)
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "relation"]
