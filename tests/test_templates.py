"""The equipment-template library (issue 21): a detection's box cut from its real frame into
a grey silhouette PNG, listed, served, deleted; the scopes, the cap, bad ids."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import cv2
import numpy as np
from fastapi.testclient import TestClient

from app.db.detection_models import EquipmentTemplate
from tests.conftest import ADMIN
from tests.ingest_helpers import PTZ, Site, batch, box, make_site, t0
from tests.test_auth import _key

FULL = 500  # templates the library holds at most
MARGIN = 3  # the library's margin around a box, frame pixels (app/services/templates.py)


def scene_jpeg(bbox: list[float]) -> bytes:
    """A dark 1920x1080 frame with a bright machine filling exactly the box's whole pixels,
    and a mid-grey stripe across its top half (so the silhouette has inner structure)."""
    img = np.full((1080, 1920, 3), 40, np.uint8)
    x1, y1, x2, y2 = (int(round(c)) for c in bbox)
    img[y1:y2, x1:x2] = (0, 200, 255)  # construction yellow (BGR)
    img[y1 : (y1 + y2) // 2, x1:x2] = (120, 120, 120)
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()


def post_frame(client: TestClient, site: Site, jpeg: bytes, at: Any) -> str:
    """Upload a frame at PTZ; its id."""
    r = client.post(
        f"/api/v1/cameras/{site.camera_id}/frames",
        headers=ADMIN,
        data={"captured_at": at.isoformat(), **{k: str(v) for k, v in PTZ.items()}},
        files={"file": ("f.jpg", jpeg, "image/jpeg")},
    )
    assert r.status_code == 201, r.text
    return r.json()["frame_id"]


def detect(client: TestClient, site: Site, bbox: list[float], at: Any, **kw: Any) -> int:
    """Post one truck with this box; its detection id."""
    body = batch(site, [{"class": "truck", "bbox": bbox}], at, **kw)
    r = client.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]["id"]  # type: ignore[no-any-return]


def whole(bbox: list[float]) -> tuple[int, int]:
    """The crop's size in frame pixels: the box's whole pixels plus the margin each side."""
    x1, y1, x2, y2 = bbox
    return (
        int(np.ceil(x2)) - int(np.floor(x1)) + 2 * MARGIN,
        int(np.ceil(y2)) - int(np.floor(y1)) + 2 * MARGIN,
    )


def png_of(client: TestClient, url: str, headers: dict[str, str]) -> np.ndarray:  # type: ignore[type-arg]
    """A template's PNG, decoded as stored (no conversion)."""
    r = client.get(url, headers=headers)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint8
    return img


