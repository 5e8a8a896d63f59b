"""Cross-camera fusion through the API: two cameras on the real Aletsch DEM see one machine
standing in a pit dug 20 m below the DEM's surface (the DEM is stale there)."""

from __future__ import annotations

import math
from datetime import timedelta
from typing import Any

from fastapi.testclient import TestClient
from pyproj import Geod

from tests.conftest import ADMIN
from tests.ingest_helpers import box, fast_alarms, t0
from tests.test_spatial_api import CAL, PTZ, _camera

TARGET = (8.0700, 46.4300)  # 384 m outside the licence square: cross_border
DUG_M = 20.0  # the machine stands this far below the DEM's surface
GEOD = Geod(ellps="WGS84")


def _project(client: TestClient, cid: int, ptz: dict[str, float], pt: list[float]) -> Any:
    """One point's projection answer."""
    r = client.post(
        f"/api/v1/cameras/{cid}/project", headers=ADMIN, json={"ptz": ptz, "points": [pt]}
    )
    assert r.status_code == 200, r.text
    return r.json()["results"][0]


def _second_camera(client: TestClient, dem_id: int, mine_id: int) -> tuple[int, dict[str, float]]:
    """A camera north-west of the target, aimed at it."""
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={
            "name": "North ridge",
            "latitude": 46.4440,
            "longitude": 8.0560,
            "mast_height_m": 60,
            "image_width": 1920,
            "image_height": 1080,
            "dem_id": dem_id,
            "mine_ids": [mine_id],
        },
    )
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    assert (
        client.post(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN, json=CAL).status_code
        == 201
    )
    az, _, _ = GEOD.inv(8.0560, 46.4440, *TARGET)
    ptz = {"pan": az % 360, "tilt": -5.0, "zoom": 2.0}
    for _ in range(3):  # centre the target vertically
        q = _project(client, cid, ptz, list(TARGET))
        ptz["tilt"] -= math.degrees(math.atan((q["v"] - 539.5) / 3600.0))
    return cid, ptz


def _post(
    client: TestClient, cid: int, ptz: dict[str, float], px: tuple[float, float], tid: str, t: Any
) -> Any:
    """One excavator detection; its answer."""
    body = {
        "camera_id": cid,
        "captured_at": t.isoformat(),
        "ptz": ptz,
        "objects": [{"class": "excavator", "bbox": box(px), "track_id": tid}],
    }
    r = client.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]


def _metres(lat: float, lon: float, truth: tuple[float, float]) -> float:
    """Geodesic distance to the target."""
    return GEOD.inv(lon, lat, *truth)[2]


def test_two_cameras_fuse_one_machine_into_one_alarm(client: TestClient) -> None:
    a = _camera(client)
    cam_a = client.get(f"/api/v1/cameras/{a}", headers=ADMIN).json()
    mine_id = cam_a["mine_ids"][0]
    assert (
        client.post(f"/api/v1/cameras/{a}/calibrations", headers=ADMIN, json=CAL).status_code == 201
    )
    fast_alarms(client, mine_id)
    b, ptz_b = _second_camera(client, cam_a["dem_id"], mine_id)
    ground = _project(client, a, PTZ, list(TARGET))["height_m"]  # the DEM's surface there
    truth = [*TARGET, ground - DUG_M]
    pa, pb = _project(client, a, PTZ, truth), _project(client, b, ptz_b, truth)
    assert pa["in_frame"] and pb["in_frame"], (pa, pb)
    t = t0()
    da = _post(client, a, PTZ, (pa["u"], pa["v"]), "a-1", t)
    # alone, camera A's ray stops on the stale surface, tens of metres short of the machine
    assert da["position_source"] == "single"
    single_err = _metres(da["latitude"], da["longitude"], TARGET)
    assert single_err > 20, single_err
    assert da["relation"] == "cross_border" and da["alarm_id"] is not None
    db = _post(client, b, ptz_b, (pb["u"], pb["v"]), "b-1", t + timedelta(seconds=0.5))
    assert db["position_source"] == "fused", db
    assert db["site_track_id"] == da["site_track_id"] is not None
    fused_err = _metres(db["latitude"], db["longitude"], TARGET)
    assert fused_err < 2.0, (fused_err, single_err)
    assert abs(db["height_m"] - truth[2]) < 2.0, (db["height_m"], truth[2])
    assert (
        db["fusion"]["camera_ids"] == sorted([a, b]) and db["fusion"]["intersection_angle_deg"] > 30
    )
    own = db["single_position"]  # camera B's own terrain hit is kept, and is off too
    assert _metres(own["latitude"], own["longitude"], TARGET) > 10
    # one alarm for the machine, fed by both cameras
    assert db["alarm_id"] == da["alarm_id"]
    alarms = client.get("/api/v1/alarms", headers=ADMIN).json()["items"]
    mine = [x for x in alarms if x["kind"] == "cross_border"]
    assert len(mine) == 1, mine
    detail = client.get(f"/api/v1/alarms/{da['alarm_id']}", headers=ADMIN).json()
    assert detail["alarm"]["camera_ids"] == sorted([a, b]), detail["alarm"]
    # camera A's next detection fuses with B's, so both cameras now place it right
    da2 = _post(client, a, PTZ, (pa["u"], pa["v"]), "a-1", t + timedelta(seconds=1))
    assert da2["position_source"] == "fused" and da2["alarm_id"] == da["alarm_id"]
    assert _metres(da2["latitude"], da2["longitude"], TARGET) < 2.0


