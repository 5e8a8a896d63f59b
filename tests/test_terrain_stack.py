"""Survey patches through the API on the real Aletsch DEM: upload rules, the layers a
detection captured at t is located on, the terrain endpoint, deletion (issue 19)."""

from __future__ import annotations

from dataclasses import replace
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from affine import Affine
from fastapi.testclient import TestClient
from pyproj import Transformer

from app.db.models import Camera, Dem
from app.geo.georef import locate
from app.services.calibrations import active_calibration
from app.services.views import overlay_items, view_of
from tests import test_floor_alarms as floor
from tests.conftest import ADMIN, upload_dem
from tests.geotiff import float_tif
from tests.ingest_helpers import SPOTS, Site, batch, box, make_site, t0
from tests.test_spatial_api import PTZ

DROP_M = 30.0  # the bench is dug 30 m under the old surface at the spot


def _bench(lon: float, lat: float, height: float, half: float = 800.0) -> bytes:
    """A flat drone survey at `height` around a point, in CH1903+ / LV95 (10 m cells)."""
    x, y = Transformer.from_crs("EPSG:4326", "EPSG:2056", always_xy=True).transform(lon, lat)
    n = int(2 * half / 10.0)
    return float_tif(
        np.full((n, n), height), Affine(10.0, 0, x - half, 0, -10.0, y + half), "EPSG:2056"
    )


def _post_survey(
    client: TestClient, base_id: int, data: bytes, surveyed_at: str, name: str = "drone"
) -> object:
    """POST a survey patch."""
    return client.post(
        f"/api/v1/dems/{base_id}/surveys",
        headers=ADMIN,
        data={"name": name, "surveyed_at": surveyed_at},
        files={"file": ("survey.tif", data, "image/tiff")},
    )


def _detect(client: TestClient, s: Site, t: datetime) -> dict:
    """One excavator at the `inside` spot captured at t; its detection."""
    body = batch(s, [{"class": "excavator", "bbox": box(s.px["inside"])}], t)
    r = client.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]


def _dem_id(client: TestClient, s: Site) -> int:
    """The camera's DEM."""
    return client.get(f"/api/v1/cameras/{s.camera_id}", headers=ADMIN).json()["dem_id"]


def test_detection_before_the_survey_hits_the_old_surface_after_it_the_new(
    client: TestClient,
) -> None:
    s = make_site(client)
    base = _dem_id(client, s)
    surveyed = t0() - timedelta(days=1)
    old = _detect(client, s, surveyed - timedelta(hours=2))
    assert old["status"] == "located"
    bench = old["height_m"] - DROP_M
    r = _post_survey(client, base, _bench(*SPOTS["inside"], bench), surveyed.isoformat())
    assert r.status_code == 201, r.text
    patch = r.json()
    assert patch["base_dem_id"] == base and patch["epsg"] == 2056
    assert datetime.fromisoformat(patch["surveyed_at"]) == surveyed
    before = _detect(client, s, surveyed - timedelta(hours=1))
    after = _detect(client, s, surveyed + timedelta(hours=1))
    # before the survey: the old surface, exactly as without the patch
    assert before["height_m"] == old["height_m"]
    assert before["latitude"] == old["latitude"] and before["longitude"] == old["longitude"]
    # after it: on the dug bench, further down the ray (the ground fell away under it)
    assert abs(after["height_m"] - bench) < 0.01, (after["height_m"], bench)
    assert after["range_m"] > before["range_m"] + 50
    # locate has no time: the newest layers
    r = client.post(
        f"/api/v1/cameras/{s.camera_id}/locate",
        headers=ADMIN,
        json={"ptz": PTZ, "points": [list(s.px["inside"])]},
    )
    assert r.status_code == 200, r.text
    assert abs(r.json()["results"][0]["height_m"] - bench) < 0.01

    # the terrain endpoint: the base and the patch in force now, none before the survey
    r = client.get(f"/api/v1/cameras/{s.camera_id}/terrain", headers=ADMIN)
    assert r.status_code == 200, r.text
    t = r.json()
    assert t["base"]["dem_id"] == base and 24.9 < t["base"]["resolution_m"][0] < 25.1
    assert [p["dem_id"] for p in t["patches"]] == [patch["id"]]
    assert t["patches"][0]["in_window"] is True
    assert t["composite"]["composed"] is True and t["composite"]["resampled"] is True
    assert 9.9 < t["composite"]["resolution_m"][0] < 10.1
    c = t["composite"]
    assert c["cells"] == c["width"] * c["height"]
    w, so, e, n = t["window"]["bounds_wgs84"]
    lon, lat = SPOTS["inside"]
    assert w < lon < e and so < lat < n
    at = (surveyed - timedelta(minutes=1)).isoformat()
    r = client.get(f"/api/v1/cameras/{s.camera_id}/terrain", headers=ADMIN, params={"at": at})
    assert r.status_code == 200, r.text
    assert r.json()["patches"] == [] and r.json()["composite"]["composed"] is False
    r = client.get(
        f"/api/v1/cameras/{s.camera_id}/terrain", headers=ADMIN, params={"at": "2026-01-01T00:00"}
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "at"]


