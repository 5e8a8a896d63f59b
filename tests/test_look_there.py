""" "Look there": the PTZ that centres a ground point, checked against a geodesic computation
that shares no code with the camera model; who can see a point; the command queue a
detector long-polls (queued → sent → done, superseded, rate-limited, audited); patrols."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pyproj import Geod

from tests.conftest import ADMIN
from tests.ingest_helpers import SPOTS, make_site
from tests.test_spatial_api import CAL, PTZ

CAM = (8.0937, 46.4285)  # the Eggishorn camera of tests/test_spatial_api.py (30 m mast)
K = 0.13  # the refraction coefficient of the test calibration


def _key(client: TestClient, scopes: list[str]) -> dict[str, str]:
    """Headers of a new API key."""
    r = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "k", "scopes": scopes})
    assert r.status_code == 201, r.text
    return {"Authorization": f"Bearer {r.json()['key']}"}


def _heights(client: TestClient, cid: int, lon: float, lat: float) -> tuple[float, float]:
    """(camera height, ground height at the point) as the server stores them."""
    cam = client.get(f"/api/v1/cameras/{cid}", headers=ADMIN).json()
    r = client.post(
        f"/api/v1/cameras/{cid}/project", headers=ADMIN, json={"ptz": PTZ, "points": [[lon, lat]]}
    )
    return cam["effective_height_m"], r.json()["results"][0]["height_m"]


def test_aim_matches_a_geodesic_pointing(client: TestClient) -> None:
    """With a plain mount (pan = azimuth, tilt = elevation, linear zoom), the reading that
    centres a point is its geodesic azimuth, its elevation with curvature and refraction, and
    zoom = range · width_px / (fx1 · field width)."""
    site = make_site(client)
    assert CAL["mount"]["azimuth_offset_deg"] == 0 and CAL["mount"]["tilt_offset_deg"] == 0
    geod = Geod(ellps="WGS84")
    for name in ("inside", "far", "zone"):
        lon, lat = SPOTS[name]
        r = client.get(
            "/api/v1/cameras/look",
            headers=ADMIN,
            params={"longitude": lon, "latitude": lat, "field_width_m": 150},
        )
        assert r.status_code == 200, r.text
        opt = r.json()["options"][0]
        assert opt["camera_id"] == site.camera_id and opt["can_see"], opt
        az, _, dist = geod.inv(*CAM, lon, lat)
        hc, hg = _heights(client, site.camera_id, lon, lat)
        drop = hg - hc - dist**2 * (1 - K) / (2 * 6371008.8)
        el = math.degrees(math.atan2(drop, dist))
        assert abs(((opt["ptz"]["pan"] - az) + 180) % 360 - 180) < 0.02, (name, opt, az)
        assert abs(opt["ptz"]["tilt"] - el) < 0.02, (name, opt, el)
        slant = math.hypot(dist, drop)
        assert opt["range_m"] == pytest.approx(slant, rel=2e-3)
        zoom = slant * 1920 / (CAL["intrinsics"]["fx1"] * 150)
        # no mapping stored: the ONVIF default, whose zoom stops at 30x
        assert opt["zoom_clamped"] == (zoom > 30), (name, opt)
        assert opt["ptz"]["zoom"] == pytest.approx(min(zoom, 30.0), rel=3e-3), (name, opt)
        width = 150 * zoom / min(zoom, 30.0)
        assert opt["field_width_m"] == pytest.approx(width, rel=3e-3)
        # and the server's own projection puts the point in the middle of the picture
        ptz = opt["ptz"]
        q = client.post(
            f"/api/v1/cameras/{site.camera_id}/project",
            headers=ADMIN,
            json={"ptz": ptz, "points": [[lon, lat]]},
        ).json()["results"][0]
        assert math.hypot(q["u"] - 959.5, q["v"] - 539.5) < 1.0, q


def test_who_can_see_a_point(client: TestClient) -> None:
    """A point terrain hides, one beyond the range, one outside the DEM: each said so, with
    the code; the best camera of a point nobody sees is none (409 on a move)."""
    site = make_site(client)
    base = f"/api/v1/cameras/{site.camera_id}"
    # a hidden point: walk west from the camera until the terrain hides the ground
    line = [[CAM[0] - 0.002 * i, CAM[1] + 0.0005 * i] for i in range(1, 60)]
    res = client.post(f"{base}/project", headers=ADMIN, json={"ptz": PTZ, "points": line})
    hidden = next(p for p, q in zip(line, res.json()["results"], strict=True) if not q["visible"])
    r = client.get(
        "/api/v1/cameras/look",
        headers=ADMIN,
        params={"longitude": hidden[0], "latitude": hidden[1]},
    ).json()
    assert r["best_camera_id"] is None
    assert r["options"][0]["code"] == "hidden" and "terrain hides" in r["options"][0]["reason"]
    r = client.post(
        "/api/v1/cameras/look",
        headers=ADMIN,
        json={"longitude": hidden[0], "latitude": hidden[1]},
    )
    assert r.status_code == 409 and "no camera can see" in r.json()["detail"], r.text
    r = client.post(
        "/api/v1/cameras/look",
        headers=ADMIN,
        json={"camera_id": site.camera_id, "longitude": hidden[0], "latitude": hidden[1]},
    )
    assert r.status_code == 409 and "(no camera can)" in r.json()["detail"], r.text
    # out of range: a 1 km range, a point 2.6 km away
    assert client.put(base, headers=ADMIN, json={"max_range_m": 1000}).status_code == 200
    lon, lat = SPOTS["inside"]
    opt = client.get(
        "/api/v1/cameras/look", headers=ADMIN, params={"longitude": lon, "latitude": lat}
    ).json()["options"][0]
    assert opt["code"] == "out_of_range" and "beyond its range of 1.0 km" in opt["reason"], opt
    # outside the DEM
    opt = client.get(
        "/api/v1/cameras/look", headers=ADMIN, params={"longitude": 9.5, "latitude": 46.0}
    ).json()["options"][0]
    assert opt["code"] == "outside_dem", opt
    # bad input names the field
    r = client.get("/api/v1/cameras/look", headers=ADMIN, params={"longitude": 200, "latitude": 1})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "longitude"


def test_command_queue_from_click_to_result(client: TestClient) -> None:
    """A move is queued (202, audited), rate-limited per camera (429 with Retry-After), taken
    once by a detector's long-poll (two pollers at once: one gets it), reported done; a
    newer move supersedes a queued one; operate scope to move, ingest scope to poll."""
    site = make_site(client)
    cid = site.camera_id
    ingest, reader = _key(client, ["ingest"]), _key(client, ["read"])
    lon, lat = SPOTS["inside"]
    body = {"camera_id": cid, "longitude": lon, "latitude": lat, "field_width_m": 80}
    assert client.post("/api/v1/cameras/look", headers=reader, json=body).status_code == 403
    # the same move twice at once: one is queued, the other told to wait
    codes: list[int] = []

    def move() -> None:
        codes.append(client.post("/api/v1/cameras/look", headers=ADMIN, json=body).status_code)

    pair = [threading.Thread(target=move) for _ in range(2)]
    for t in pair:
        t.start()
    for t in pair:
        t.join()
    assert sorted(codes) == [202, 429], codes
    first = client.get(f"/api/v1/cameras/{cid}/commands", headers=ADMIN).json()["items"][0]
    assert first["status"] == "queued" and first["kind"] == "goto"
    assert first["raw"] is not None and -1 <= first["raw"]["pan"] <= 1  # ONVIF default mapping
    r = client.post("/api/v1/cameras/look", headers=ADMIN, json=body)
    assert r.status_code == 429 and int(r.headers["Retry-After"]) >= 1, r.text
    # nothing for a reader; the detector takes it; two pollers at once get it once
    nxt = f"/api/v1/cameras/{cid}/commands/next"
    assert client.get(nxt, headers=reader).status_code == 403
    got: list[int] = []

    def poll() -> None:
        got.append(client.get(nxt, headers=ingest, params={"wait_s": 1}).status_code)

    threads = [threading.Thread(target=poll) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(got) == [200, 204], got
    res = f"/api/v1/cameras/{cid}/commands/{first['id']}/result"
    done = {"ok": True, "ptz": {"pan": 0.1, "tilt": -0.2, "zoom": 0.3}}
    r = client.post(res, headers=ingest, json=done)
    assert r.status_code == 200 and r.json()["status"] == "done", r.text
    assert client.post(res, headers=ingest, json=done).status_code == 200  # a retried report
    assert client.post(res, headers=ingest, json={"ok": False}).status_code == 409
    items = client.get(f"/api/v1/cameras/{cid}/commands", headers=reader).json()["items"]
    assert [c["status"] for c in items] == ["done"]
    audit = client.get("/api/v1/audit", headers=ADMIN, params={"limit": 20}).json()["items"]
    assert any(a["action"] == "camera.goto" for a in audit)


def test_supersede_expire_and_lose(client: TestClient, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """With no rate limit, a second move supersedes the first before a detector takes it;
    the detector gets only the newest. A move nobody takes expires (said so when the list is
    read, with no detector polling); one taken and never reported is lost, and a late
    report of it is still taken."""
    app = client.app
    quick = {"command_min_interval_s": 0, "command_ttl_s": 0.5, "command_lease_s": 0.5}
    app.state.settings = app.state.settings.model_copy(update=quick)  # type: ignore[attr-defined]
    site = make_site(client)
    cid = site.camera_id
    ingest = _key(client, ["ingest"])
    ids = []
    for spot in ("inside", "far"):
        lon, lat = SPOTS[spot]
        r = client.post(
            "/api/v1/cameras/look",
            headers=ADMIN,
            json={"camera_id": cid, "longitude": lon, "latitude": lat},
        )
        assert r.status_code == 202, r.text
        ids.append(r.json()["command"]["id"])
    r = client.get(f"/api/v1/cameras/{cid}/commands/next", headers=ingest)
    assert r.status_code == 200 and r.json()["id"] == ids[1]
    items = client.get(f"/api/v1/cameras/{cid}/commands", headers=ADMIN).json()["items"]
    assert {c["id"]: c["status"] for c in items} == {ids[0]: "superseded", ids[1]: "sent"}
    lon, lat = SPOTS["zone"]
    body = {"camera_id": cid, "longitude": lon, "latitude": lat}
    late = client.post("/api/v1/cameras/look", headers=ADMIN, json=body).json()["command"]["id"]
    time.sleep(0.8)
    items = client.get(f"/api/v1/cameras/{cid}/commands", headers=ADMIN).json()["items"]
    got = {c["id"]: c["status"] for c in items}
    assert got[late] == "expired" and got[ids[1]] == "lost", got
    assert client.get(f"/api/v1/cameras/{cid}/commands/next", headers=ingest).status_code == 204
    r = client.post(
        f"/api/v1/cameras/{cid}/commands/{ids[1]}/result", headers=ingest, json={"ok": True}
    )
    assert r.status_code == 200 and r.json()["status"] == "done", r.text
    r = client.post(
        f"/api/v1/cameras/{cid}/commands/{late}/result", headers=ingest, json={"ok": True}
    )
    assert r.status_code == 409  # never taken


def test_aim_through_a_turned_reversed_mount_and_a_part_turn_head(client: TestClient) -> None:
    """A mount whose pan runs the other way from an offset (θ = −190° − pan) and whose tilt
    is reversed (φ = −tilt): the aimed reading is that formula applied to the geodesic
    azimuth and elevation. The point is west (θ ≈ 270°), so the native pan is about −100°,
    which a head turning only 0..350° (raw 0..1) reaches as 260°; a stop past 350° is a
    422 naming its pan."""
    site = make_site(client)
    cid = site.camera_id
    cal = {
        **CAL,
        "mount": {**CAL["mount"], "azimuth_offset_deg": -190.0, "pan_sign": -1, "tilt_sign": -1},
        "ptz_mapping": {
            "space": "onvif",
            "pan": {"raw_min": 0, "raw_max": 1, "min": 0, "max": 350},
            "tilt": {"raw_min": -1, "raw_max": 1, "min": -90, "max": 90},
            "zoom": {"raw_min": 0, "raw_max": 1, "min": 1, "max": 30},
        },
    }
    r = client.post(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN, json=cal)
    assert r.status_code == 201, r.text
    geod = Geod(ellps="WGS84")
    lon, lat = SPOTS["inside"]
    opt = client.get(
        "/api/v1/cameras/look", headers=ADMIN, params={"longitude": lon, "latitude": lat}
    ).json()["options"][0]
    assert opt["can_see"], opt
    az, _, dist = geod.inv(*CAM, lon, lat)
    hc, hg = _heights(client, cid, lon, lat)
    el = math.degrees(math.atan2(hg - hc - dist**2 * (1 - K) / (2 * 6371008.8), dist))
    want_pan = (-190.0 - az + 180) % 360 - 180
    assert -150 < want_pan < -50  # the wrap is exercised
    assert abs(((opt["ptz"]["pan"] - want_pan) + 180) % 360 - 180) < 0.02, (opt, want_pan)
    assert abs(opt["ptz"]["tilt"] + el) < 0.02, (opt, el)
    # native pan ≈ -100° is 260° on a 0..350° head: reached, raw = (pan mod 360) / 350
    assert opt["raw"]["pan"] == pytest.approx(((opt["ptz"]["pan"]) % 360) / 350, abs=1e-9)
    r = client.put(
        f"/api/v1/cameras/{cid}/patrol",
        headers=ADMIN,
        json={"presets": [{"name": "x", "pan": 355.0, "tilt": 0, "zoom": 1, "dwell_s": 10}]},
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-2:] == [0, "pan"], r.text


def test_patrol_round_trip(client: TestClient) -> None:
    """A patrol is stored with each preset's ONVIF values and queued for the detector;
    bad presets are 422s naming the field."""
    site = make_site(client)
    base = f"/api/v1/cameras/{site.camera_id}"
    ingest = _key(client, ["ingest"])
    empty = client.get(f"{base}/patrol", headers=ADMIN).json()
    assert empty["presets"] == [] and empty["enabled"] is False
    patrol = {
        "presets": [
            {"name": "pit", "pan": 270.0, "tilt": -8.0, "zoom": 1.0, "dwell_s": 60},
            {"name": "road", "pan": 250.0, "tilt": -6.0, "zoom": 3.0, "dwell_s": 30},
        ],
        "resume_after_s": 120,
    }
    r = client.put(f"{base}/patrol", headers=ADMIN, json=patrol)
    assert r.status_code == 200, r.text
    raw = r.json()["presets"][0]["raw"]
    # the ONVIF generic default: pan -180..180° on -1..1, so 270° is -90° is -0.5
    assert raw["pan"] == pytest.approx(-0.5) and raw["zoom"] == pytest.approx(0.0)
    cmd = client.get(f"{base}/commands/next", headers=ingest).json()
    assert cmd["kind"] == "patrol" and len(cmd["target"]["presets"]) == 2
    bad = {**patrol, "presets": [{**patrol["presets"][0], "dwell_s": 1}]}
    r = client.put(f"{base}/patrol", headers=ADMIN, json=bad)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "dwell_s"
    assert client.get(f"{base}/patrol", headers=ADMIN).json()["presets"][1]["name"] == "road"
    assert np.isfinite(raw["tilt"])


def test_long_poll_input(client: TestClient) -> None:
    """The long-poll (left out of the fuzzer: it may hold 30 s): bad waits are 422s naming
    wait_s, an unknown camera is a 404, a camera with nothing queued answers 204."""
    site = make_site(client)
    ingest = _key(client, ["ingest"])
    base = f"/api/v1/cameras/{site.camera_id}/commands/next"
    for bad in ("-1", "31", "nan", "x"):
        r = client.get(base, headers=ingest, params={"wait_s": bad})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "wait_s", (bad, r.text)
    assert client.get("/api/v1/cameras/987654/commands/next", headers=ingest).status_code == 404
    assert client.get(base, headers=ingest, params={"wait_s": 0.2}).status_code == 204
