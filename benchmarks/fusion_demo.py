"""The demo's second pass, measured (issue 19): position error of the machine on Beiling's
new deep bench (EX-3, under the licence floor) against the scenario's truth, one camera on
the stale DEM against both towers' rays fused; the below_floor alarms it raises (and
whether a machine both towers see raises one alarm, not one per camera); the excavated
volume the server reports against the volume the scenario dug.

The demo site (the same set-up and simulator as `pitwatch demo`) runs through the real
ingest path in process (FastAPI TestClient on a fresh SQLite database), for `--minutes` of
capture time at the demo's frame interval, as fast as the machine allows (pictures not
uploaded), twice per run:

- stale: the cameras' DEM is last year's and the newest survey is not given to the server
  (`pitwatch demo --stale-dem`): the baseline, one camera's terrain hit, lands short;
- surveyed: the survey is a patch of the DEM flown three days before (`pitwatch demo`).

Errors are horizontal, in metres, against where the machine truly stood at the capture
time (app/demo/truth.py), converted with pyproj here. Printed per run and, over the runs,
the median and range of each figure.

Run: python3 benchmarks/fusion_demo.py [--minutes 10] [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from collections import Counter, defaultdict
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from fastapi.testclient import TestClient
from pyproj import Transformer
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from app.config import Settings
from app.db.alarm_models import Alarm
from app.db.detection_models import Detection, SiteTrackPoint, Track
from app.db.migrate import upgrade
from app.demo.render import World, world_for
from app.demo.scenario import CAMERAS, ELEVATIONS, MINES, machines
from app.demo.simulator import Simulator
from app.demo.site import ensure_site
from app.demo.terrain import CRS
from app.demo.truth import machine_truth, volume_truth
from app.main import create_app

KEY = "fusion-demo-bench-admin-key-0123456789"
BENCH_MACHINE = "EX-3"
BENCH_MINE = "Beiling sand pit"
_TO_GRID = Transformer.from_crs("EPSG:4326", CRS, always_xy=True)


class Direct:
    """The simulator's uplink, posting detections straight to the in-process app; each box
    edge moved by Gaussian noise of `noise_px` (a detector's box is not exact)."""

    def __init__(self, client: TestClient, noise_px: float = 0.0, seed: int = 0) -> None:
        self.client = client
        self.noise_px = noise_px
        self.rng = np.random.default_rng(seed)

    def send(self, item: Any) -> None:
        """POST the item's detections (no picture)."""
        if not item.objects:
            return
        spec = CAMERAS[0]  # both towers' pictures are 1280 x 720
        objects = []
        for o in item.objects:
            x1, y1, x2, y2 = np.asarray(o["bbox"]) + self.rng.normal(0, self.noise_px, 4)
            x1, x2 = np.clip([x1, x2], -0.5, spec.width - 0.5)
            y1, y2 = np.clip([y1, y2], -0.5, spec.height - 0.5)
            if x2 - x1 >= 1 and y2 - y1 >= 1:
                objects.append({**o, "bbox": [round(float(v), 2) for v in (x1, y1, x2, y2)]})
        body = {
            "camera_id": item.camera_id,
            "captured_at": item.captured_at,
            "ptz": item.ptz,
            "objects": objects,
        }
        r = self.client.post("/api/v1/detections", json=body)
        if r.status_code >= 300:
            raise RuntimeError(f"POST /detections: {r.status_code} {r.text[:300]}")


def _err(world: World, t0: datetime, name: str, at: datetime, lon: float, lat: float) -> float:
    """Horizontal distance (m) from a reported place to where `name` truly was at `at`."""
    truth = machine_truth(world, FLEET, (at - t0).total_seconds())[name]
    x, y = _TO_GRID.transform(lon, lat)
    tx, ty = _TO_GRID.transform(truth.lon, truth.lat)
    return float(np.hypot(x - tx, y - ty))


FLEET = machines()


def scenario(
    world: World,
    minutes: float,
    stale: bool,
    interval_s: float = 2.0,
    noise_px: float = 0.0,
    seed: int = 0,
) -> dict[str, Any]:
    """Run the demo site for `minutes` of capture time; what it measured."""
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/fusion.db"
        upgrade(url)
        settings = Settings(
            data_dir=Path(tmp), database_url=url, bootstrap_admin_key=KEY, run_worker=False
        )  # type: ignore[call-arg]
        t0 = datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=minutes + 1)
        with TestClient(create_app(settings), raise_server_exceptions=False) as c:
            c.headers["Authorization"] = f"Bearer {KEY}"
            ids = ensure_site(c, world, None if stale else t0 - timedelta(days=3))
            sim = Simulator(world, ids.camera_ids, Direct(c, noise_px, seed), interval_s=interval_s)  # type: ignore[arg-type]
            for k in range(int(minutes * 60 / interval_s)):
                sim.tick(k * interval_s, t0 + timedelta(seconds=k * interval_s))
            mine_id = ids.mine_ids[[m["name"] for m in MINES].index(BENCH_MINE)]
            vol = c.get(f"/api/v1/mines/{mine_id}/volumes")
            volumes = vol.json() if vol.status_code == 200 else {"status": vol.status_code}
        engine = create_engine(url)
        with Session(engine) as s:
            out = _measure(s, world, t0, ids.camera_ids)
        engine.dispose()
    out["volumes"] = volumes
    out["survey_id"] = ids.survey_id
    out["notes"] = ids.notes
    return out


