"""Drift caught from the picture, through the API: demo frames rendered with a known pose
error are registered against the reference view, the error is measured, announced and
widens the position sigma, and accepting it brings located positions back to the truth."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from pyproj import Geod

from app.demo import faults
from app.demo.render import World, background, draw, view, world_for
from app.demo.scenario import CAMERAS, machines
from app.demo.site import ensure_site
from tests.conftest import ADMIN
from tests.test_incidents_api import _messages

ERROR = (0.3, -0.2, 0.1)  # the injected pan, tilt, roll error (degrees)
GEOD = Geod(ellps="WGS84")


@pytest.fixture(scope="module")
def world() -> World:
    return world_for()


def _frames(world: World, err: tuple[float, float, float]) -> tuple[bytes, list[Any], Any]:
    """Tower A at its preset (true pose off by `err`): JPEG, machines drawn, the view."""
    spec = CAMERAS[0]
    v = view(world, spec, spec.presets[0], pose_error=err)
    img = background(world, v)
    fleet = machines()
    drawn = draw(world, v, img, [(m, *m.at(600.0)) for m in fleet])
    ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return jpg.tobytes(), drawn, v


def _post_frame(client: TestClient, cid: int, jpeg: bytes, at: datetime) -> str:
    p = CAMERAS[0].presets[0]
    r = client.post(
        f"/api/v1/cameras/{cid}/frames",
        headers=ADMIN,
        data={"captured_at": at.isoformat(), "pan": p.pan, "tilt": p.tilt, "zoom": p.zoom},
        files={"file": ("f.jpg", jpeg, "image/jpeg")},
    )
    assert r.status_code == 201, r.text
    return r.json()["frame_id"]


def _miss_m(client: TestClient, cid: int, drawn: list[Any]) -> list[float]:
    """How far the located bottom centres of the drawn boxes are from the machines (m),
    by an independent geodesic distance."""
    p = CAMERAS[0].presets[0]
    pts = [[(d.bbox[0] + d.bbox[2]) / 2, d.bbox[3]] for d in drawn]
    r = client.post(
        f"/api/v1/cameras/{cid}/locate",
        headers=ADMIN,
        json={"ptz": {"pan": p.pan, "tilt": p.tilt, "zoom": p.zoom}, "points": pts},
    )
    assert r.status_code == 200, r.text
    out = []
    for d, q in zip(drawn, r.json()["results"], strict=True):
        assert q["status"] == "located"
        out.append(GEOD.inv(d.lon, d.lat, q["longitude"], q["latitude"])[2])
    return out


def test_drift_measured_announced_and_corrected(
    hooked: TestClient, db_url: str, world: World
) -> None:
    client = hooked
    admin = TestClient(client.app, headers=ADMIN)
    ids = ensure_site(admin, world)
    cid = ids.camera_ids[0]
    t = datetime.now(UTC) - timedelta(hours=1)
    ref, drawn0, _ = _frames(world, (0.0, 0.0, 0.0))
    _post_frame(client, cid, ref, t)
    refs = client.get(f"/api/v1/cameras/{cid}/reference-views", headers=ADMIN).json()
    assert len(refs) == 1  # the first still frame after calibrating
    assert max(_miss_m(client, cid, drawn0)) < 2.0  # the calibration is right at first
    # a check of the same picture: no error
    r = client.post(f"/api/v1/cameras/{cid}/pose-health/check", headers=ADMIN)
    assert r.status_code == 200, r.text
    c = r.json()["check"]
    assert c["pose_method"] == "registration" and c["pose_ok"], c
    assert c["error_deg"] < 0.01 and c["verdict"] == "ok"
    before = client.post(
        f"/api/v1/cameras/{cid}/locate",
        headers=ADMIN,
        json={"ptz": _ptz(), "points": [[640, 500]]},
    ).json()["results"][0]["uncertainty"]["semi_major_m"]
    # the head drifts: three checks above the threshold
    drifted, drawn, _ = _frames(world, ERROR)
    assert min(_miss_m(client, cid, drawn)) > 5.0  # the drift moves the positions
    events: list[str] = []
    for k in range(3):
        _post_frame(client, cid, drifted, t + timedelta(minutes=5 * (k + 1)))
        r = client.post(f"/api/v1/cameras/{cid}/pose-health/check", headers=ADMIN)
        assert r.status_code == 200, r.text
        c = r.json()["check"]
        events += r.json()["events"]
        assert c["pose_ok"], c
        for got, want in zip(
            (c["pan_error_deg"], c["tilt_error_deg"], c["roll_error_deg"]), ERROR, strict=True
        ):
            assert got == pytest.approx(want, abs=0.02), c
        assert c["error_m"] > 5
    assert events == ["camera.drifted"]  # once, at the third check
    sent = _messages(db_url, "camera.")
    assert [e for e, _ in sent] == ["camera.drifted"]
    body = sent[0][1]
    assert body["camera"]["id"] == cid and body["error_deg"] > 0.2
    assert body["check"]["pan_error_deg"] == pytest.approx(ERROR[0], abs=0.02)
    health = client.get(f"/api/v1/cameras/{cid}/health", headers=ADMIN).json()
    assert health["state"] == "red" and "drifted" in health["reasons"]
    assert health["fault_alarm_id"] is not None
    fault = client.get(f"/api/v1/alarms/{health['fault_alarm_id']}", headers=ADMIN).json()
    assert fault["track_path"]["coordinates"] == []
    fault = fault["alarm"]
    assert fault["kind"] == "camera_fault" and fault["track_id"] is None
    # positions of a drifted camera are less certain
    during = client.post(
        f"/api/v1/cameras/{cid}/locate",
        headers=ADMIN,
        json={"ptz": _ptz(), "points": [[640, 500]]},
    ).json()["results"][0]["uncertainty"]["semi_major_m"]
    assert during > before + 2.0  # the measured error joins the pointing sigma
    ph = client.get(f"/api/v1/cameras/{cid}/pose-health", headers=ADMIN).json()
    assert ph["drifted"] and len(ph["history"]) == 4
    assert ph["latest"]["pan_error_deg"] == pytest.approx(ERROR[0], abs=0.02)
    # accepting the correction: a new version; the positions are back within 2 m
    r = client.post(f"/api/v1/cameras/{cid}/pose-health/accept", headers=ADMIN, json={})
    assert r.status_code == 201, r.text
    new = r.json()
    assert new["method"] == "registration" and new["provenance"]["check_id"] == c["id"]
    assert max(_miss_m(client, cid, drawn)) < 2.0
    assert [e for e, _ in _messages(db_url, "camera.")][-1] == "camera.recovered"
    health = client.get(f"/api/v1/cameras/{cid}/health", headers=ADMIN).json()
    assert "drifted" not in health["reasons"]
    fault = client.get(f"/api/v1/alarms/{fault['id']}", headers=ADMIN).json()["alarm"]
    assert fault["ended_at"] is not None and fault["end_reason"] == "recovered"
    # nothing left to accept for the new version
    r = client.post(f"/api/v1/cameras/{cid}/pose-health/accept", headers=ADMIN, json={})
    assert r.status_code == 409, r.text


def _ptz() -> dict[str, float]:
    p = CAMERAS[0].presets[0]
    return {"pan": p.pan, "tilt": p.tilt, "zoom": p.zoom}


def test_fog_gives_no_estimate_and_no_drift(client: TestClient, world: World) -> None:
    admin = TestClient(client.app, headers=ADMIN)
    cid = ensure_site(admin, world).camera_ids[0]
    t = datetime.now(UTC) - timedelta(hours=1)
    ref, _, _ = _frames(world, (0.0, 0.0, 0.0))
    _post_frame(client, cid, ref, t)
    img = cv2.imdecode(np.frombuffer(_frames(world, ERROR)[0], np.uint8), cv2.IMREAD_COLOR)
    foggy = cv2.imencode(".jpg", faults.fog(img, 0.95))[1].tobytes()
    events = []
    for k in range(3):
        _post_frame(client, cid, foggy, t + timedelta(minutes=5 * (k + 1)))
        r = client.post(f"/api/v1/cameras/{cid}/pose-health/check", headers=ADMIN)
        assert r.status_code == 200, r.text
        c = r.json()["check"]
        events += r.json()["events"]
        assert not c["pose_ok"] and c["error_deg"] is None, c  # no estimate, never a wrong one
        assert c["verdict"] != "ok"
    assert "camera.drifted" not in events
    assert "camera.obscured" in events
    health = client.get(f"/api/v1/cameras/{cid}/health", headers=ADMIN).json()
    assert health["state"] == "red" and health["pose_error_deg"] is None


def test_a_fault_lasts_through_sweeps_and_obscured_is_told_during_a_drift(
    hooked: TestClient, db_url: str, world: World
) -> None:
    from app.services import alarm_rules

    client = hooked
    admin = TestClient(client.app, headers=ADMIN)
    cid = ensure_site(admin, world).camera_ids[0]
    t = datetime.now(UTC) - timedelta(hours=1)
    _post_frame(client, cid, _frames(world, (0.0, 0.0, 0.0))[0], t)
    drifted = _frames(world, ERROR)[0]
    events: list[str] = []
    for k in range(3):
        _post_frame(client, cid, drifted, t + timedelta(minutes=5 * (k + 1)))
        events += client.post(f"/api/v1/cameras/{cid}/pose-health/check", headers=ADMIN).json()[
            "events"
        ]
    assert events == ["camera.drifted"]
    fault = client.get(f"/api/v1/cameras/{cid}/health", headers=ADMIN).json()["fault_alarm_id"]
    # the episode sweep of detections leaves a camera fault alone
    factory = client.app.state.session_factory  # type: ignore[attr-defined]
    alarm_rules._SWEPT["at"] = 0.0
    with factory() as s:
        alarm_rules.end_stale(s, datetime.now(UTC) + timedelta(days=1), 300)
        s.commit()
    a = client.get(f"/api/v1/alarms/{fault}", headers=ADMIN).json()["alarm"]
    assert a["ended_at"] is None
    # fog while drifted: camera.obscured is still told, once; the fault stays one alarm
    img = cv2.imdecode(np.frombuffer(drifted, np.uint8), cv2.IMREAD_COLOR)
    foggy = cv2.imencode(".jpg", faults.fog(img, 0.95))[1].tobytes()
    events = []
    for k in range(3):
        _post_frame(client, cid, foggy, t + timedelta(minutes=20 + 5 * k))
        events += client.post(f"/api/v1/cameras/{cid}/pose-health/check", headers=ADMIN).json()[
            "events"
        ]
    assert events == ["camera.obscured"]
    faults_open = client.get(
        "/api/v1/alarms", headers=ADMIN, params={"kind": "camera_fault"}
    ).json()["items"]
    assert [x["id"] for x in faults_open] == [fault]
    assert [e for e, _ in _messages(db_url, "camera.")] == ["camera.drifted", "camera.obscured"]


def test_with_no_reference_view_the_skyline_measures_pan_and_tilt(
    client: TestClient, world: World
) -> None:
    """Tower B's first preset sees the sky: with its reference view deleted, a check of a
    frame rendered 0.3° right and 0.2° low matches the DEM skyline to the sky edge."""
    admin = TestClient(client.app, headers=ADMIN)
    cid = ensure_site(admin, world).camera_ids[1]
    spec = CAMERAS[1]
    p = spec.presets[0]
    v = view(world, spec, p, pose_error=(ERROR[0], ERROR[1], 0.0))
    jpeg = cv2.imencode(".jpg", background(world, v), [cv2.IMWRITE_JPEG_QUALITY, 85])[1]
    r = client.post(
        f"/api/v1/cameras/{cid}/frames",
        headers=ADMIN,
        data={
            "captured_at": datetime.now(UTC).isoformat(),
            "pan": p.pan,
            "tilt": p.tilt,
            "zoom": p.zoom,
        },
        files={"file": ("f.jpg", jpeg.tobytes(), "image/jpeg")},
    )
    assert r.status_code == 201, r.text
    for ref in client.get(f"/api/v1/cameras/{cid}/reference-views", headers=ADMIN).json():
        client.delete(f"/api/v1/cameras/{cid}/reference-views/{ref['id']}", headers=ADMIN)
    r = client.post(f"/api/v1/cameras/{cid}/pose-health/check", headers=ADMIN)
    assert r.status_code == 200, r.text
    c = r.json()["check"]
    assert c["pose_method"] == "skyline" and c["pose_ok"], c
    assert c["pan_error_deg"] == pytest.approx(ERROR[0], abs=0.05)
    assert c["tilt_error_deg"] == pytest.approx(ERROR[1], abs=0.02)
    assert c["roll_error_deg"] is None
