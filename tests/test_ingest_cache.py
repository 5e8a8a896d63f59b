"""Ingest caches camera, calibration, DEM and mine rows per process; the next batch after an
edit uses the edit, in the same process and in another one (issue 14, performance)."""

from __future__ import annotations

import copy
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
from fastapi.testclient import TestClient

from tests.conftest import ADMIN
from tests.ingest_helpers import Site, batch, box, make_site, t0
from tests.servers import running_server, server_env
from tests.test_spatial_api import CAL

SHIFTED = [[8.066, 46.426], [8.075, 46.426], [8.075, 46.434], [8.066, 46.434], [8.066, 46.426]]


def _one(c: Any, s: Site, k: int) -> dict[str, Any]:
    """Post one excavator at the `inside` spot; its detection."""
    body = batch(
        s, [{"class": "excavator", "bbox": box(s.px["inside"])}], t0() + timedelta(seconds=k)
    )
    r = c.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]


def _edit_and_check(writer: Any, reader: Any, s: Site) -> None:
    """A batch through `reader`, an edit through `writer`, the next batch through `reader`."""
    before = _one(reader, s, 0)
    assert before["relation"] == "inside" and before["mine_id"] == s.mine_id
    # the licence moves east: the spot is now outside it, within the cross-border radius
    r = writer.put(
        f"/api/v1/mines/{s.mine_id}",
        headers=ADMIN,
        json={"licensed_area": {"type": "Polygon", "coordinates": [SHIFTED]}},
    )
    assert r.status_code == 200, r.text
    moved = _one(reader, s, 1)
    assert moved["relation"] == "cross_border", moved
    # a new calibration (active at once) turned by 1 degree moves the located point
    cal = copy.deepcopy(CAL)
    cal["mount"]["azimuth_offset_deg"] = 1.0
    r = writer.post(f"/api/v1/cameras/{s.camera_id}/calibrations", headers=ADMIN, json=cal)
    assert r.status_code == 201, r.text
    turned = _one(reader, s, 2)
    assert (
        abs(turned["longitude"] - moved["longitude"]) + abs(turned["latitude"] - moved["latitude"])
        > 1e-4
    ), (turned, moved)
    # and back to version 1
    r = writer.post(f"/api/v1/cameras/{s.camera_id}/calibrations/1/activate", headers=ADMIN)
    assert r.status_code == 200, r.text
    back = _one(reader, s, 3)
    assert abs(back["longitude"] - moved["longitude"]) < 1e-9
    assert abs(back["latitude"] - moved["latitude"]) < 1e-9


def test_next_batch_sees_a_moved_licence_and_a_new_calibration(client: TestClient) -> None:
    """One process, both backends."""
    s = make_site(client)
    _edit_and_check(client, client, s)


def test_another_process_sees_the_edit_at_its_next_batch(pg_url: str, tmp_path: Path) -> None:
    """Two servers on one PostgreSQL database: edits through one, batches through the other
    (whose caches were warm)."""
    env = server_env(pg_url, tmp_path)
    with (
        running_server(env) as a,
        running_server(env) as b,
        httpx.Client(base_url=a, timeout=60) as ca,
        httpx.Client(base_url=b, timeout=60) as cb,
    ):
        s = make_site(ca)
        _edit_and_check(ca, cb, s)
