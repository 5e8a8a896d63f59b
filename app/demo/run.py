"""`pitwatch demo`: a synthetic site on SQLite, the server, and the camera simulator."""

from __future__ import annotations

import contextlib
import functools
import json
import os
import secrets
import shutil
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx

from app.config import Settings

USERS = (("admin", "admin"), ("supervisor", "supervisor"))
KEY_NAMES = ("demo-setup", "demo-simulator")
DEMO_TIMEZONE = "Asia/Shanghai"  # the demo site's (Jiangxi-style) zone


def credentials(demo_dir: Path) -> dict[str, str]:
    """The demo users' passwords: made once, kept (owner-only) in the demo folder."""
    p = demo_dir / "credentials.json"
    if p.exists():
        return json.loads(p.read_text())  # type: ignore[no-any-return]
    creds = {u: secrets.token_urlsafe(9) for u, _ in USERS}
    p.write_text(json.dumps(creds))
    os.chmod(p, 0o600)
    return creds


def prepare_database(url: str, creds: dict[str, str]) -> tuple[str, str]:
    """Migrate; make the demo users; fresh setup (admin) and simulator (ingest) keys, the
    previous run's keys revoked. Returns the two keys."""
    from sqlalchemy import select

    from app.db.engine import make_engine, make_session_factory
    from app.db.migrate import upgrade
    from app.db.models import ApiKey, User
    from app.services.auth import create_api_key, create_user, revoke_api_key

    upgrade(url)
    engine = make_engine(url)
    with make_session_factory(engine)() as s:
        for name, role in USERS:
            if s.scalar(select(User).where(User.username == name)) is None:
                create_user(s, name, role, creds[name], "demo")
        for old in s.scalars(select(ApiKey).where(ApiKey.name.in_(KEY_NAMES))):
            if old.revoked_at is None:
                revoke_api_key(s, old.id, "demo")
        _, admin_key = create_api_key(s, KEY_NAMES[0], ["admin"], "demo")
        _, ingest_key = create_api_key(s, KEY_NAMES[1], ["ingest"], "demo")
        s.commit()
    engine.dispose()
    return admin_key, ingest_key


def wait_up(base: str, server: threading.Thread, timeout_s: float = 30.0) -> None:
    """Until the server answers its health check (an error if its thread ends first)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if not server.is_alive():
            raise RuntimeError(f"the server could not start on {base} (is the port in use?)")
        try:
            if httpx.get(f"{base}/api/v1/health", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"the server at {base} did not come up")


def demo_settings(
    demo_dir: Path, url: str, host: str, port: int, check_every_s: float = 60.0
) -> Settings:
    """The demo server's settings: the environment's, with the demo's own defaults."""
    # the demo site is in Jiangxi: its times in China Standard Time unless the variable says
    # otherwise (set empty: each browser's own zone)
    return Settings(
        site_timezone=os.environ.get("PITWATCH_SITE_TIMEZONE", DEMO_TIMEZONE),
        data_dir=demo_dir,
        database_url=url,
        host=host,
        port=port,
        public_url=f"http://{host}:{port}",
        # frames every few seconds from two cameras: keep ten minutes of them, not a day
        frame_ttl_s=600,
        # check the cameras every minute, so a drift shows within a few minutes
        check_every_s=check_every_s,
    )