def _measure(s: Session, world: World, t0: datetime, camera_ids: list[int]) -> dict[str, Any]:
    """Errors, alarms and site tracks from the database after a run."""
    name_of = {cid: spec.name for cid, spec in zip(camera_ids, CAMERAS, strict=True)}
    tracks = {t.id: t for t in s.scalars(select(Track))}
    dets = [
        d
        for d in s.scalars(select(Detection).where(Detection.latitude.is_not(None)))
        if d.track_id in tracks and tracks[d.track_id].client_track_id == BENCH_MACHINE
    ]
    single: dict[str, list[float]] = defaultdict(list)
    ranges: dict[str, list[float]] = defaultdict(list)
    for d in dets:
        own = d.single_position if d.position_source == "fused" else None
        lon, lat = (own["longitude"], own["latitude"]) if own else (d.longitude, d.latitude)
        single[name_of[d.camera_id]].append(_err(world, t0, BENCH_MACHINE, d.captured_at, lon, lat))
        spec = CAMERAS[camera_ids.index(d.camera_id)]
        truth = machine_truth(world, FLEET, (d.captured_at - t0).total_seconds())[BENCH_MACHINE]
        ranges[name_of[d.camera_id]].append(float(np.hypot(truth.e - spec.e, truth.n - spec.n)))
    site_ids = {d.site_track_id for d in dets if d.site_track_id is not None}
    points = list(
        s.scalars(
            select(SiteTrackPoint).where(
                SiteTrackPoint.site_track_id.in_(site_ids), SiteTrackPoint.source == "fused"
            )
        )
    )
    fused = [_err(world, t0, BENCH_MACHINE, p.captured_at, p.longitude, p.latitude) for p in points]
    truth_h = [
        machine_truth(world, FLEET, (p.captured_at - t0).total_seconds())[BENCH_MACHINE].height_m
        for p in points
    ]
    dz = [p.height_m - h for p, h in zip(points, truth_h, strict=True) if p.height_m is not None]
    alarms = list(s.scalars(select(Alarm).where(Alarm.track_id.is_not(None))))
    per_machine: dict[str, Counter[str]] = defaultdict(Counter)
    per_camera: dict[tuple[str, str], set[int]] = defaultdict(set)
    for a in alarms:
        m = tracks[a.track_id].client_track_id if a.track_id in tracks else None
        per_machine[str(m)][a.kind] += 1
        per_camera[(str(m), a.kind)].add(a.camera_id)
    bench_alarms = [
        a for a in alarms if a.kind == "below_floor" and a.track_id in {d.track_id for d in dets}
    ]
    by_site = Counter(f"{a.site_track_id}:{a.kind}" for a in alarms if a.site_track_id in site_ids)
    return {
        "single": {k: _stats(v) for k, v in sorted(single.items())},
        # the true horizontal range from each camera to the machine
        "range_m": {k: round(statistics.median(v)) for k, v in sorted(ranges.items())},
        "fused": _stats(fused),
        "fused_height_err_m": _stats([abs(x) for x in dz]),
        "fused_angle_deg": _stats([p.intersection_angle_deg or 0.0 for p in points]),
        "fused_sigma_m": _stats([p.sigma_m or 0.0 for p in points]),
        "bench_site_tracks": len(site_ids),
        "below_floor_alarms": sum(a.kind == "below_floor" for a in alarms),
        "bench_below_floor_alarms": len(bench_alarms),
        "bench_alarm_cameras": sorted({c for a in bench_alarms for c in a.camera_ids or []}),
        "bench_alarms_per_site_track": dict(by_site),
        "alarms_by_machine": {k: dict(v) for k, v in sorted(per_machine.items())},
        # a machine both towers see with one kind's alarms from two cameras: a duplicate
        "duplicates": sorted(f"{m}:{k}" for (m, k), cams in per_camera.items() if len(cams) > 1),
    }


