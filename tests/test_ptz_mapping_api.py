"""PTZ in ONVIF units: the calibration's PTZ mapping, detections and frames reported in the
head's normalised spaces, moving heads refused, reference views kept automatically."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.conftest import ADMIN
from tests.ingest_helpers import SPOTS, batch, box, jpeg, make_site, t0
from tests.test_spatial_api import CAL, PTZ

# pan -1..1 = 0..360°, tilt -1..1 = +45..-45° (a head that counts tilt downwards),
# zoom 0..1 = 1..21×
MAPPING = {
    "space": "onvif",
    "pan": {"raw_min": -1, "raw_max": 1, "min": 0, "max": 360},
    "tilt": {"raw_min": -1, "raw_max": 1, "min": 45, "max": -45},
    "zoom": {"raw_min": 0, "raw_max": 1, "min": 1, "max": 21},
}


def _raw(pan: float, tilt: float, zoom: float) -> dict[str, Any]:
    """The ONVIF reading of a native PTZ under MAPPING, by its linear formulas."""
    return {
        "pan": pan / 360 * 2 - 1,
        "tilt": -(tilt / 45),
        "zoom": (zoom - 1) / 20,
        "space": "onvif",
    }


def _with_mapping(client: TestClient, camera_id: int) -> dict[str, Any]:
    r = client.post(
        f"/api/v1/cameras/{camera_id}/calibrations",
        headers=ADMIN,
        json={**CAL, "ptz_mapping": MAPPING},
    )
    assert r.status_code == 201, r.text
    return r.json()


def _post(client: TestClient, body: dict[str, Any]) -> Any:
    return client.post("/api/v1/detections", headers=ADMIN, json=body)


def test_onvif_detections_are_mapped_by_the_calibration(client: TestClient) -> None:
    site = make_site(client)
    cal = _with_mapping(client, site.camera_id)
    assert cal["ptz_mapping"]["tilt"]["max"] == -45  # stored and answered as given
    obj = [{"class": "excavator", "bbox": box(site.px["cross"])}]
    native = _post(client, batch(site, obj, t0()))
    assert native.status_code == 201, native.text
    onvif = _post(client, batch(site, obj, t0(), ptz=_raw(**PTZ)))
    assert onvif.status_code == 201, onvif.text
    a, b = native.json()["detections"][0], onvif.json()["detections"][0]
    assert b["status"] == "located"
    assert b["latitude"] == pytest.approx(a["latitude"], abs=1e-9)
    assert b["longitude"] == pytest.approx(a["longitude"], abs=1e-9)
    lon, lat = SPOTS["cross"]
    assert abs(b["longitude"] - lon) < 2e-4 and abs(b["latitude"] - lat) < 2e-4


def test_a_reading_outside_the_declared_range_names_the_axis(client: TestClient) -> None:
    site = make_site(client)
    _with_mapping(client, site.camera_id)
    obj = [{"class": "excavator", "bbox": box(site.px["cross"])}]
    r = _post(client, batch(site, obj, t0(), ptz={**_raw(**PTZ), "tilt": 1.5}))
    assert r.status_code == 422, r.text
    assert "tilt" in r.text and "declared range" in r.text


def test_detections_of_a_moving_head_are_refused(client: TestClient) -> None:
    site = make_site(client)
    obj = [{"class": "excavator", "bbox": box(site.px["cross"])}]
    r = _post(client, batch(site, obj, t0(), ptz={**PTZ, "moving": True}))
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "ptz", "moving"]
    n = client.get("/api/v1/detections", headers=ADMIN).json()["items"]
    assert n == []  # nothing stored


def test_a_bad_mapping_is_refused_naming_the_field(client: TestClient) -> None:
    site = make_site(client)
    bad = {**MAPPING, "pan": {"raw_min": 1, "raw_max": -1, "min": 0, "max": 360}}
    r = client.post(
        f"/api/v1/cameras/{site.camera_id}/calibrations",
        headers=ADMIN,
        json={**CAL, "ptz_mapping": bad},
    )
    assert r.status_code == 422, r.text
    assert "ptz_mapping" in str(r.json()["detail"][0]["loc"])


def _frame(client: TestClient, cid: int, ptz: dict[str, Any], seed: int = 0, **kw: str) -> Any:
    return client.post(
        f"/api/v1/cameras/{cid}/frames",
        headers=ADMIN,
        data={"captured_at": t0().isoformat(), **{k: str(v) for k, v in ptz.items()}, **kw},
        files={"file": ("f.jpg", jpeg(seed=seed), "image/jpeg")},
    )


def test_frames_in_onvif_units_and_reference_views(client: TestClient) -> None:
    site = make_site(client)
    _with_mapping(client, site.camera_id)
    cid = site.camera_id
    r = _frame(client, cid, _raw(**PTZ), moving="true")
    assert r.status_code == 201, r.text
    assert r.json()["moving"] is True
    assert r.json()["ptz"]["pan"] == pytest.approx(270.0)
    refs = client.get(f"/api/v1/cameras/{cid}/reference-views", headers=ADMIN).json()
    assert refs == []  # a moving head's frame is never a reference
    first = _frame(client, cid, _raw(**PTZ), seed=1)
    assert first.status_code == 201, first.text
    latest = client.get(f"/api/v1/cameras/{cid}/frames/latest", headers=ADMIN).json()
    assert latest["ptz_raw"]["space"] == "onvif"
    assert latest["ptz_raw"]["pan"] == pytest.approx(0.5)
    assert latest["ptz"]["tilt"] == pytest.approx(-8.0)
    # the first still frame of the view became its reference; the next one of it does not
    _frame(client, cid, _raw(**PTZ), seed=2)
    refs = client.get(f"/api/v1/cameras/{cid}/reference-views", headers=ADMIN).json()
    assert [x["source"] for x in refs] == ["auto"]
    assert refs[0]["frame_id"] == first.json()["frame_id"]
    img = client.get(refs[0]["url"], headers=ADMIN)
    assert img.status_code == 200 and img.content[:2] == b"\xff\xd8"
    # a view half a picture away (pan + 40°, hfov ≈ 56°) gets its own
    _frame(client, cid, _raw(PTZ["pan"] - 40, PTZ["tilt"], PTZ["zoom"]), seed=3)
    refs = client.get(f"/api/v1/cameras/{cid}/reference-views", headers=ADMIN).json()
    assert len(refs) == 2
    # by hand: the newest still frame
    r = client.post(f"/api/v1/cameras/{cid}/reference-views", headers=ADMIN, json={})
    assert r.status_code == 201, r.text
    assert r.json()["source"] == "manual"
    assert r.json()["pan"] == pytest.approx(230.0)
    gone = client.delete(f"/api/v1/cameras/{cid}/reference-views/{r.json()['id']}", headers=ADMIN)
    assert gone.status_code == 204
    r = _frame(client, cid, {**_raw(**PTZ), "pan": 7.0})
    assert r.status_code == 422 and "pan" in r.text


def test_the_mapping_is_fitted_from_reference_points(client: TestClient) -> None:
    """A head whose pan runs backwards over a full turn (raw -1..1 = 360..0°) and whose tilt
    spans -60..30°: reference points seen at its raw readings give that mapping back."""
    from pyproj import Geod

    site = make_site(client)
    cid = site.camera_id

    def true_raw(pan: float, tilt: float) -> tuple[float, float]:
        return (360.0 - pan) / 180.0 - 1.0, (tilt + 60.0) / 45.0 - 1.0

    points = []
    for k, (dp, dt, u, v) in enumerate(
        [(-6, 0, 959.5, 539.5), (3, -1.5, 300, 700), (8, 1.0, 1500, 800), (-2, 2.0, 1200, 400)]
    ):
        pan, tilt = PTZ["pan"] + dp, PTZ["tilt"] + dt
        r = client.post(
            f"/api/v1/cameras/{cid}/locate",
            headers=ADMIN,
            json={"ptz": {"pan": pan, "tilt": tilt, "zoom": 1.0}, "points": [[u, v]]},
        ).json()["results"][0]
        assert r["status"] == "located", (k, r)
        rp, rt = true_raw(pan, tilt)
        points.append(
            {
                "pan": rp,
                "tilt": rt,
                "zoom": 0.0,
                "u": u,
                "v": v,
                "latitude": r["latitude"],
                "longitude": r["longitude"],
                "height": r["height_m"],
            }
        )
        if k == 0:  # the picture's centre: the geodesic azimuth from the camera is the pan
            cam = client.get(f"/api/v1/cameras/{cid}", headers=ADMIN).json()
            az = Geod(ellps="WGS84").inv(
                cam["longitude"], cam["latitude"], r["longitude"], r["latitude"]
            )[0]
            assert az % 360 == pytest.approx(pan, abs=0.05)
    r = client.post(
        f"/api/v1/cameras/{cid}/calibrations/ptz-mapping", headers=ADMIN, json={"points": points}
    )
    assert r.status_code == 201, r.text
    got = r.json()
    m = got["calibration"]["ptz_mapping"]
    assert got["calibration"]["method"] == "ptz_mapping"
    assert got["fit"]["rms_residual_deg"] < 0.01
    slope = (m["pan"]["max"] - m["pan"]["min"]) / (m["pan"]["raw_max"] - m["pan"]["raw_min"])
    assert slope == pytest.approx(-180.0, abs=0.05)  # the direction and scale learnt
    assert m["pan"]["min"] % 360 == pytest.approx(0.0, abs=0.05) or m["pan"]["min"] % 360 == (
        pytest.approx(360.0, abs=0.05)
    )
    assert (m["tilt"]["min"], m["tilt"]["max"]) == (
        pytest.approx(-60.0, abs=0.05),
        pytest.approx(30.0, abs=0.05),
    )
    # detections in raw units now land where the native reading puts them
    obj = [{"class": "excavator", "bbox": box(site.px["cross"])}]
    rp, rt = true_raw(PTZ["pan"], PTZ["tilt"])
    raw = {"pan": rp, "tilt": rt, "zoom": 0.0, "space": "onvif"}
    a = _post(client, batch(site, obj, t0())).json()["detections"][0]
    b = _post(client, batch(site, obj, t0(), ptz=raw)).json()["detections"][0]
    assert b["latitude"] == pytest.approx(a["latitude"], abs=2e-6)
    assert b["longitude"] == pytest.approx(a["longitude"], abs=2e-6)
    # a point in the wrong place shows in the residuals (a dry run stores nothing)
    bad = [dict(p) for p in points]
    bad[1]["longitude"] = bad[1]["longitude"] + 0.01
    r = client.post(
        f"/api/v1/cameras/{cid}/calibrations/ptz-mapping",
        headers=ADMIN,
        json={"points": bad, "save": False},
    )
    assert r.status_code == 201, r.text
    assert r.json()["calibration"] is None
    assert max(abs(p["pan_residual_deg"]) for p in r.json()["fit"]["points"]) > 0.1
    n = len(client.get(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN).json()["items"])
    assert n == 2  # the site's and the fitted one: the dry run added none
