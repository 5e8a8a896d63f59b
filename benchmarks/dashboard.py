"""Dashboard load time with 500 mines, 20 cameras and 5000 alarms (real server, Chromium).

Run: python3 benchmarks/dashboard.py [--runs 5]

Prints the time from navigation to the map and the alarm list being drawn
(`body[data-ready]`), signed in already, median of the runs. Baseline, same run: navigation
to a static page of the same server (the vendored Leaflet licence).
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.db.alarm_models import Alarm
from app.db.detection_models import Track
from app.db.engine import make_engine, make_session_factory
from app.db.migrate import upgrade
from tests.conftest import ADMIN, DEMS
from tests.servers import running_server, server_env

PASSWORD = "a long enough password"


def seed(c: httpx.Client, url: str) -> None:
    """500 mines (one import), 20 cameras, 5000 alarms (direct rows)."""
    with open(DEMS / "aletsch_aster_25m_epsg21781.tif", "rb") as f:
        dem = c.post(
            "/api/v1/dems",
            headers=ADMIN,
            data={"name": "aletsch", "nodata": "0"},
            files={"file": ("a.tif", f)},
        ).json()
    rng = random.Random(1)
    feats = []
    for i in range(500):
        lon, lat = 7.95 + rng.random() * 0.2, 46.38 + rng.random() * 0.12
        d = 0.002
        ring = [[lon, lat], [lon + d, lat], [lon + d, lat + d], [lon, lat + d], [lon, lat]]
        feats.append(
            {
                "type": "Feature",
                "properties": {"name": f"Mine {i}", "licence_no": f"B-{i}"},
                "geometry": {"type": "Polygon", "coordinates": [ring]},
            }
        )
    r = c.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        files={"file": ("m.geojson", json.dumps({"type": "FeatureCollection", "features": feats}))},
    )
    assert r.status_code == 201, r.text
    for k in range(20):
        r = c.post(
            "/api/v1/cameras",
            headers=ADMIN,
            json={
                "name": f"Camera {k}",
                "latitude": 46.40 + 0.004 * k,
                "longitude": 8.00 + 0.004 * k,
                "mast_height_m": 30,
                "image_width": 1920,
                "image_height": 1080,
                "dem_id": dem["id"],
                "mine_ids": [1 + k],
            },
        )
        assert r.status_code == 201, r.text
    r = c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": "bench", "role": "supervisor", "password": PASSWORD},
    )
    assert r.status_code == 201
    factory = make_session_factory(make_engine(url))
    now = datetime.now(UTC)
    with factory() as s:
        tracks = [
            Track(
                camera_id=k + 1,
                cls="excavator",
                first_seen_at=now,
                last_seen_at=now,
                detection_count=1,
                streak_count=0,
            )
            for k in range(20)
        ]
        s.add_all(tracks)
        s.flush()
        kinds = [
            "cross_border",
            "illegal_mining",
            "expired_licence",
            "restricted_zone",
            "near_boundary",
        ]
        for i in range(5000):
            t = now - timedelta(minutes=i)
            s.add(
                Alarm(
                    kind=kinds[i % 5],
                    status=("open", "acknowledged", "resolved")[i % 3],
                    mine_id=1 + i % 500,
                    camera_id=1 + i % 20,
                    track_id=tracks[i % 20].id,
                    opened_at=t,
                    last_seen_at=t,
                    detection_count=3,
                    latitude=46.38 + rng.random() * 0.12,
                    longitude=7.95 + rng.random() * 0.2,
                )
            )
        s.commit()


def main() -> None:
    """Seed, then time page loads."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if not chromium:
        sys.exit("needs chromium: apt-get install -y chromium")
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        url = f"sqlite:///{tmp / 'dash.db'}"
        upgrade(url)
        with (
            running_server(server_env(url, tmp)) as base,
            httpx.Client(base_url=base, timeout=120) as c,
        ):
            seed(c, url)
            with sync_playwright() as p:
                b = p.chromium.launch(
                    executable_path=chromium,
                    headless=True,
                    args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"],
                )
                ctx = b.new_context(viewport={"width": 1600, "height": 900})
                r = ctx.request.post(
                    f"{base}/api/v1/auth/login", data={"username": "bench", "password": PASSWORD}
                )
                assert r.ok, r.text()
                page = ctx.new_page()
                page.goto(f"{base}/")  # warm caches once
                page.wait_for_selector("body[data-ready='1']", timeout=60000)
                loads, statics = [], []
                for _ in range(args.runs):
                    t = time.perf_counter()
                    page.goto(f"{base}/")
                    page.wait_for_selector("body[data-ready='1']", timeout=60000)
                    loads.append(time.perf_counter() - t)
                    t = time.perf_counter()
                    page.goto(f"{base}/static/vendor/leaflet/leaflet.css")
                    statics.append(time.perf_counter() - t)
                page.goto(f"{base}/")
                page.wait_for_selector("body[data-ready='1']", timeout=60000)
                drawn = page.locator(".leaflet-overlay-pane path").count()
                rows = page.locator("#alarm-table tr[data-alarm]").count()
                b.close()
    med, base_med = statistics.median(loads), statistics.median(statics)
    print(f"500 mines, 20 cameras, 5000 alarms; {drawn} map paths drawn, {rows} alarm rows listed")
    print(
        f"navigation → map and alarm list drawn: median {med:.2f} s, max {max(loads):.2f} s "
        f"({args.runs} runs)"
    )
    print(f"baseline, a static page: median {base_med * 1000:.0f} ms (ratio {med / base_med:.0f}x)")


if __name__ == "__main__":
    main()
