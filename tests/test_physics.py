"""Physics on real geometry (issue 21 §1, §3): machines standing on the Aletsch DEM, seen
from the Eggishorn camera at 1-10 km, are projected to pixels by an independent camera
(tests/physics_truth.py: rasterio heights, pyproj ECEF, cv2.projectPoints); the server's
metric sizes come back within 10 %, a scripted path's speed within 5 %, and the verdicts
too_large / too_small / too_fast / airborne keep their boxes from raising alarms unless
the physics gate is off."""

from __future__ import annotations

import math
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import SPOTS, fast_alarms, make_site, t0
from tests.physics_truth import GEOD, Machine, TruthCamera, ground_distance, raster, walk
from tests.test_spatial_api import CAL, PTZ, _camera

# the camera of tests/test_spatial_api.py `_camera`: on the DEM with a 30 m mast
SUMMIT = TruthCamera(8.0937, 46.4285, raster().height(8.0937, 46.4285) + 30.0)
# ground distance (m) and azimuth (deg) of visible, not grazed ground west of the summit
TARGETS = [(1000, 260), (2000, 270), (3000, 280), (5000, 255), (8000, 300), (10000, 330)]
EXCAVATOR, TRUCK = (3.5, 3.2), (9.0, 4.0)  # face width x height, m
AT = (1400.0, 760.0)  # where the ground point of a machine is put in the image


def _camera_with_cal(client: TestClient) -> int:
    """The summit camera, calibrated; its ground height is the one read here."""
    cid = _camera(client)
    assert client.post(f"/api/v1/cameras/{cid}/calibrations", headers=ADMIN, json=CAL).is_success
    cam = client.get(f"/api/v1/cameras/{cid}", headers=ADMIN).json()
    assert cam["effective_height_m"] == pytest.approx(SUMMIT.h, abs=0.01)
    return cid


def _ptz(lon: float, lat: float, zoom: float, at: tuple[float, float] = AT) -> dict[str, float]:
    """A PTZ that shows the ground at (lon, lat) near pixel `at`."""
    pan, tilt = SUMMIT.aim(SUMMIT.enu(lon, lat, raster().height(lon, lat)))
    f = SUMMIT.fx1 * zoom
    pan -= math.degrees(math.atan((at[0] - SUMMIT.cx) / f))
    tilt += math.degrees(math.atan((at[1] - SUMMIT.cy) / f))
    return {"pan": pan, "tilt": tilt, "zoom": zoom}


def _post(
    client: TestClient, cid: int, ptz: dict[str, float], objs: list[dict], t: datetime
) -> list:
    """One batch; its detections."""
    body = {"camera_id": cid, "captured_at": t.isoformat(), "ptz": ptz, "objects": objs}
    r = client.post("/api/v1/detections", headers=ADMIN, json=body)
    assert r.status_code == 201, r.text
    return r.json()["detections"]


def _ground_uv(lon: float, lat: float, ptz: dict[str, float]) -> tuple[float, float]:
    """The independent pixel of the ground at (lon, lat)."""
    p = SUMMIT.enu(lon, lat, raster().height(lon, lat))
    u, v = SUMMIT.pixels(p, ptz["pan"], ptz["tilt"], ptz["zoom"])[0]
    return float(u), float(v)


def test_metric_sizes_within_10_percent_at_1_to_10_km(client: TestClient) -> None:
    """An excavator and a truck at six ranges: width and height within 10 % of truth."""
    cid = _camera_with_cal(client)
    for i, (dist, az) in enumerate(TARGETS):
        lon, lat = walk(SUMMIT.lon, SUMMIT.lat, az, dist)
        ptz = _ptz(lon, lat, zoom=2.5 * dist / 1000)  # a face of ~14 px at every range
        machines = {
            "excavator": Machine(lon, lat, *EXCAVATOR),
            "truck": Machine(lon, lat, *TRUCK),
        }
        boxes = {
            k: m.bbox(SUMMIT, ptz["pan"], ptz["tilt"], ptz["zoom"]) for k, m in machines.items()
        }
        # the server projects the ground point where the independent camera does
        ground = [lon, lat, raster().height(lon, lat)]
        pr = client.post(
            f"/api/v1/cameras/{cid}/project", headers=ADMIN, json={"ptz": ptz, "points": [ground]}
        ).json()["results"][0]
        mine = _ground_uv(lon, lat, ptz)
        assert pr["visible"] and math.dist((pr["u"], pr["v"]), mine) < 0.2, (dist, pr, mine)
        objs = [{"class": k, "bbox": b, "track_id": f"{k}-{dist}"} for k, b in boxes.items()]
        dets = _post(client, cid, ptz, objs, t0() + timedelta(minutes=i))
        truth_range = float(np.linalg.norm(SUMMIT.enu(*ground)))
        for d, (k, m) in zip(dets, machines.items(), strict=True):
            ph = d["physics"]
            assert d["status"] == "located" and d["plausibility"] == "plausible", (dist, k, d)
            assert d["range_m"] == pytest.approx(truth_range, rel=0.002), (dist, k)
            assert ph["width_m"] == pytest.approx(m.width_m, rel=0.10), (dist, k, ph)
            assert ph["height_m"] == pytest.approx(m.height_m, rel=0.10), (dist, k, ph)
            assert 0 < ph["size_sigma_m"] < 0.2 * m.height_m, (dist, k, ph)
            # one pixel across at the range: the face's width over its bottom edge's pixels
            uv = SUMMIT.pixels(m.corners(SUMMIT)[:2], ptz["pan"], ptz["tilt"], ptz["zoom"])
            per_px = m.width_m / float(np.linalg.norm(uv[1] - uv[0]))
            assert ph["metres_per_px"] == pytest.approx(per_px, rel=0.01), (dist, k, ph)
            assert ph["reason"] is None


