"""Idempotency-Key is scoped by the API key's id, not its (non-unique) name (issue 14 #12)."""

from __future__ import annotations

from datetime import timedelta

from fastapi.testclient import TestClient

from tests.conftest import ADMIN
from tests.ingest_helpers import batch, box, make_site, t0


def _key(client: TestClient, name: str) -> dict[str, str]:
    """Headers of a new ingest key called `name`."""
    r = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": name, "scopes": ["ingest"]})
    assert r.status_code == 201, r.text
    return {"Authorization": f"Bearer {r.json()['key']}"}


def _stored(client: TestClient, camera_id: int) -> list[int]:
    """Ids of the camera's stored detections."""
    r = client.get(f"/api/v1/detections?camera_id={camera_id}&limit=100", headers=ADMIN)
    assert r.status_code == 200, r.text
    return sorted(d["id"] for d in r.json()["items"])


def test_two_keys_with_one_name_do_not_share_idempotency(client: TestClient) -> None:
    """Same name, same Idempotency-Key, different bodies: both batches are stored; the
    same key (same id) still replays its own first answer."""
    s = make_site(client)
    a, b = _key(client, "tower-detector"), _key(client, "tower-detector")
    obj = {"class": "excavator", "bbox": box(s.px["inside"])}
    body_a = batch(s, [obj], t0())
    body_b = batch(s, [obj, obj], t0() + timedelta(seconds=1))
    idem = {"Idempotency-Key": "batch-42"}
    ra = client.post("/api/v1/detections", headers={**a, **idem}, json=body_a)
    rb = client.post("/api/v1/detections", headers={**b, **idem}, json=body_b)
    assert ra.status_code == rb.status_code == 201, (ra.text, rb.text)
    assert len(rb.json()["detections"]) == 2  # b's own answer, not a's
    ids_a = [d["id"] for d in ra.json()["detections"]]
    ids_b = [d["id"] for d in rb.json()["detections"]]
    assert _stored(client, s.camera_id) == sorted(ids_a + ids_b)
    # a retry by the same key replays, stores nothing, and another body is a 409
    again = client.post("/api/v1/detections", headers={**a, **idem}, json=body_a)
    assert again.status_code == 201 and again.json() == ra.json()
    clash = client.post("/api/v1/detections", headers={**a, **idem}, json=body_b)
    assert clash.status_code == 409
    assert _stored(client, s.camera_id) == sorted(ids_a + ids_b)
    # the same body under one Idempotency-Key from both keys: b's copy is stored, not
    # answered with a's
    body_c = batch(s, [obj], t0() + timedelta(seconds=2))
    rc_a = client.post("/api/v1/detections", headers={**a, "Idempotency-Key": "c"}, json=body_c)
    rc_b = client.post("/api/v1/detections", headers={**b, "Idempotency-Key": "c"}, json=body_c)
    assert rc_a.json()["detections"][0]["id"] != rc_b.json()["detections"][0]["id"]
    assert len(_stored(client, s.camera_id)) == len(ids_a + ids_b) + 2


def test_an_answer_stored_before_the_rename_replays_with_todays_names(
    client: TestClient, db_url: str
) -> None:
    """A first answer kept by the previous release (only `distance_to_boundary_m`) comes
    back from a retry with `boundary_distance_m` too (DESIGN.md §9)."""
    from sqlalchemy import create_engine, update
    from sqlalchemy.orm import Session

    from app.db.detection_models import IdempotencyRecord

    s = make_site(client)
    body = batch(s, [{"class": "excavator", "bbox": box(s.px["cross"])}], t0())
    key = {**ADMIN, "Idempotency-Key": "old-release-1"}
    first = client.post("/api/v1/detections", headers=key, json=body)
    assert first.status_code == 201, first.text
    old = first.json()
    for d in old["detections"]:
        d.pop("boundary_distance_m")
    eng = create_engine(db_url)
    with Session(eng) as db:
        db.execute(
            update(IdempotencyRecord)
            .where(IdempotencyRecord.key == "old-release-1")
            .values(response=old)
        )
        db.commit()
    eng.dispose()
    again = client.post("/api/v1/detections", headers=key, json=body).json()["detections"][0]
    want = first.json()["detections"][0]["boundary_distance_m"]
    assert want is not None and want > 0
    assert again["boundary_distance_m"] == again["distance_to_boundary_m"] == want
