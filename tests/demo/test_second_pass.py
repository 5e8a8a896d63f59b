"""The demo's second pass (issue 19): both towers see excavator EX-3 on Beiling's new deep
bench, under the licence floor, that only the newest survey shows. On the stale DEM each
camera's terrain hit lands tens of metres short; the two towers' rays fused put it within
a few metres; one below_floor alarm (not one per camera); the volumes the server reports
match the volumes dug. The truth is computed here from the scenario's paths and the
GeoTIFFs the server was given (rasterio, pyproj, shapely), not through the server's code."""

from __future__ import annotations

import io
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
import shapely
from fastapi.testclient import TestClient
from pyproj import Geod, Transformer
from shapely.geometry import shape
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm
from app.db.detection_models import Detection, SiteTrackPoint, Track
from app.db.migrate import upgrade
from app.demo.render import World, world_for
from app.demo.scenario import CAMERAS, ELEVATIONS, MINES, machines
from app.demo.simulator import Simulator
from app.demo.site import ensure_site
from app.demo.terrain import CENTRE_LONLAT, CRS
from app.demo.truth import volume_truth
from app.main import create_app
from tests.conftest import ADMIN, make_settings

MINUTES = 5.0  # Tower B looks into the bench twice (its second preset: 45-90 s, 180-225 s)
INTERVAL_S = 2.0
GEOD = Geod(ellps="WGS84")
BEILING = next(m for m in MINES if m["name"] == "Beiling sand pit")


class Direct:
    """The simulator's uplink posting detections to the in-process app (no pictures)."""

    def __init__(self, client: TestClient) -> None:
        self.client = client

    def send(self, item: Any) -> None:
        """POST one camera's detections."""
        if item.objects:
            r = self.client.post(
                "/api/v1/detections",
                headers=ADMIN,
                json={
                    "camera_id": item.camera_id,
                    "captured_at": item.captured_at,
                    "ptz": item.ptz,
                    "objects": item.objects,
                },
            )
            assert r.status_code < 300, r.text


@dataclass
class Run:
    """A run of the demo site: its database, start time, ids and the volumes answer."""

    url: str
    t0: datetime
    camera_ids: list[int]
    volumes: dict[str, Any]


@pytest.fixture(scope="module")
def world() -> World:
    """The second pass's world: the cameras see the newest terrain."""
    return world_for(dug=True)


def _run(world: World, tmp: Path, stale: bool) -> Run:
    url = f"sqlite:///{tmp / 'demo.db'}"
    upgrade(url)
    t0 = datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=MINUTES + 1)
    with TestClient(create_app(make_settings(url, tmp, run_worker=False))) as c:
        c.headers.update(ADMIN)
        ids = ensure_site(c, world, None if stale else t0 - timedelta(days=3))
        assert (ids.survey_id is None) == stale and not ids.notes, ids
        sim = Simulator(world, ids.camera_ids, Direct(c), interval_s=INTERVAL_S)  # type: ignore[arg-type]
        for k in range(int(MINUTES * 60 / INTERVAL_S)):
            sim.tick(k * INTERVAL_S, t0 + timedelta(seconds=k * INTERVAL_S))
        beiling = ids.mine_ids[MINES.index(BEILING)]
        r = c.get(f"/api/v1/mines/{beiling}/volumes")
        volumes = r.json() if r.status_code == 200 else {}
    return Run(url, t0, ids.camera_ids, volumes)


@pytest.fixture(scope="module")
def stale(world: World, tmp_path_factory: pytest.TempPathFactory) -> Run:
    """The site on last year's DEM (`pitwatch demo --stale-dem`)."""
    return _run(world, tmp_path_factory.mktemp("stale"), stale=True)


@pytest.fixture(scope="module")
def surveyed(world: World, tmp_path_factory: pytest.TempPathFactory) -> Run:
    """The site with the newest survey as a patch of the DEM."""
    return _run(world, tmp_path_factory.mktemp("surveyed"), stale=False)


@pytest.fixture
def db(stale: Run) -> Iterator[Session]:
    """The stale run's database."""
    engine = create_engine(stale.url)
    with Session(engine) as s:
        yield s
    engine.dispose()


def _true_lonlat(name: str, run: Run, at: datetime) -> tuple[float, float]:
    """Where a machine was at a capture time: its scripted path, to WGS84 with pyproj."""
    m = next(x for x in machines() if x.name == name)
    e, n = m.at((at - run.t0).total_seconds())
    to_wgs = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)
    cx, cy = Transformer.from_crs("EPSG:4326", CRS, always_xy=True).transform(*CENTRE_LONLAT)
    lon, lat = to_wgs.transform(cx + e, cy + n)
    return float(lon), float(lat)


def _dist(a: tuple[float, float], b: tuple[float, float]) -> float:
    return float(GEOD.inv(a[0], a[1], b[0], b[1])[2])


def _bench(db: Session) -> tuple[list[Detection], list[Track]]:
    tracks = list(db.scalars(select(Track).where(Track.client_track_id == "EX-3")))
    dets = list(
        db.scalars(
            select(Detection).where(
                Detection.track_id.in_([t.id for t in tracks]), Detection.latitude.is_not(None)
            )
        )
    )
    return dets, tracks