# path centres 3.5 km west of the summit (distance, azimuth) where the terrain faces the
# camera: a ray's hit moves little with the DEM's error there, so the located path is tight
PATHS = {"truck": (3500, 270), "excavator": (3500, 265)}


def _drive(
    client: TestClient,
    cid: int,
    cls: str,
    start: tuple[float, float],
    heading: float,
    speed: float,
    times: list[float],
    ptz: dict[str, float],
    size: tuple[float, float],
    track: str,
) -> list[dict]:
    """A machine driving a straight geodesic at a constant ground speed, one batch per
    time (s after t0): its detections."""
    out, t_start = [], t0()
    for s in times:
        lon, lat = walk(*start, heading, speed * s)
        b = Machine(lon, lat, *size).bbox(SUMMIT, ptz["pan"], ptz["tilt"], ptz["zoom"])
        obj = {"class": cls, "bbox": b, "track_id": track}
        out += _post(client, cid, ptz, [obj], t_start + timedelta(seconds=s))
    return out


@pytest.mark.parametrize(
    ("cls", "speed", "heading", "seconds", "step", "zoom"),
    [("truck", 8.0, 0.0, 60, 1, 4.0), ("excavator", 1.5, 310.0, 120, 2, 8.0)],
)
def test_speed_of_a_scripted_path_within_5_percent(
    client: TestClient,
    cls: str,
    speed: float,
    heading: float,
    seconds: int,
    step: int,
    zoom: float,
) -> None:
    """A truck across the line of sight, an excavator obliquely: the filtered ground speed
    of the last sighting within 5 %, its sigma small, the acceleration near 0."""
    cid = _camera_with_cal(client)
    centre = walk(SUMMIT.lon, SUMMIT.lat, PATHS[cls][1], PATHS[cls][0])
    start = walk(*centre, heading + 180, speed * seconds / 2)
    ptz = _ptz(*centre, zoom, at=(959.5, 700.0))
    size = TRUCK if cls == "truck" else EXCAVATOR
    times = [float(s) for s in range(0, seconds + 1, step)]
    dets = _drive(client, cid, cls, start, heading, speed, times, ptz, size, f"{cls}-path")
    assert all(d["status"] == "located" for d in dets)
    assert len({d["track_id"] for d in dets}) == 1
    # the truth is the geodesic: the path really is `speed` m/s over the ground
    end = walk(*start, heading, speed * seconds)
    assert GEOD.inv(*start, *end)[2] == pytest.approx(speed * seconds, rel=1e-9)
    assert 3000 < ground_distance(SUMMIT, *end) < 4000
    last = dets[-1]["physics"]
    assert last["speed_updates"] == len(times)
    assert last["speed_mps"] == pytest.approx(speed, rel=0.05), last
    # the sigma is finite and far below its 5 m/s start: the filter is fed each sighting's
    # pixel jitter only (the calibration's and the DEM's errors move the whole path alike)
    assert math.isfinite(last["speed_sigma_mps"]) and 0 < last["speed_sigma_mps"] < 1.0, last
    assert dets[0]["physics"]["speed_sigma_mps"] > 5 * last["speed_sigma_mps"]
    assert abs(last["accel_mps2"]) < 0.05 and last["accel_sigma_mps2"] < 1.0, last
    assert all(d["plausibility"] == "plausible" for d in dets)


def _alarms(client: TestClient) -> list[dict]:
    """Every alarm."""
    return client.get("/api/v1/alarms", headers=ADMIN).json()["items"]


