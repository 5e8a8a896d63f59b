"""A calibrated camera over the real Aletsch DEM with mines and a zone, for ingest tests."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

import cv2
import numpy as np
from fastapi.testclient import TestClient

from tests.conftest import ADMIN
from tests.test_spatial_api import CAL, PTZ, _camera

# ground points in front of the camera (pan 270, tilt -8): lon, lat
SPOTS = {
    "inside": (8.060, 46.430),  # 384 m inside the licence square
    "edge": (8.0652, 46.430),  # 15 m outside: within its uncertainty
    "cross": (8.070, 46.430),  # 384 m outside, within the 500 m radius
    "far": (8.035, 46.442),  # about 1 km from any licence
    "expired": (8.045, 46.430),  # inside the expired licence
    "zone": (8.062, 46.4365),  # inside the restricted zone
}


@dataclass
class Site:
    """Ids and pixels of the scene."""

    camera_id: int
    mine_id: int
    expired_id: int
    zone_id: int
    px: dict[str, tuple[float, float]]


def make_site(client: TestClient) -> Site:
    """Camera, calibration, a valid and an expired licence, a restricted zone."""
    cid = _camera(client)
    mine_id = client.get("/api/v1/mines", headers=ADMIN).json()["items"][0]["id"]
    sq = [[8.040, 46.426], [8.048, 46.426], [8.048, 46.434], [8.040, 46.434], [8.040, 46.426]]
    r = client.post(
        "/api/v1/mines",
        headers=ADMIN,
        json={
            "name": "Old pit",
            "licence_no": "AL-OLD",
            "valid_from": "2010-01-01",
            "valid_to": "2020-12-31",
            "licensed_area": {"type": "Polygon", "coordinates": [sq]},
        },
    )
    assert r.status_code == 201, r.text
    expired = r.json()["id"]
    z = [[8.060, 46.4355], [8.064, 46.4355], [8.064, 46.4375], [8.060, 46.4375], [8.060, 46.4355]]
    r = client.post(
        "/api/v1/restricted-zones",
        headers=ADMIN,
        json={"name": "Reservoir", "area": {"type": "Polygon", "coordinates": [z]}},
    )
    assert r.status_code == 201, r.text
    zone = r.json()["id"]
    r = client.post(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN, json=CAL)
    assert r.status_code == 201
    res = client.post(
        f"/api/v1/cameras/{cid}/project",
        headers=ADMIN,
        json={"ptz": PTZ, "points": [list(p) for p in SPOTS.values()]},
    ).json()["results"]
    assert all(q["in_frame"] and q["visible"] for q in res), res
    px = {k: (q["u"], q["v"]) for k, q in zip(SPOTS, res, strict=True)}
    return Site(cid, mine_id, expired, zone, px)


def box(px: tuple[float, float], w: float = 4, h: float = 3) -> list[float]:
    """A box whose bottom centre is the pixel; by default the size of a 4-9 m machine at
    the 2-5 km of SPOTS through the test camera (fx 1800 px at zoom 1): the server judges
    a box's metric size (app/rules/physics.py), and 24 px there would be 30-60 m."""
    return [px[0] - w / 2, px[1] - h, px[0] + w / 2, px[1]]


def batch(site: Site, objects: list[dict[str, Any]], t: datetime, **kw: Any) -> dict[str, Any]:
    """A detection batch body."""
    return {
        "camera_id": site.camera_id,
        "captured_at": t.isoformat(),
        "ptz": PTZ,
        "objects": objects,
        **kw,
    }


def t0() -> datetime:
    """A recent capture time."""
    return datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=30)


def jpeg(width: int = 1920, height: int = 1080, seed: int = 0) -> bytes:
    """A textured JPEG of the camera's size."""
    rng = np.random.default_rng(seed)
    img = cv2.resize(
        rng.integers(60, 120, (height // 8, width // 8, 3), dtype=np.uint8), (width, height)
    )
    return cv2.imencode(".jpg", img)[1].tobytes()


def post_frame(client: TestClient, site: Site, t: datetime) -> str:
    """Upload a frame at PTZ; its id."""
    r = client.post(
        f"/api/v1/cameras/{site.camera_id}/frames",
        headers=ADMIN,
        data={"captured_at": t.isoformat(), **{k: str(v) for k, v in PTZ.items()}},
        files={"file": ("f.jpg", jpeg(), "image/jpeg")},
    )
    assert r.status_code == 201, r.text
    return r.json()["frame_id"]


def fast_alarms(client: Any, mine_id: int) -> None:
    """Inertia 1 and no dwell for this mine: one detection opens an alarm."""
    r = client.put(
        f"/api/v1/mines/{mine_id}", headers=ADMIN, json={"alarm_inertia": 1, "alarm_min_dwell_s": 0}
    )
    assert r.status_code == 200 and r.json()["alarm_inertia"] == 1, r.text


def raise_alarm(
    client: Any, site: Site, track_id: str, spot: str = "cross", at: datetime | None = None
) -> dict[str, Any]:
    """Post one excavator at a spot now-ish (or `at`, e.g. a frame's time); its detection
    (with alarm_id once alarming)."""
    body = batch(
        site,
        [{"class": "excavator", "bbox": box(site.px[spot]), "track_id": track_id}],
        at or t0(),
    )
    r = client.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]