def test_the_bench_is_under_the_floor_and_seen_from_both_towers_at_1_to_3_km() -> None:
    """The scenario's geometry: EX-3's floor below Beiling's licence floor, which is below
    all of Beiling's old ground; ranges 1-3 km and a wide intersection angle."""
    base = world_for()
    w = world_for(dug=True)
    floor = ELEVATIONS["Beiling sand pit"]["min_elevation_m"]
    ex3 = next(m for m in machines() if m.name == "EX-3")
    for t in range(0, 240, 10):
        e, n = ex3.at(t)
        assert w.ground(e, n) < floor - 5 < floor < base.ground(e, n)  # type: ignore[operator]
        ra, rb = (math.hypot(e - c.e, n - c.n) for c in CAMERAS)
        assert 1000 <= ra <= 3000 and 1000 <= rb <= 3000, (ra, rb)
        az = [math.degrees(math.atan2(c.e - e, c.n - n)) for c in CAMERAS]
        assert abs((az[0] - az[1] + 180) % 360 - 180) >= 30
    # the old ground inside the licence: above the floor everywhere (sampled on its grid)
    to_grid = Transformer.from_crs("EPSG:4326", CRS, always_xy=True)
    poly = shape(
        {
            "type": "Polygon",
            "coordinates": [
                [to_grid.transform(*p) for p in BEILING["licensed_area"]["coordinates"][0]]
            ],  # type: ignore[index]
        }
    )
    with rasterio.open(io.BytesIO(w.tiff)) as ds:
        z = ds.read(1)
        rows, cols = np.mgrid[0 : ds.height, 0 : ds.width]
        x, y = rasterio.transform.xy(ds.transform, rows.ravel(), cols.ravel())
    inside = shapely.contains_xy(poly, np.asarray(x), np.asarray(y)).reshape(z.shape)
    assert z[inside].min() > floor  # type: ignore[operator]


def test_both_towers_see_the_bench_machine(db: Session, stale: Run) -> None:
    dets, _ = _bench(db)
    per_cam = {cid: sum(d.camera_id == cid for d in dets) for cid in stale.camera_ids}
    assert all(n >= 10 for n in per_cam.values()), per_cam


def test_one_camera_on_the_stale_dem_lands_tens_of_metres_short(db: Session, stale: Run) -> None:
    """The baseline: each tower's own terrain hit (the detection's position when alone, its
    kept single position when fused) against the truth."""
    dets, _ = _bench(db)
    for cid in stale.camera_ids:
        errs = []
        for d in dets:
            if d.camera_id != cid:
                continue
            own = d.single_position or {"longitude": d.longitude, "latitude": d.latitude}
            truth = _true_lonlat("EX-3", stale, d.captured_at)
            errs.append(_dist((own["longitude"], own["latitude"]), truth))
        assert np.median(errs) > 30, (cid, np.median(errs))


def test_the_fused_position_is_within_5_m(db: Session, stale: Run) -> None:
    """Site track points fused from both towers' rays, against the truth, on the stale DEM
    (fusion does not use it)."""
    dets, _ = _bench(db)
    site = {d.site_track_id for d in dets}
    assert len(site) == 1 and None not in site, site  # one machine, one site track
    pts = list(
        db.scalars(
            select(SiteTrackPoint).where(
                SiteTrackPoint.site_track_id.in_(site), SiteTrackPoint.source == "fused"
            )
        )
    )
    assert len(pts) >= 10
    errs = [
        _dist((p.longitude, p.latitude), _true_lonlat("EX-3", stale, p.captured_at)) for p in pts
    ]
    assert np.median(errs) < 5.0, np.median(errs)
    assert all(set(p.camera_ids) == set(stale.camera_ids) for p in pts)
    assert min(p.intersection_angle_deg or 0 for p in pts) >= 30


def _below_floor_alarms(run: Run) -> tuple[list[Alarm], set[int]]:
    engine = create_engine(run.url)
    with Session(engine) as s:
        _, tracks = _bench(s)
        alarms = list(s.scalars(select(Alarm).where(Alarm.kind == "below_floor")))
        s.expunge_all()
    engine.dispose()
    return alarms, {t.id for t in tracks}


def test_below_floor_is_raised_once_for_the_machine_both_towers_see(surveyed: Run) -> None:
    """With the newest survey: one alarm for EX-3 over two of Tower B's patrol rounds
    (while B looks elsewhere, Tower A's own hit on the survey is under the floor too),
    listing both cameras."""
    alarms, tracks = _below_floor_alarms(surveyed)
    assert len(alarms) == 1, [(a.track_id, a.camera_id, a.opened_at) for a in alarms]
    (a,) = alarms
    assert a.track_id in tracks and set(a.camera_ids or []) == set(surveyed.camera_ids)