def run_demo(
    data_dir: Path,
    host: str = "127.0.0.1",
    port: int = 8000,
    reset: bool = False,
    speed: float = 1.0,
    interval_s: float = 2.0,
    duration_s: float | None = None,
    drift: tuple[float, float, float] = (0.0, 0.0, 0.0),
    drift_after_s: float = 300.0,
    check_every_s: float = 60.0,
    stale_dem: bool = False,
) -> int:
    """Build or reuse the demo site, serve it and run the simulator until Ctrl-C (its
    towers' PTZ heads served and read over ONVIF; `drift`: the heads knocked off by that
    many degrees after `drift_after_s` of script time). The cameras see the site as its
    newest survey shows it; their DEM is last year's, with the survey as a patch flown
    three days ago, or (`stale_dem`) without it."""
    import uvicorn

    from app.demo.distractors import script
    from app.demo.render import world_for
    from app.demo.scenario import CAMERAS
    from app.demo.simulator import CommandedHead, Simulator
    from app.demo.site import ensure_site
    from app.demo.streams import StreamServer, start_streams
    from app.demo.towers import Tower, start_towers
    from app.detect.control import Channel, Controller
    from app.detect.uplink import Uplink
    from app.main import create_app

    demo_dir = data_dir.resolve()
    if reset and demo_dir.exists():
        shutil.rmtree(demo_dir)
    demo_dir.mkdir(parents=True, exist_ok=True)
    url = f"sqlite:///{demo_dir / 'pitwatch-demo.db'}"
    base = f"http://{host}:{port}"
    creds = credentials(demo_dir)
    admin_key, ingest_key = prepare_database(url, creds)
    settings = demo_settings(demo_dir, url, host, port, check_every_s)
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(settings),
            host=host,
            port=port,
            log_level="warning",
            timeout_graceful_shutdown=3,  # live video and event streams never end
        )
    )
    thread = threading.Thread(target=server.run, name="pitwatch-server", daemon=True)
    thread.start()
    stop = threading.Event()
    uplink = None
    controls: list[Controller] = []
    streams: list[StreamServer] = []
    towers: list[Tower] = []
    try:
        wait_up(base, thread)
        world = world_for(dug=True)
        survey_at = None if stale_dem else datetime.now(UTC) - timedelta(days=3)
        with httpx.Client(
            base_url=base, headers={"Authorization": f"Bearer {admin_key}"}, timeout=60
        ) as c:
            ids = ensure_site(c, world, survey_at, log=lambda m: print(m, flush=True))
            # the patrols as stored (edited on the dashboard in an earlier run, perhaps)
            stored = [c.get(f"/api/v1/cameras/{cid}/patrol").json() for cid in ids.camera_ids]
        terrain = (
            "stale DEM: the cameras cast on last year's terrain (no survey patch)"
            if stale_dem
            else "the newest survey (Beiling's deep bench) is a patch of the cameras' DEM"
        )
        print(
            f"\nPitWatch demo: open {base}/\n"
            f"  sign in as supervisor / {creds['supervisor']}   (or admin / {creds['admin']})\n"
            f"  data: {demo_dir}   (pitwatch demo --reset starts over)\n"
            "  two tower cameras send frames and detections; alarms open within a minute or two\n"
            f"  {terrain}\n"
            "  Ctrl-C stops everything\n",
            flush=True,
        )
        towers = start_towers(CAMERAS)
        print(
            "  tower heads (ONVIF PTZ): " + ", ".join(t.server.url for t in towers),
            flush=True,
        )
        if any(drift):
            print(f"  the heads drift by {drift}° after {drift_after_s:g} s", flush=True)
        uplink = Uplink(base, ingest_key, demo_dir / "uplink-queue")
        sim = Simulator(
            world,
            ids.camera_ids,
            uplink,
            interval_s=interval_s,
            speed=speed,
            towers=towers,
            drift=drift,
            drift_after_s=drift_after_s,
            # birds, a person, rain, a car, cloud shadows, headlights: posted as a naive NVR
            # reports them, shown greyed as implausible, no alarm (issue 21)
            distractors=script(),
        )
        for k, patrol in enumerate(stored):
            sim.set_patrol(k, patrol)
        # each tower obeys the server's "look there" moves and patrol edits through the
        # same command channel as `pitwatch detect --onvif` (its patrol on script time)
        controls = [
            Controller(
                Channel(base, ingest_key, cid),
                CommandedHead(sim, k),
                run_patrol=False,
                on_patrol=functools.partial(sim.set_patrol, k),
            ).start()
            for k, cid in enumerate(ids.camera_ids)
        ]
        # each tower's picture as a live MJPEG stream on loopback (rendered only while the
        # server relays it to a viewer), set as the camera's live source
        streams = start_streams([functools.partial(sim.live_frame, k) for k in range(len(towers))])
        with httpx.Client(
            base_url=base, headers={"Authorization": f"Bearer {admin_key}"}, timeout=60
        ) as c:
            for cid, stream in zip(ids.camera_ids, streams, strict=True):
                c.put(f"/api/v1/cameras/{cid}", json={"live_url": stream.url}).raise_for_status()
        print("  live video (MJPEG): " + ", ".join(s.url for s in streams), flush=True)
        if duration_s is not None:
            threading.Timer(duration_s, stop.set).start()
        sim.run(stop)
    except KeyboardInterrupt:
        print("\nstopping…", flush=True)
    finally:
        stop.set()
        for ctl in controls:
            ctl.stop()
        if streams:  # the next run serves its streams on other ports: forget these
            with (
                contextlib.suppress(httpx.HTTPError),
                httpx.Client(
                    base_url=base, headers={"Authorization": f"Bearer {admin_key}"}, timeout=5
                ) as c,
            ):
                for cid in ids.camera_ids:
                    c.put(f"/api/v1/cameras/{cid}", json={"live_url": None})
        for stream in streams:
            stream.stop()
        if uplink:
            uplink.close()
        for t in towers:
            t.close()
        server.should_exit = True
        thread.join(timeout=15)
    return 0