def test_a_detection_becomes_a_grey_silhouette(client: TestClient) -> None:
    """Its box and margin, grey, stretched to 0..255, the crop's aspect; listed and audited;
    a read key lists and fetches it but cannot add or delete; a supervisor key deletes."""
    site = make_site(client)
    bbox = [float(c) for c in np.round(box(site.px["inside"], 60, 36))]
    t = t0()
    fid = post_frame(client, site, scene_jpeg(bbox), t)
    det = detect(client, site, bbox, t, frame_id=fid)
    read = {"Authorization": f"Bearer {_key(client, ['read'])}"}
    operate = {"Authorization": f"Bearer {_key(client, ['read', 'operate'])}"}
    ingest = {"Authorization": f"Bearer {_key(client, ['ingest'])}"}
    want = {"detection_id": det, "class": "excavator"}
    for h in (read, ingest):
        assert client.post("/api/v1/templates", headers=h, json=want).status_code == 403
    r = client.post("/api/v1/templates", headers=operate, json=want)
    assert r.status_code == 201, r.text
    tp = r.json()
    assert tp["class"] == "excavator" and tp["detection_id"] == det
    assert (
        tp["created_by"].startswith("key:") and tp["png_url"] == f"/api/v1/templates/{tp['id']}.png"
    )
    w, h = whole(bbox)
    assert (tp["width"], tp["height"]) == (w, h)  # small enough to keep at frame scale
    img = png_of(client, tp["png_url"], read)
    assert img.ndim == 2 and img.shape == (h, w)  # one grey channel, the crop's aspect
    assert img.min() == 0 and img.max() == 255  # normalised
    # the margin is the dark ground, the bottom half the bright body, the stripe between
    assert img[:MARGIN, :].max() < 40 and img[:, :MARGIN].max() < 40
    body = img[MARGIN + 3 * 36 // 4 - 2 : MARGIN + 36 - 3, MARGIN + 3 : w - MARGIN - 3]
    stripe = img[MARGIN + 3 : MARGIN + 36 // 2 - 3, MARGIN + 3 : w - MARGIN - 3]
    assert body.min() > 200, body.min()
    assert 60 < float(stripe.mean()) < 200 and float(stripe.mean()) < float(body.mean()) - 40
    # listed to readers, with the PNG's url
    got = client.get("/api/v1/templates", headers=read)
    assert got.status_code == 200
    assert [x["id"] for x in got.json()["items"]] == [tp["id"]]
    assert got.json()["items"][0] == tp
    assert client.get("/api/v1/templates?class=truck", headers=read).json()["items"] == []
    assert client.get("/api/v1/templates", headers=ingest).status_code == 403
    entry = client.get("/api/v1/audit", headers=ADMIN).json()["items"][0]
    assert entry["action"] == "template.create" and entry["target_id"] == str(tp["id"])
    assert entry["details"]["frame_id"] == fid and entry["details"]["detection_id"] == det
    # the same detection as the same class again: 409; as another class: a second template
    again = client.post("/api/v1/templates", headers=operate, json=want)
    assert again.status_code == 409 and f"template {tp['id']}" in again.json()["detail"]
    other = client.post("/api/v1/templates", headers=operate, json={"detection_id": det})
    assert other.status_code == 201 and other.json()["class"] == "truck"  # the detection's
    # deleting: not with a read key; a supervisor's key may
    assert client.delete(f"/api/v1/templates/{tp['id']}", headers=read).status_code == 403
    assert client.delete(f"/api/v1/templates/{tp['id']}", headers=operate).status_code == 204
    assert client.get(tp["png_url"], headers=read).status_code == 404
    assert client.delete(f"/api/v1/templates/{tp['id']}", headers=operate).status_code == 404
    entry = client.get("/api/v1/audit", headers=ADMIN).json()["items"][0]
    assert entry["action"] == "template.delete" and entry["target_id"] == str(tp["id"])
    left = client.get("/api/v1/templates", headers=read).json()["items"]
    assert [x["id"] for x in left] == [other.json()["id"]]


def test_a_large_box_is_shrunk_to_128_px_keeping_its_aspect(client: TestClient) -> None:
    """A 500x180 px box: 128 px on its long side, the crop's aspect within a pixel; the
    detection's nearest frame at its PTZ serves when the batch named none."""
    site = make_site(client)
    u, v = site.px["inside"]
    bbox = [round(u - 250.0), round(v - 180.0), round(u + 250.0), round(v)]
    t = t0()
    post_frame(client, site, scene_jpeg(bbox), t - timedelta(seconds=2))
    det = detect(client, site, bbox, t)  # no frame_id: the frame 2 s before is the nearest
    r = client.post("/api/v1/templates", headers=ADMIN, json={"detection_id": det})
    assert r.status_code == 201, r.text
    tp = r.json()
    w, h = whole(bbox)
    assert tp["width"] == 128 and abs(tp["height"] - 128 * h / w) <= 1, (tp, w, h)
    img = png_of(client, tp["png_url"], ADMIN)
    assert img.shape == (tp["height"], tp["width"])
    assert img.min() == 0 and img.max() == 255


def test_no_frame_unknown_ids_and_bad_bodies(client: TestClient) -> None:
    """A detection without a frame is refused naming detection_id; unknown ids 404; ids
    and classes that are no ids or classes 422 naming the field."""
    site = make_site(client)
    t = t0()
    lonely = detect(client, site, box(site.px["inside"], 40, 30), t)
    r = client.post("/api/v1/templates", headers=ADMIN, json={"detection_id": lonely})
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["loc"] == ["body", "detection_id"] and "no frame" in d["msg"], d
    # a frame at another PTZ near it is not the detection's picture
    other = {**PTZ, "pan": PTZ["pan"] + 5}
    r = client.post(
        f"/api/v1/cameras/{site.camera_id}/frames",
        headers=ADMIN,
        data={"captured_at": t.isoformat(), **{k: str(v) for k, v in other.items()}},
        files={"file": ("f.jpg", scene_jpeg([10, 10, 20, 20]), "image/jpeg")},
    )
    assert r.status_code == 201, r.text
    r = client.post("/api/v1/templates", headers=ADMIN, json={"detection_id": lonely})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "detection_id"]
    r = client.post("/api/v1/templates", headers=ADMIN, json={"detection_id": 987654})
    assert r.status_code == 404 and "detection 987654" in r.json()["detail"]
    bad: list[tuple[Any, list[Any]]] = [
        ({"detection_id": 0}, ["body", "detection_id"]),
        ({"detection_id": -3}, ["body", "detection_id"]),
        ({"detection_id": "abc"}, ["body", "detection_id"]),
        ({"detection_id": 2**63}, ["body", "detection_id"]),
        ({"detection_id": 1.5}, ["body", "detection_id"]),
        ({"detection_id": None}, ["body", "detection_id"]),
        ({}, ["body", "detection_id"]),
        ({"detection_id": lonely, "class": "Excavator!"}, ["body", "class"]),
        ({"detection_id": lonely, "class": "x" * 41}, ["body", "class"]),
        ({"detection_id": lonely, "class": "<img src=x>"}, ["body", "class"]),
        ({"detection_id": lonely, "png": "x"}, ["body", "png"]),
    ]
    for body, loc in bad:
        r = client.post("/api/v1/templates", headers=ADMIN, json=body)
        assert r.status_code == 422, (body, r.text)
        assert loc in [e["loc"] for e in r.json()["detail"]], (body, r.json())
    assert client.post("/api/v1/templates", headers=ADMIN, content=b"{").status_code == 422
    for path in ("0.png", "-1.png", "abc.png", "1e9.png", f"{2**63}.png", "1.jpg"):
        got = client.get(f"/api/v1/templates/{path}", headers=ADMIN).status_code
        assert got in (404, 405, 422), (path, got)  # 1.jpg: the DELETE route's path
    assert client.get("/api/v1/templates/424242.png", headers=ADMIN).status_code == 404
    for path in ("0", "abc", "1.5", f"{2**63}"):
        assert client.delete(f"/api/v1/templates/{path}", headers=ADMIN).status_code == 422
    assert client.delete("/api/v1/templates/424242", headers=ADMIN).status_code == 404
    for q in ("class=Bad!", "limit=0", "limit=501", "cursor=%%%"):
        assert client.get(f"/api/v1/templates?{q}", headers=ADMIN).status_code == 422, q


def test_the_library_is_capped(client: TestClient) -> None:
    """Past the cap a new template is refused with 409; one deleted makes room."""
    site = make_site(client)
    bbox = [float(c) for c in np.round(box(site.px["inside"], 30, 20))]
    t = t0()
    fid = post_frame(client, site, scene_jpeg(bbox), t)
    det = detect(client, site, bbox, t, frame_id=fid)
    png = cv2.imencode(".png", np.zeros((4, 4), np.uint8))[1].tobytes()
    with client.app.state.session_factory() as s:  # type: ignore[attr-defined]
        s.add_all(
            EquipmentTemplate(cls="truck", png=png, width=4, height=4, created_by="test")
            for _ in range(FULL)
        )
        s.commit()
    r = client.post("/api/v1/templates", headers=ADMIN, json={"detection_id": det})
    assert r.status_code == 409 and "full" in r.json()["detail"], r.text
    first = client.get("/api/v1/templates?limit=1", headers=ADMIN).json()["items"][0]["id"]
    assert client.delete(f"/api/v1/templates/{first}", headers=ADMIN).status_code == 204
    r = client.post("/api/v1/templates", headers=ADMIN, json={"detection_id": det})
    assert r.status_code == 201, r.text
