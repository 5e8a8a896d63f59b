"""The demo's distractors (issue 21 §3): drawn where their truth says (checked against an
independent projection: pyproj to Earth-centred coordinates, our own camera rotation and
cv2.projectPoints), deterministic for a seed, and in a short scripted run of the demo the
distractor boxes a naive NVR posts as excavators raise no alarm while the real machines'
excursions do (and without the physics gate the same run raises false alarms)."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from pyproj import Transformer
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from app.db.detection_models import Track
from app.db.migrate import upgrade
from app.demo.distractors import KINDS, MAX_POSTED, Distractor, script
from app.demo.render import World, camera_height, world_for
from app.demo.scenario import CAMERAS, CENTRE_LONLAT, machines
from app.demo.simulator import SimCamera, Simulator, render_with
from app.demo.site import ensure_site
from app.demo.terrain import CRS
from app.main import create_app
from tests.conftest import ADMIN, make_settings

MINUTES = 4.0  # the shadow sweeps the pit, the person walks; EX-1 and EX-2 go out of bounds
INTERVAL_S = 2.0
_TO_UTM = Transformer.from_crs("EPSG:4326", CRS, always_xy=True)
_UTM_TO_ECEF = Transformer.from_crs(CRS, "EPSG:4978", always_xy=True)


@pytest.fixture(scope="module")
def world() -> World:
    """The demo world the live demo renders (the newest survey)."""
    return world_for(dug=True)


def _reference_uv(
    spec: Any, pan: float, tilt: float, zoom: float, e: float, n: float, h: float, cam_h: float
) -> np.ndarray:
    """Pixel of a place (local grid metres, height) seen from a camera, computed without
    app/geo: grid → ECEF with pyproj, ECEF → ENU at the camera, pan/tilt rotation, pinhole
    through cv2.projectPoints (no refraction or curvature: the places are near)."""
    cx, cy = _TO_UTM.transform(*CENTRE_LONLAT)
    p_cam = np.array(_UTM_TO_ECEF.transform(cx + spec.e, cy + spec.n, cam_h))
    p_obj = np.array(_UTM_TO_ECEF.transform(cx + e, cy + n, h))
    lon, lat = np.radians(
        Transformer.from_crs(CRS, "EPSG:4326", always_xy=True).transform(cx + spec.e, cy + spec.n)
    )
    east = np.array([-math.sin(lon), math.cos(lon), 0.0])
    north = np.array(
        [-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)]
    )
    up = np.cross(east, north)
    d = p_obj - p_cam
    enu = np.array([d @ east, d @ north, d @ up])
    az, el = math.radians(pan), math.radians(tilt)
    fwd = np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])
    right = np.array([math.cos(az), -math.sin(az), 0.0])
    rot = np.vstack([right, np.cross(fwd, right), fwd])
    rvec, _ = cv2.Rodrigues(rot)
    f = spec.fx1 * zoom
    k = np.array([[f, 0, (spec.width - 1) / 2], [0, f, (spec.height - 1) / 2], [0, 0, 1.0]])
    uv, _ = cv2.projectPoints(enu.reshape(1, 1, 3), rvec, np.zeros(3), k, np.zeros(5))
    return uv.reshape(2)


_CAMS: dict[int, SimCamera] = {}  # their rendered terrain cached across the tests


def _frames(world: World, cam: int, t: float, items: list[Distractor]):  # type: ignore[no-untyped-def]
    """Camera `cam`'s picture at `t` without and with the distractors, and those shown."""
    sc = _CAMS.setdefault(cam, SimCamera(CAMERAS[cam], cam))
    plain, *_ = render_with(world, sc, machines(), t, [])
    img, v, _, shown, moving = render_with(world, sc, machines(), t, items)
    assert not moving
    return plain, img, v, shown


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 8


def _inside(mask: np.ndarray, box: tuple[float, ...], grow: float = 0.0) -> np.ndarray:
    x1, y1, x2, y2 = box
    m = np.zeros(mask.shape[:2], bool)
    r0, c0 = max(int(y1 - grow), 0), max(int(x1 - grow), 0)
    m[r0 : int(y2 + grow) + 1, c0 : int(x2 + grow) + 1] = True
    return m


