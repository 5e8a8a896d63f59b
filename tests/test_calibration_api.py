"""Fitted calibrations over HTTP: intrinsics from images, mount from reference points,
versions listed, compared and re-activated."""

from __future__ import annotations

import csv
import math

import cv2
import numpy as np
from fastapi.testclient import TestClient
from pyproj import Transformer

from tests.conftest import ADMIN, SHARED, upload_dem

CIRCLES = sorted((SHARED / "calibration" / "circles-asym-4x11").glob("left*.jpg"))
FORM = {"pattern": "acircles", "size": "4x11", "spacing_mm": "20"}


def _camera(client: TestClient, width: int, height: int, lat: float, lon: float, **kw) -> int:  # type: ignore[no-untyped-def]
    """A camera on the Aletsch DEM."""
    dem = upload_dem(client, "aletsch_aster_25m_epsg21781.tif", nodata=0)
    body = {
        "name": "cam",
        "latitude": lat,
        "longitude": lon,
        "image_width": width,
        "image_height": height,
        "dem_id": dem["id"],
        **kw,
    }
    body.setdefault("mast_height_m", 10)
    r = client.post("/api/v1/cameras", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _files(paths: list, extra: list[tuple[str, bytes]] = ()) -> list:  # type: ignore[assignment,type-arg]
    """Multipart file tuples."""
    out = [("files", (p.name, p.read_bytes(), "image/jpeg")) for p in paths]
    out += [("files", (n, b, "application/octet-stream")) for n, b in extra]
    return out


def test_intrinsics_from_real_images_build_a_zoom_table(client: TestClient) -> None:
    """25 real views -> fx within 1 % of OpenCV's; two zooms make a two-stop table."""
    cid = _camera(client, 640, 512, 46.4285, 8.0937)
    base = f"/api/v1/cameras/{cid}/calibrations"
    flags = {"fix_aspect_ratio": "true", "fix_principal_point": "true", "zero_tangent_dist": "true"}
    r = client.post(
        f"{base}/intrinsics",
        headers=ADMIN,
        data={**FORM, **flags},
        files=_files(CIRCLES, [("notes.txt", b"not an image")]),
    )
    assert r.status_code == 201, r.text
    body = r.json()
    res = body["result"]
    assert len(res["views"]) == 25
    assert res["rejected"] == [{"name": "notes.txt", "reason": res["rejected"][0]["reason"]}]
    assert "not a decodable image" in res["rejected"][0]["reason"]
    assert abs(res["fx"] - 522.78) / 522.78 < 0.01 and res["rms_px"] < 0.15
    assert set(res["std"]) >= {"fx", "fy", "cx", "cy", "k1"}
    cal = body["calibration"]
    assert cal["version"] == 1 and cal["method"] == "intrinsics_zhang" and cal["is_active"]
    assert cal["intrinsics"]["model"] == "zoom_table"
    assert [s["zoom"] for s in cal["intrinsics"]["stops"]] == [1.0]
    imgs = cal["provenance"]["images"]
    assert len(imgs) == 26 and all(len(i["sha256"]) == 64 for i in imgs)
    png = client.get(body["report_url"], headers=ADMIN)
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_COLOR).shape[1] > 1000

    # the same lens measured again "at zoom 3" adds a second stop, keeping the first
    r = client.post(
        f"{base}/intrinsics", headers=ADMIN, data={**FORM, "zoom": "3"}, files=_files(CIRCLES[:10])
    )
    assert r.status_code == 201, r.text
    stops = r.json()["calibration"]["intrinsics"]["stops"]
    assert [s["zoom"] for s in stops] == [1.0, 3.0]
    assert r.json()["calibration"]["version"] == 2

    # a dry run reports without storing
    r = client.post(
        f"{base}/intrinsics",
        headers=ADMIN,
        data={**FORM, "save": "false"},
        files=_files(CIRCLES[:5]),
    )
    assert r.status_code == 201 and r.json()["calibration"] is None
    versions = client.get(base, headers=ADMIN).json()["items"]
    assert [v["version"] for v in versions] == [2, 1]