def test_no_fusion_across_classes_or_time(client: TestClient) -> None:
    a = _camera(client)
    cam_a = client.get(f"/api/v1/cameras/{a}", headers=ADMIN).json()
    assert (
        client.post(f"/api/v1/cameras/{a}/calibrations", headers=ADMIN, json=CAL).status_code == 201
    )
    b, ptz_b = _second_camera(client, cam_a["dem_id"], cam_a["mine_ids"][0])
    pa = _project(client, a, PTZ, list(TARGET))
    pb = _project(client, b, ptz_b, list(TARGET))
    t = t0()
    da = _post(client, a, PTZ, (pa["u"], pa["v"]), "a-1", t)
    # ten seconds later is not the same moment
    db = _post(client, b, ptz_b, (pb["u"], pb["v"]), "b-1", t + timedelta(seconds=10))
    assert db["position_source"] == "single" and db["site_track_id"] != da["site_track_id"]
    # another class at the same moment is another machine
    body = {
        "camera_id": b,
        "captured_at": (t + timedelta(seconds=0.2)).isoformat(),
        "ptz": ptz_b,
        "objects": [{"class": "truck", "bbox": box((pb["u"], pb["v"])), "track_id": "b-2"}],
    }
    r = client.post("/api/v1/detections", headers=ADMIN, json=body)
    d = r.json()["detections"][0]
    assert d["position_source"] == "single" and d["site_track_id"] not in (
        da["site_track_id"],
        None,
    )

    # once both see it at one moment, the two site tracks become one (the older survives)
    da2 = _post(client, a, PTZ, (pa["u"], pa["v"]), "a-1", t + timedelta(seconds=10.4))
    assert da2["position_source"] == "fused" and da2["site_track_id"] == da["site_track_id"]
    db2 = _post(client, b, ptz_b, (pb["u"], pb["v"]), "b-1", t + timedelta(seconds=10.8))
    assert db2["position_source"] == "fused" and db2["site_track_id"] == da["site_track_id"]


def _at(dx: float, dy: float) -> tuple[float, float]:
    """The target moved dx metres east and dy north."""
    lon, lat = TARGET
    return lon + dx / (111_320 * math.cos(math.radians(lat))), lat + dy / 110_540


def _post_many(
    client: TestClient, cid: int, ptz: dict[str, float], objs: list[tuple], t: Any
) -> list:
    """Several excavators in one batch; their answers."""
    body = {
        "camera_id": cid,
        "captured_at": t.isoformat(),
        "ptz": ptz,
        "objects": [{"class": "excavator", "bbox": box(px), "track_id": tid} for px, tid in objs],
    }
    r = client.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"]