def test_a_bird_is_drawn_where_it_flies(world: World) -> None:
    """Tower A's bird: the box is centred on its true place as projected independently,
    it is about its wingspan at its range, and only pixels in its box changed."""
    bird = next(d for d in script() if d.cls == "bird" and d.camera == 0)
    t = bird.start_s + 7.0
    plain, img, _, shown = _frames(world, 0, t, [bird])
    (s,) = shown
    _, e, n, _ = bird.state(t)  # type: ignore[misc]
    spec, p = CAMERAS[0], CAMERAS[0].presets[0]
    h = camera_height(world, spec)
    uv = _reference_uv(spec, p.pan, p.tilt, p.zoom, e, n, h + bird.above_m, h)
    x1, y1, x2, y2 = s.bbox
    assert (x1 + x2) / 2 == pytest.approx(uv[0], abs=2.0)
    assert (y1 + y2) / 2 == pytest.approx(uv[1], abs=2.0)
    rng = math.hypot(e - spec.e, n - spec.n)
    assert x2 - x1 == pytest.approx(bird.size[0] * spec.fx1 * p.zoom / rng, rel=0.25)
    diff = _changed(plain, img)
    assert diff[_inside(diff, s.bbox)].sum() >= 10
    assert not diff[~_inside(diff, s.bbox, grow=2)].any()
    assert s.cls == "bird" and s.lonlat is not None


def test_a_person_stands_on_the_ground_at_their_size(world: World) -> None:
    """The walking person: the box's bottom centre is the feet's independent projection,
    its height 1.7 m at their range, and the person moves 1.4 m/s along the path."""
    person = next(d for d in script() if d.cls == "person")
    t = person.start_s + 20.0
    plain, img, _, (s,) = _frames(world, 0, t, [person])
    _, e, n, _ = person.state(t)  # type: ignore[misc]
    _, e2, n2, _ = person.state(t + 10.0)  # type: ignore[misc]
    assert math.hypot(e2 - e, n2 - n) == pytest.approx(14.0, rel=0.01)
    spec, p = CAMERAS[0], CAMERAS[0].presets[0]
    uv = _reference_uv(
        spec, p.pan, p.tilt, p.zoom, e, n, world.ground(e, n), camera_height(world, spec)
    )
    x1, y1, x2, y2 = s.bbox
    assert (x1 + x2) / 2 == pytest.approx(uv[0], abs=2.0)
    assert y2 == pytest.approx(uv[1], abs=2.0)
    rng = math.hypot(e - spec.e, n - spec.n)
    assert y2 - y1 == pytest.approx(1.7 * spec.fx1 * p.zoom / rng, rel=0.2)
    assert _changed(plain, img)[_inside(plain[..., 0], s.bbox)].any()


def test_a_lens_droplet_is_a_huge_blur_where_it_slides(world: World) -> None:
    drop = next(d for d in script() if d.cls == "droplet" and d.camera == 0)
    t = drop.start_s + 30.0
    plain, img, _, (s,) = _frames(world, 0, t, [drop])
    _, u, vv, _ = drop.state(t)  # type: ignore[misc]
    x1, y1, x2, y2 = s.bbox
    assert ((x1 + x2) / 2, (y1 + y2) / 2) == pytest.approx((u, vv), abs=1.0)
    assert x2 - x1 >= 150 and s.lonlat is None
    diff = _changed(plain, img)
    assert diff[int(vv) - 20 : int(vv) + 20, int(u) - 20 : int(u) + 20].mean() > 0.3
    assert not diff[~_inside(diff, s.bbox, grow=1)].any()


def test_every_kind_shows_with_its_truth_and_a_machine_class(world: World) -> None:
    """Each distractor shows in its window, as what it is, reported as a mining class."""
    seen = set()
    for d in script():
        cams = [d.camera] if d.camera is not None else [0, 1]
        shown = []
        for t in np.arange(d.start_s + 1.0, d.start_s + d.duration_s, 4.0):
            for c in cams:
                if SimCamera(CAMERAS[c], c).moving(float(t)) is None:
                    shown += _frames(world, c, float(t), [d])[3]
            if shown:
                break
        assert shown, d
        assert {s.cls for s in shown} == {d.cls}
        assert all(s.reported in ("excavator", "truck") for s in shown)
        assert all(0.5 <= s.confidence <= 0.7 for s in shown)
        seen.add(d.cls)
    assert seen == set(KINDS)