def _stats(v: list[float]) -> dict[str, float] | None:
    """Median, p90 and count of a sample (None when empty)."""
    if not v:
        return None
    return {
        "median": round(float(np.median(v)), 2),
        "p90": round(float(np.percentile(v, 90)), 2),
        "n": len(v),
    }


def volume_errors(world: World, volumes: dict[str, Any]) -> dict[str, Any]:
    """The server's volumes against the scenario's truth, % error per region."""
    mine = next(m for m in MINES if m["name"] == BENCH_MINE)
    floor = ELEVATIONS[BENCH_MINE]["min_elevation_m"]
    truth = volume_truth(world, mine["licensed_area"], float(floor))  # type: ignore[arg-type]
    if "inside" not in volumes:
        return {"truth": truth.__dict__, "server": volumes}
    got = {
        "inside_m3": volumes["inside"]["cut_m3"],
        "outside_m3": volumes["outside"]["cut_m3"],
        "below_floor_m3": (volumes.get("below_floor") or {}).get("cut_m3"),
    }
    err = {
        k: None if got[k] is None else round(100 * (got[k] - v) / v, 2)
        for k, v in truth.__dict__.items()
        if v
    }
    return {
        "truth": {k: round(v) for k, v in truth.__dict__.items()},
        "server": got,
        "err_pct": err,
    }


def _summary(label: str, values: list[float | None], unit: str) -> str:
    """Median and range over runs."""
    xs = [x for x in values if x is not None]
    if not xs:
        return f"{label}: n/a"
    return f"{label}: {statistics.median(xs):.2f} {unit} ({min(xs):.2f}-{max(xs):.2f})"


def main() -> None:
    """Run and print."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--noise-px", type=float, default=1.0, help="box edge noise, 1-sigma px")
    args = ap.parse_args()
    world = world_for(dug=True)
    runs = []
    for i in range(args.runs):
        stale = scenario(world, args.minutes, True, noise_px=args.noise_px, seed=i)
        fresh = scenario(world, args.minutes, False, noise_px=args.noise_px, seed=i)
        fresh["volume_check"] = volume_errors(world, fresh.pop("volumes"))
        stale.pop("volumes")
        print(f"run {i + 1} stale:", json.dumps(stale), flush=True)
        print(f"run {i + 1} surveyed:", json.dumps(fresh), flush=True)
        runs.append((stale, fresh))

    def pick(r: dict[str, Any], *path: str) -> float | None:
        for p in path:
            if r is None:
                return None
            r = r.get(p)  # type: ignore[assignment]
        return r  # type: ignore[return-value]

    print(
        f"\n{args.runs} runs of {args.minutes:g} min, box noise {args.noise_px:g} px, "
        f"machine {BENCH_MACHINE}:"
    )
    for cam in [c.name for c in CAMERAS]:
        print(
            _summary(
                f"  single {cam}, stale DEM, median",
                [pick(s, "single", cam, "median") for s, _ in runs],
                "m",
            )
        )
        print(
            _summary(
                f"  single {cam}, stale DEM, p90",
                [pick(s, "single", cam, "p90") for s, _ in runs],
                "m",
            )
        )
        print(
            _summary(
                f"  single {cam}, surveyed, median",
                [pick(f, "single", cam, "median") for _, f in runs],
                "m",
            )
        )
    for label, key in (("stale DEM", 0), ("surveyed", 1)):
        rs = [r[key] for r in runs]
        print(_summary(f"  fused ({label}) median", [pick(r, "fused", "median") for r in rs], "m"))
        print(_summary(f"  fused ({label}) p90", [pick(r, "fused", "p90") for r in rs], "m"))
        print(
            _summary(
                f"  fused ({label}) |dz| median",
                [pick(r, "fused_height_err_m", "median") for r in rs],
                "m",
            )
        )
        print(
            _summary(
                f"  below_floor alarms for {BENCH_MACHINE} ({label})",
                [r["bench_below_floor_alarms"] for r in rs],
                "",
            )
        )
        print(f"  duplicates per camera ({label}): {[r['duplicates'] for r in rs]}")
    for k in ("inside_m3", "outside_m3", "below_floor_m3"):
        print(
            _summary(
                f"  volume {k} error", [pick(f, "volume_check", "err_pct", k) for _, f in runs], "%"
            )
        )


if __name__ == "__main__":
    main()