def test_survey_upload_rules_listing_and_cascade(client: TestClient) -> None:
    base = upload_dem(client, "aletsch_aster_25m_epsg21781.tif", nodata=0)["id"]
    bench = _bench(8.06, 46.43, 2000.0, half=300.0)
    when = "2025-06-01T08:00:00+02:00"
    # a naive or far-future survey time names surveyed_at
    for bad in ("2025-06-01T08:00:00", (datetime.now().astimezone() + timedelta(days=2))):
        r = _post_survey(client, base, bench, str(bad) if isinstance(bad, str) else bad.isoformat())
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["loc"] == ["body", "surveyed_at"], r.text
    # a survey that misses its base (60 km away) names the file
    r = _post_survey(client, base, _bench(8.9, 46.6, 500.0, half=300.0), when)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "file"] and "overlap" in r.text
    assert _post_survey(client, 999_999, bench, when).status_code == 404
    first = _post_survey(client, base, bench, when, "June").json()
    second = _post_survey(client, base, bench, "2025-09-01T08:00:00Z", "September").json()
    # a patch of a patch is refused
    r = _post_survey(client, first["id"], bench, when)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["path", "dem_id"], r.text
    r = client.get(f"/api/v1/dems/{base}/surveys", headers=ADMIN)
    assert r.status_code == 200
    assert [p["name"] for p in r.json()["items"]] == ["September", "June"]  # newest first
    assert r.json()["items"][1]["surveyed_at"].startswith("2025-06-01T06:00:00")
    dems = {d["id"]: d for d in client.get("/api/v1/dems", headers=ADMIN).json()["items"]}
    assert dems[base]["base_dem_id"] is None and dems[base]["surveyed_at"] is None
    assert dems[first["id"]]["base_dem_id"] == base
    # deleting the base deletes its surveys
    assert client.delete(f"/api/v1/dems/{base}", headers=ADMIN).status_code == 204
    for pid in (first["id"], second["id"]):
        assert client.get(f"/api/v1/dems/{pid}", headers=ADMIN).status_code == 404
    assert client.get(f"/api/v1/dems/{base}/surveys", headers=ADMIN).status_code == 404


def test_a_survey_is_in_force_strictly_after_it_was_flown_whatever_the_offset(
    client: TestClient,
) -> None:
    s = make_site(client)
    surveyed = t0() - timedelta(days=1)
    old = _detect(client, s, surveyed - timedelta(hours=2))
    bench = old["height_m"] - DROP_M
    r = _post_survey(
        client, _dem_id(client, s), _bench(*SPOTS["inside"], bench), surveyed.isoformat()
    )
    assert r.status_code == 201, r.text
    # captured at the instant of the survey: not yet in force (the old surface)
    at = _detect(client, s, surveyed)
    assert at["height_m"] == old["height_m"]
    # an hour before / after it, written at +08:00 (wall clock 7 h / 9 h after the UTC one)
    cst = timezone(timedelta(hours=8))
    before = _detect(client, s, (surveyed - timedelta(hours=1)).astimezone(cst))
    after = _detect(client, s, (surveyed + timedelta(hours=1)).astimezone(cst))
    assert before["height_m"] == old["height_m"]
    assert abs(after["height_m"] - bench) < 0.01, (after["height_m"], bench)


def test_a_camera_cannot_be_put_on_a_survey_patch(client: TestClient) -> None:
    s = make_site(client)
    base = _dem_id(client, s)
    when = (t0() - timedelta(days=1)).isoformat()
    patch = _post_survey(client, base, _bench(*SPOTS["inside"], 2000.0), when).json()["id"]
    r = client.put(f"/api/v1/cameras/{s.camera_id}", headers=ADMIN, json={"dem_id": patch})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "dem_id"] and "survey patch" in r.text
    cam = client.get(f"/api/v1/cameras/{s.camera_id}", headers=ADMIN).json()
    body = {
        k: cam[k] for k in ("latitude", "longitude", "image_width", "image_height", "mast_height_m")
    }
    r = client.post(
        "/api/v1/cameras", headers=ADMIN, json={**body, "name": "on patch", "dem_id": patch}
    )
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "dem_id"]
    assert client.get(f"/api/v1/cameras/{s.camera_id}", headers=ADMIN).json()["dem_id"] == base