def test_the_script_and_its_frames_are_deterministic(world: World) -> None:
    assert script(7) == script(7) and script(7) != script(8)
    items = script(7)
    t = next(d for d in items if d.cls == "rain").start_s + 5.0
    a = _frames(world, 0, t, items)
    b = _frames(world, 0, t, script(7))
    assert np.array_equal(a[1], b[1]) and a[3] == b[3]
    assert not np.array_equal(a[0], a[1])  # the rain and the droplet are drawn


class Direct:
    """The simulator's uplink posting to the in-process app; keeps every posted object."""

    def __init__(self, client: TestClient) -> None:
        self.client = client
        self.answers: list[tuple[dict[str, Any], dict[str, Any]]] = []
        self.batches: list[list[str]] = []  # each batch's client track ids

    def send(self, item: Any) -> None:
        """POST one camera's detections."""
        if not item.objects:
            return
        body = {
            "camera_id": item.camera_id,
            "captured_at": item.captured_at,
            "ptz": item.ptz,
            "objects": item.objects,
        }
        r = self.client.post("/api/v1/detections", headers=ADMIN, json=body)
        assert r.status_code == 201, r.text
        self.answers += list(zip(item.objects, r.json()["detections"], strict=True))
        self.batches.append([o["track_id"] for o in item.objects])


def _run(c: TestClient, url: str) -> tuple[Simulator, Direct, dict[str, set[str]]]:
    """MINUTES of the demo script with its distractors; alarm kinds per client track."""
    world = world_for(dug=True)
    t0 = datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=MINUTES + 1)
    c.headers.update(ADMIN)
    ids = ensure_site(c, world, t0 - timedelta(days=3))
    up = Direct(c)
    sim = Simulator(world, ids.camera_ids, up, interval_s=INTERVAL_S, distractors=script())  # type: ignore[arg-type]
    for k in range(int(MINUTES * 60 / INTERVAL_S)):
        sim.tick(k * INTERVAL_S, t0 + timedelta(seconds=k * INTERVAL_S))
    r = c.get("/api/v1/alarms", params={"limit": 500})
    assert r.status_code == 200, r.text
    engine = create_engine(url)
    with Session(engine) as s:
        names = {t.id: t.client_track_id for t in s.scalars(select(Track))}
    engine.dispose()
    kinds: dict[str, set[str]] = {}
    for a in r.json()["items"]:
        if a.get("track_id") is not None:
            kinds.setdefault(str(names[a["track_id"]]), set()).add(a["kind"])
    return sim, up, kinds


def test_distractors_raise_no_alarm_while_the_excursions_do(
    client: TestClient, db_url: str
) -> None:
    sim, up, kinds = _run(client, db_url)
    fake = [(o, d) for o, d in up.answers if o["track_id"] in sim.truth]
    # they were posted as machines, located where a machine would be out of bounds ...
    assert {sim.truth[o["track_id"]] for o, _ in fake} >= {"shadow", "person", "car"}
    assert all(o["class"] == "excavator" for o, _ in fake if sim.truth[o["track_id"]] != "bird")
    outside = [d for _, d in fake if d["relation"] in ("cross_border", "illegal_mining")]
    assert len(outside) >= 50
    # ... judged implausible ...
    assert sum(d["plausibility"] != "plausible" for _, d in fake) >= 0.8 * len(fake)
    # ... and raised no alarm, while the real excursions did
    assert not set(kinds) & set(sim.truth), kinds
    assert "near_boundary" in kinds.get("EX-1", set()) or "cross_border" in kinds.get("EX-1", set())
    assert "expired_licence" in kinds.get("EX-2", set()), kinds
    assert "BD-1" not in kinds
    # the demo stays readable: at most MAX_POSTED distractor boxes a frame
    most = max(sum(t in sim.truth for t in b) for b in up.batches)
    assert 1 <= most <= MAX_POSTED == 3


def test_without_the_gate_the_same_distractors_raise_false_alarms(tmp_path: Path) -> None:
    """The control: the run above with PITWATCH_PHYSICS_GATE=false opens alarms on
    distractor tracks (so the gate is what keeps them out)."""
    url = f"sqlite:///{tmp_path / 'nogate.db'}"
    upgrade(url)
    with TestClient(create_app(make_settings(url, tmp_path, physics_gate=False))) as c:
        sim, _, kinds = _run(c, url)
    assert set(kinds) & set(sim.truth), kinds
    assert "expired_licence" in kinds.get("EX-2", set())