def test_too_fast_excavator_raises_no_alarm_a_slow_one_does(client: TestClient) -> None:
    """The same cross-border path: at 20 m/s the excavator is too_fast once its speed is
    trusted and never alarms; at 1.5 m/s it opens the alarm (inertia 3, 10 s dwell)."""
    s = make_site(client)
    cross = SPOTS["cross"]
    start = (cross[0], cross[1] - 0.0017)  # heading north along the licence's east side
    ptz = _ptz(*cross, zoom=5.0, at=(959.5, 540.0))
    times = [float(t) for t in range(20)]
    fast = _drive(client, s.camera_id, "excavator", start, 0.0, 20.0, times, ptz, EXCAVATOR, "fast")
    assert all(d["relation"] == "cross_border" for d in fast), [d["relation"] for d in fast]
    verdicts = [d["plausibility"] for d in fast]
    # the speed is not trusted before 4 sightings; from the 4th on it is 20 ± 3.5 m/s or
    # tighter, past the excavator's 3 m/s (+25 % slack, 2 sigma)
    assert verdicts == ["plausible"] * 3 + ["too_fast"] * 17, verdicts
    last = fast[-1]["physics"]
    assert last["speed_mps"] == pytest.approx(20.0, rel=0.05)
    assert "m/s" in last["reason"] and "at most 3 m/s" in last["reason"], last
    assert all(d["alarm_id"] is None for d in fast) and _alarms(client) == []
    # 1.5 m/s on the same line, later: plausible all along, and the alarm opens
    slow = _drive(client, s.camera_id, "excavator", start, 0.0, 1.5, times, ptz, EXCAVATOR, "slow")
    assert all(d["relation"] == "cross_border" for d in slow)
    assert all(d["plausibility"] == "plausible" for d in slow)
    assert [d["alarm_id"] is not None for d in slow] == [False] * 10 + [True] * 10  # 10 s
    assert [a["id"] for a in _alarms(client)] == [slow[-1]["alarm_id"]]


# cross-border ground 2.5 km from the summit: south of the licence of make_site
MOTH_GROUND = (8.063, 46.422)


@pytest.mark.parametrize("gate", [True, False])
def test_moth_speck_and_bird_raise_no_alarm_unless_the_gate_is_off(
    db_url: str, tmp_path: Path, gate: bool
) -> None:
    """A moth on the lens (300x200 px whose bottom is on terrain at 2.5 km) is too_large,
    a 1x1 px truck at 1 km and excavator at 1.8 km too_small, a bird against the sky
    airborne and unlocated; none alarms with the gate, the moth and speck do without it."""
    settings = make_settings(db_url, tmp_path, physics_gate=gate)
    with TestClient(create_app(settings)) as client:
        s = make_site(client)
        fast_alarms(client, s.mine_id)  # one plausible detection would open an alarm
        assert 2400 < ground_distance(SUMMIT, *MOTH_GROUND) < 2600
        ptz = _ptz(*MOTH_GROUND, zoom=1.0, at=(959.5, 700.0))
        u, v = _ground_uv(*MOTH_GROUND, ptz)
        moth = {"class": "excavator", "bbox": [u - 150, v - 200, u + 150, v], "track_id": "moth"}
        (m,) = _post(client, s.camera_id, ptz, [moth], t0())
        # a bird high in the picture of the site's PTZ (tilt -8): its box bottom is 8° up
        bird = {"class": "excavator", "bbox": [950.0, 10.0, 970.0, 22.0], "track_id": "bird"}
        (b,) = _post(client, s.camera_id, PTZ, [bird], t0())
        assert m["status"] == "located" and m["relation"] == "cross_border", m
        assert m["range_m"] == pytest.approx(
            np.linalg.norm(SUMMIT.enu(*MOTH_GROUND, raster().height(*MOTH_GROUND))), rel=0.002
        )
        assert m["plausibility"] == "too_large", m
        # 300 px at 2.5 km through fx 1800: about 420 m wide, 280 m high
        assert m["physics"]["width_m"] == pytest.approx(300 * m["range_m"] / 1800, rel=0.05)
        assert " m wide" in m["physics"]["reason"] and "2.5-11 m" in m["physics"]["reason"]
        assert b["status"] == "unlocated" and b["plausibility"] == "airborne", (
            b["reason"],
            b["physics"],
        )
        assert "above the terrain" in b["physics"]["reason"]
        # a speck: one pixel at 1 km (a truck) and in the cross-border area (an excavator)
        specks = []
        for i, (cls, lonlat) in enumerate(
            [("truck", walk(SUMMIT.lon, SUMMIT.lat, 260, 1000)), ("excavator", SPOTS["cross"])]
        ):
            zp = _ptz(*lonlat, zoom=10.0, at=(959.5, 540.0))
            gu, gv = _ground_uv(*lonlat, zp)
            obj = {"class": cls, "bbox": [gu - 0.5, gv - 1, gu + 0.5, gv], "track_id": f"speck{i}"}
            specks += _post(client, s.camera_id, zp, [obj], t0() + timedelta(seconds=1 + i))
        for d in specks:
            assert d["status"] == "located" and d["plausibility"] == "too_small", d
            assert d["physics"]["width_m"] < 0.2 and " m wide, " in d["physics"]["reason"]
        assert specks[1]["relation"] == "cross_border"
        if gate:
            assert _alarms(client) == []
            assert all(d["alarm_id"] is None for d in (m, b, *specks))
        else:  # the gate alone stopped them: the moth and the cross-border speck alarm
            assert m["alarm_id"] is not None and specks[1]["alarm_id"] is not None
            assert b["alarm_id"] is None and specks[0]["alarm_id"] is None
            assert len(_alarms(client)) == 2