def _dug(e0: float, e1: float, n0: float, n1: float, height: float) -> bytes:
    """A flat survey at `height` over an east/north box in UTM 32N (5 m cells)."""
    t = Affine(5.0, 0, e0, 0, -5.0, n1)
    return float_tif(np.full((int((n1 - n0) / 5), int((e1 - e0) / 5)), height), t, "EPSG:32632")


def test_a_hit_on_a_survey_patch_has_the_patch_s_vertical_sigma(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(floor, "SIGMA_Z", 5.0)  # the base DEM: 5 m vertical 1-sigma
    pit = floor.make_pit(client)
    dem = client.get(f"/api/v1/cameras/{pit['camera']}", headers=ADMIN).json()["dem_id"]
    e0, n0 = floor.E0, floor.N0
    overlay = f"/api/v1/cameras/{pit['camera']}/overlay"
    floors_before = [
        i
        for i in client.get(overlay, headers=ADMIN, params=pit["ptz"]).json()["items"]
        if i["kind"] == "floor_contour"
    ]
    # a bench dug 4 m under the floor, surveyed to 0.1 m (running past the licence east,
    # so that the camera 1.5 km east sees into it)
    dug = floor.FLOOR - 4.0
    surveyed = t0() - timedelta(days=1)
    r = client.post(
        f"/api/v1/dems/{dem}/surveys",
        headers=ADMIN,
        data={"name": "bench", "surveyed_at": surveyed.isoformat(), "height_sigma_m": "0.1"},
        files={"file": ("s.tif", _dug(e0 - 200, e0 + 700, n0 + 150, n0 + 550, dug), "image/tiff")},
    )
    assert r.status_code == 201, r.text
    assert r.json()["height_sigma_m"] == 0.1
    u, v = floor._pixel(client, pit, e0 + 100.0, n0 + 350.0)  # on the bench, in the licence

    def detect(t: datetime) -> dict:
        body = {
            "camera_id": pit["camera"],
            "captured_at": t.isoformat(),
            "ptz": pit["ptz"],
            "objects": [{"class": "excavator", "bbox": box((u, v))}],
        }
        r = client.post("/api/v1/detections", headers=ADMIN, json=body)
        assert r.status_code == 201, r.text
        return r.json()["detections"][0]

    got = detect(t0())
    assert got["status"] == "located" and abs(got["height_m"] - dug) < 0.01, got
    # 4 m under the floor: beyond the patch's 0.1 m (the base's 5 m would not have been)
    assert got["relation"] == "below_floor", got
    assert "± 0.1 m" in got["reason"], got["reason"]
    # the ground ellipse of the same pixel is narrower on the patch than on the base
    # (less slide along the ray), as per-hit sigmas make it
    loc = client.post(
        f"/api/v1/cameras/{pit['camera']}/locate",
        headers=ADMIN,
        json={"ptz": pit["ptz"], "points": [[u, v]]},
    ).json()["results"][0]
    with client.app.state.session_factory() as db:  # type: ignore[attr-defined]
        cam = db.get(Camera, pit["camera"])
        cal = active_calibration(db, cam.id)
        p = pit["ptz"]
        base_view = view_of(db, cam, cal, db.get(Dem, dem), p["pan"], p["tilt"], p["zoom"])
        flat = locate(
            base_view.site, base_view.model, np.array([[u, v]]), base_view.sigmas
        )  # the same site, the base's sigma everywhere
        site = replace(base_view.site, height_sigma=None)
        wide = locate(site, base_view.model, np.array([[u, v]]), base_view.sigmas)
        assert flat.ellipse[0, 0] == pytest.approx(loc["uncertainty"]["semi_major_m"], rel=1e-3)
        assert wide.ellipse[0, 0] > 3 * flat.ellipse[0, 0]
        # the floor contours of a view before the survey: those of the old surface, as the
        # overlay drew them then; the newest view's differ (the bench's edge)
        before = view_of(
            db, cam, cal, db.get(Dem, dem), p["pan"], p["tilt"], p["zoom"], at=surveyed
        )
        assert [i for i in overlay_items(db, before) if i["kind"] == "floor_contour"] == (
            floors_before
        )
        now = [i for i in overlay_items(db, base_view) if i["kind"] == "floor_contour"]
        assert now != floors_before