def test_two_machines_passing_each_other_keep_their_site_tracks(client: TestClient) -> None:
    a = _camera(client)
    cam_a = client.get(f"/api/v1/cameras/{a}", headers=ADMIN).json()
    assert (
        client.post(f"/api/v1/cameras/{a}/calibrations", headers=ADMIN, json=CAL).status_code == 201
    )
    b, ptz_b = _second_camera(client, cam_a["dem_id"], cam_a["mine_ids"][0])
    t = t0()
    site_of: dict[str, set[int]] = {"1": set(), "2": set()}
    errors = []
    for k in range(13):  # 3 m/s towards each other, passing at k = 6
        x = -18.0 + 3.0 * k
        spots = {"1": _at(x, 1.0), "2": _at(-x, -1.0)}
        truth = {}
        for m, (lon, lat) in spots.items():
            h = _project(client, a, PTZ, [lon, lat])["height_m"]
            truth[m] = [lon, lat, h]
        for cam, ptz, dt, tag in ((a, PTZ, 0.0, "a"), (b, ptz_b, 0.4, "b")):
            objs = []
            for m in ("1", "2"):
                q = _project(client, cam, ptz, truth[m])
                objs.append(((q["u"], q["v"]), f"{tag}-{m}"))
            out = _post_many(client, cam, ptz, objs, t + timedelta(seconds=k + dt))
            for m, d in zip(("1", "2"), out, strict=True):
                site_of[m].add(d["site_track_id"])
                if d["position_source"] == "fused":
                    errors.append(_metres(d["latitude"], d["longitude"], tuple(truth[m][:2])))
    # each machine is one site track from start to end, and the two are never swapped
    assert len(site_of["1"]) == 1 and len(site_of["2"]) == 1, site_of
    assert site_of["1"] != site_of["2"]
    # a partner's ray is 0.4 s older: the machine drove 1.2 m meanwhile, hence metres, not cm
    assert len(errors) >= 20 and max(errors) < 3.5, errors
    assert sorted(errors)[len(errors) // 2] < 2.0, errors


def test_a_camera_that_picks_the_machine_up_again_joins_its_site_track(client: TestClient) -> None:
    """Camera A loses the machine while B keeps it: A's new track joins the machine's site
    track (B's sightings do not keep A's old track "on screen"), one alarm throughout."""
    a = _camera(client)
    cam_a = client.get(f"/api/v1/cameras/{a}", headers=ADMIN).json()
    assert (
        client.post(f"/api/v1/cameras/{a}/calibrations", headers=ADMIN, json=CAL).status_code == 201
    )
    fast_alarms(client, cam_a["mine_ids"][0])
    b, ptz_b = _second_camera(client, cam_a["dem_id"], cam_a["mine_ids"][0])
    pa = _project(client, a, PTZ, list(TARGET))
    pb = _project(client, b, ptz_b, list(TARGET))
    t = t0()
    da = _post(client, a, PTZ, (pa["u"], pa["v"]), "a-1", t)
    for k in range(20):
        db = _post(client, b, ptz_b, (pb["u"], pb["v"]), "b-1", t + timedelta(seconds=0.5 + k))
    assert db["site_track_id"] == da["site_track_id"]
    da2 = _post(client, a, PTZ, (pa["u"], pa["v"]), "a-2", t + timedelta(seconds=20))
    assert da2["position_source"] == "fused" and da2["site_track_id"] == da["site_track_id"]
    assert da2["alarm_id"] == da["alarm_id"]
    alarms = [x for x in client.get("/api/v1/alarms", headers=ADMIN).json()["items"]]
    assert len(alarms) == 1, alarms


def test_two_machines_on_one_line_of_sight_are_not_paired(client: TestClient) -> None:
    """Machine 2 stands 150 m in front of machine 1 on camera A's line of sight: the ground
    ellipses (widened along the rays for terrain change) overlap, but the rays of A to 1
    and of B to 2 pass 20 m apart: two machines, two site tracks, nothing fused."""
    a = _camera(client)
    cam_a = client.get(f"/api/v1/cameras/{a}", headers=ADMIN).json()
    assert (
        client.post(f"/api/v1/cameras/{a}/calibrations", headers=ADMIN, json=CAL).status_code == 201
    )
    b, ptz_b = _second_camera(client, cam_a["dem_id"], cam_a["mine_ids"][0])
    one = [*TARGET, _project(client, a, PTZ, list(TARGET))["height_m"]]
    lon2, lat2 = _at(150.0, 0.0)  # towards camera A, east of the target
    two = [lon2, lat2, _project(client, a, PTZ, [lon2, lat2])["height_m"]]
    pa, pb = _project(client, a, PTZ, one), _project(client, b, ptz_b, two)
    t = t0()
    da = _post(client, a, PTZ, (pa["u"], pa["v"]), "a-1", t)
    db = _post(client, b, ptz_b, (pb["u"], pb["v"]), "b-1", t + timedelta(seconds=0.5))
    assert db["position_source"] == "single", db
    assert db["site_track_id"] != da["site_track_id"]
    assert _metres(db["latitude"], db["longitude"], (lon2, lat2)) < 30