def test_intrinsics_bad_input_is_a_clear_422(client: TestClient) -> None:
    """Bad size, missing ChArUco marker size, blank images, wrong aspect: 422 naming the field."""
    cid = _camera(client, 1920, 1080, 46.4285, 8.0937)
    url = f"/api/v1/cameras/{cid}/calibrations/intrinsics"
    blank = cv2.imencode(".png", np.full((512, 640), 200, np.uint8))[1].tobytes()
    cases = [
        ({**FORM, "size": "4by11"}, _files(CIRCLES[:3]), ["body", "size"], None),
        ({**FORM, "pattern": "charuco"}, _files(CIRCLES[:3]), ["body", "marker_mm"], None),
        ({**FORM, "pattern": "hexagons"}, _files(CIRCLES[:3]), ["body", "pattern"], None),
        (
            FORM,
            _files([], [("a.png", blank), ("b.png", blank), ("c.png", blank)]),
            ["body", "files"],
            "a.png: no 4x11 acircles grid found",
        ),
        (FORM, _files(CIRCLES[:4]), ["body", "files"], "not the same aspect ratio"),
    ]
    for data, files, loc, text in cases:
        r = client.post(url, headers=ADMIN, data=data, files=files)
        assert r.status_code == 422, (data, r.text)
        detail = r.json()["detail"][0]
        assert detail["loc"] == loc, r.text
        if text:
            assert text in detail["msg"]
    assert client.get(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN).json()["items"] == []


def _aletsch_points() -> list[dict]:
    """The 11 surveyed points of the real photo as reference points at pan = tilt = 0."""
    with (SHARED / "photo-aletsch" / "gcps_lv03.csv").open() as f:
        rows = list(csv.DictReader(f))
    tr = Transformer.from_crs(21781, 4326, always_xy=True)
    out = []
    for i, r in enumerate(rows):
        lon, lat = tr.transform(float(r["x_lv03_m"]), float(r["y_lv03_m"]))
        out.append(
            {
                "pan": 0,
                "tilt": 0,
                "zoom": 1,
                "u": float(r["u_px"]),
                "v": float(r["v_px"]),
                "latitude": lat,
                "longitude": lon,
                "height": float(r["z_m"]),
                "label": f"P{i}",
            }
        )
    return out


POSE_F = 512 / math.tan(math.radians(31.5386631717))
POSE_MOUNT = {"azimuth_offset_deg": -63.37, "tilt_offset_deg": 78.72 - 90, "roll_deg": -2.4}
SEVEN = ["azimuth_offset", "tilt_offset", "roll", "focal_scale", "camera_position", "camera_height"]