def test_below_floor_on_the_stale_dem_is_one_episode(stale: Run) -> None:
    alarms, tracks = _below_floor_alarms(stale)
    assert alarms and all(a.track_id in tracks for a in alarms)
    assert len(alarms) == 1, [(a.camera_ids, a.opened_at, a.ended_at, a.end_reason) for a in alarms]


def test_no_machine_has_one_alarm_per_camera(db: Session, stale: Run) -> None:
    """A machine both towers see never has two alarms of one kind open at once (one from
    each camera); every below_floor alarm lists both cameras."""
    names = {t.id: t.client_track_id for t in db.scalars(select(Track))}
    spans: dict[tuple[str, str], list[tuple[datetime, datetime]]] = {}
    for a in db.scalars(select(Alarm).where(Alarm.track_id.is_not(None))):
        end = a.ended_at or a.last_seen_at
        spans.setdefault((str(names.get(a.track_id)), a.kind), []).append((a.opened_at, end))
        if a.kind == "below_floor":
            assert set(a.camera_ids or []) == set(stale.camera_ids), a.camera_ids
    assert ("EX-3", "below_floor") in spans, spans.keys()
    for key, xs in spans.items():
        xs.sort()
        assert all(b[0] >= a[1] for a, b in itertools.pairwise(xs)), (key, xs)


def test_the_volumes_match_what_was_dug(world: World, surveyed: Run) -> None:
    """GET /mines/{id}/volumes against the cut computed here from the two GeoTIFFs the
    server was given (the base DEM and the survey patch), inside Beiling's licence and
    outside it within its cross-border radius, and under its floor."""
    v = surveyed.volumes
    assert v, "GET /mines/{id}/volumes answered an error"
    to_grid = Transformer.from_crs("EPSG:4326", CRS, always_xy=True)
    poly = shape(
        {
            "type": "Polygon",
            "coordinates": [
                [to_grid.transform(*p) for p in BEILING["licensed_area"]["coordinates"][0]]
            ],  # type: ignore[index]
        }
    )
    assert world.survey is not None
    with rasterio.open(io.BytesIO(world.survey)) as ds:
        after = ds.read(1).astype(float)
        rows, cols = np.mgrid[0 : ds.height, 0 : ds.width]
        x, y = (
            np.asarray(a) for a in rasterio.transform.xy(ds.transform, rows.ravel(), cols.ravel())
        )
        cell = abs(ds.transform.a * ds.transform.e)
    with rasterio.open(io.BytesIO(world.tiff)) as ds:
        r, c = rasterio.transform.rowcol(ds.transform, x, y)
        before = ds.read(1).astype(float)[np.asarray(r), np.asarray(c)].reshape(after.shape)
    inside = shapely.contains_xy(poly, x, y).reshape(after.shape)
    near = shapely.contains_xy(poly.buffer(BEILING.get("cross_border_radius_m", 500.0)), x, y)
    near = near.reshape(after.shape) & ~inside
    cut = np.maximum(before - after, 0)
    floor = ELEVATIONS["Beiling sand pit"]["min_elevation_m"]
    below = np.maximum(np.minimum(before, floor) - after, 0)  # type: ignore[call-overload]
    want = {
        "inside": cut[inside].sum() * cell,
        "outside": cut[near].sum() * cell,
        "below_floor": below[inside].sum() * cell,
    }
    assert want["below_floor"] > 50_000 and want["outside"] > 50_000, want
    for k, w in want.items():
        assert v[k]["cut_m3"] == pytest.approx(w, rel=0.05), (k, v[k], w)
    # the scenario's own account agrees with this one
    t = volume_truth(world, BEILING["licensed_area"], floor)  # type: ignore[arg-type]
    assert t.inside_m3 == pytest.approx(want["inside"], rel=1e-6)
    assert t.below_floor_m3 == pytest.approx(want["below_floor"], rel=1e-6)


def test_the_site_uploads_the_survey_and_a_stale_run_removes_it(
    world: World, tmp_path: Path
) -> None:
    """`pitwatch demo` gives the server the survey as a patch flown three days before;
    `--stale-dem` takes it away again (the cameras cast on last year's DEM)."""
    url = f"sqlite:///{tmp_path / 'site.db'}"
    upgrade(url)
    with TestClient(create_app(make_settings(url, tmp_path, run_worker=False))) as c:
        c.headers.update(ADMIN)
        at = datetime(2026, 12, 14, 8, 0, tzinfo=UTC)
        ids = ensure_site(c, world, at)
        (got,) = c.get(f"/api/v1/dems/{ids.dem_id}/surveys").json()["items"]
        assert got["id"] == ids.survey_id and got["surveyed_at"].startswith("2026-12-14T08:00")
        assert ensure_site(c, world, at).survey_id == ids.survey_id  # reused
        beiling = c.get(f"/api/v1/mines/{ids.mine_ids[MINES.index(BEILING)]}").json()
        assert beiling["min_elevation_m"] == 175.0 and beiling["max_elevation_m"] == 240.0
        assert ensure_site(c, world, None).survey_id is None
        assert c.get(f"/api/v1/dems/{ids.dem_id}/surveys").json()["items"] == []