def test_reference_points_fit_stores_a_version_used_by_locate(client: TestClient) -> None:
    """The real photo: the fitted version (mount, focal, position) is what /project uses."""
    cid = _camera(
        client, 1024, 763, 46.4314217451, 8.0932998841, mast_height_m=None, height_m=2929.03
    )
    base = f"/api/v1/cameras/{cid}/calibrations"
    manual = {
        "intrinsics": {
            "model": "fov_table",
            "entries": [{"zoom": 1, "hfov_deg": 2 * 31.5386631717}],
        },
        "mount": POSE_MOUNT,
    }
    r = client.post(base, headers=ADMIN, json=manual)
    assert r.status_code == 201, r.text
    assert abs(r.json()["intrinsics"]["stops"][0]["fx"] - POSE_F) < 1e-6
    pts = _aletsch_points()
    r = client.post(f"{base}/reference-points", headers=ADMIN, json={"points": pts, "fit": SEVEN})
    assert r.status_code == 201, r.text
    fit, cal = r.json()["fit"], r.json()["calibration"]
    assert fit["rms_per_axis_px"] <= 5.5 and fit["loo_median_miss_m"] <= 100
    assert len(fit["points"]) == 11 and all(p["loo_px"] is not None for p in fit["points"])
    assert cal["version"] == 2 and cal["method"] == "reference_points"
    assert cal["position"] and abs(cal["position"]["height_m"] - 2929) < 300
    assert cal["provenance"]["inputs"]["points"][3]["label"] == "P3"
    assert cal["provenance"]["result"]["intrinsics_from"] == "active calibration"
    # the stored version reproduces the fit: project the points back into the picture
    proj = client.post(
        f"/api/v1/cameras/{cid}/project",
        headers=ADMIN,
        json={
            "ptz": {"pan": 0, "tilt": 0, "zoom": 1},
            "points": [[p["longitude"], p["latitude"], p["height"]] for p in pts],
        },
    ).json()["results"]
    err = [math.hypot(q["u"] - p["u"], q["v"] - p["v"]) for p, q in zip(pts, proj, strict=True)]
    assert abs(math.sqrt(np.mean(np.square(err))) - fit["rms_px"]) < 0.5
    png = client.get(f"{base}/2/report.png", headers=ADMIN)
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    assert client.get(f"{base}/1/report.png", headers=ADMIN).status_code == 404

    # compare: what changed, and how far ground points move between the versions
    c = client.get(f"{base}/compare?a=1&b=2", headers=ADMIN)
    assert c.status_code == 200, c.text
    cmp = c.json()
    fields = {ch["field"] for ch in cmp["changes"]}
    assert {
        "mount.azimuth_offset_deg",
        "position.latitude",
        "intrinsics.stops[0].fx",
        "method",
    } <= fields
    assert cmp["ground_shift_m"]["located_by_both"] > 10 and cmp["ground_shift_m"]["median"] > 5
    assert 0 < cmp["optical_axis_angle_deg"] < 10
    assert client.get(f"{base}/compare?a=1&b=1", headers=ADMIN).status_code == 422
    assert client.get(f"{base}/compare?a=1&b=9", headers=ADMIN).status_code == 404

    # re-activate version 1: projection follows the pose.kml start again
    r = client.post(f"{base}/1/activate", headers=ADMIN)
    assert r.status_code == 200 and r.json()["is_active"]
    again = client.post(
        f"/api/v1/cameras/{cid}/project",
        headers=ADMIN,
        json={
            "ptz": {"pan": 0, "tilt": 0, "zoom": 1},
            "points": [[pts[0]["longitude"], pts[0]["latitude"]]],
        },
    ).json()["results"][0]
    assert abs(again["u"] - proj[0]["u"]) > 1.0
    got = client.get(f"{base}/2", headers=ADMIN).json()
    assert got["is_active"] is False and got["provenance"]["fit"] == SEVEN


def test_reference_points_refusals(client: TestClient) -> None:
    """Too few points, a pixel off the image, no intrinsics, points on a line, a dry run."""
    cid = _camera(
        client, 1024, 763, 46.4314217451, 8.0932998841, mast_height_m=None, height_m=2929.03
    )
    url = f"/api/v1/cameras/{cid}/calibrations/reference-points"
    pts = _aletsch_points()
    intr = {"model": "linear_zoom", "fx1": POSE_F, "fy1": POSE_F, "cx": 511.5, "cy": 381}
    cases = [
        (
            {"points": pts[:3], "fit": SEVEN, "intrinsics": intr},
            ["body", "points"],
            "needs at least 4",
        ),
        (
            {"points": [{**pts[0], "u": 2000}, *pts[1:]], "intrinsics": intr},
            ["body", "points", 0, "u"],
            "outside",
        ),
        ({"points": pts}, ["body", "fit"], "no intrinsics"),
        ({"points": pts, "fit": ["azimuth_offset", "teleport"], "intrinsics": intr}, None, None),
    ]
    for body, loc, text in cases:
        r = client.post(url, headers=ADMIN, json=body)
        assert r.status_code == 422, r.text
        d = r.json()["detail"][0]
        if loc:
            assert d["loc"] == loc and text in d["msg"], r.text
    # heights omitted come from the DEM; a dry run stores nothing
    no_h = [{k: v for k, v in p.items() if k != "height"} for p in pts]
    r = client.post(
        url,
        headers=ADMIN,
        json={"points": no_h, "intrinsics": intr, "initial_mount": POSE_MOUNT, "save": False},
    )
    assert r.status_code == 201, r.text
    assert r.json()["calibration"] is None and r.json()["fit"]["heights_from_dem"] == list(
        range(11)
    )
    assert client.get(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN).json()["items"] == []
