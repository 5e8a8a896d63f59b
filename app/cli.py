"""The `pitwatch` command line: serve, migrate, users, API keys, intrinsics calibration."""

from __future__ import annotations

import argparse
import getpass
import math
import sys
from collections.abc import Sequence

from app.config import get_settings
from app.errors import ServiceError


def _say(line: str) -> None:
    """One log line on stderr, at once."""
    print(line, file=sys.stderr, flush=True)


def _reachable_url() -> str:
    """The configured database URL, once a server database answers (PITWATCH_DB_WAIT_S)."""
    from app.db.ready import wait_for_database

    url = get_settings().resolved_database_url()
    if not url.startswith("sqlite"):
        wait_for_database(url, get_settings().db_wait_s, _say)
    return url


def _session():  # type: ignore[no-untyped-def]
    """A database session on the configured database (migrated first)."""
    from app.db.engine import make_engine, make_session_factory
    from app.db.migrate import upgrade

    url = _reachable_url()
    upgrade(url)
    return make_session_factory(make_engine(url))()


def cmd_migrate(_: argparse.Namespace) -> int:
    """Apply all migrations."""
    from app.db.migrate import upgrade

    url = _reachable_url()
    upgrade(url)
    print(f"database at {_redact(url)} is at the newest schema")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """Migrate, then run the HTTP server."""
    import uvicorn

    settings = get_settings()
    if args.workers < 1:
        print("error: --workers must be at least 1", file=sys.stderr)
        return 2
    if args.workers > 1 and settings.resolved_database_url().startswith("sqlite"):
        print(
            "error: --workers > 1 needs PostgreSQL (set PITWATCH_DATABASE_URL=postgresql://...):"
            " on SQLite, live events would reach only the process that raised them",
            file=sys.stderr,
        )
        return 2
    cmd_migrate(args)
    host, port = args.host or settings.host, args.port or settings.port
    print(
        f"PitWatch listening on http://{host}:{port}/  (API docs: http://{host}:{port}/docs)",
        flush=True,
    )
    uvicorn.run(
        "app.main:create_app",
        factory=True,
        host=host,
        port=port,
        workers=args.workers,
        log_level=args.log_level,
        # X-Forwarded-For / -Proto only from PITWATCH_TRUSTED_PROXIES; none by default
        proxy_headers=bool(settings.trusted_proxies),
        forwarded_allow_ips=settings.trusted_proxies or None,
        timeout_graceful_shutdown=5,
    )
    return 0


def cmd_create_user(args: argparse.Namespace) -> int:
    """Create a dashboard user."""
    from app.services.auth import create_user

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    elif args.password is not None:
        password = args.password
    else:
        password = getpass.getpass(f"password for {args.name}: ")
        if getpass.getpass("again: ") != password:
            print("passwords differ", file=sys.stderr)
            return 2
    with _session() as s:
        user = create_user(s, args.name, args.role, password, "cli")
        s.commit()
        print(f"user {user.username!r} created with role {user.role} (id {user.id})")
    return 0


def cmd_create_api_key(args: argparse.Namespace) -> int:
    """Create an API key and print it once."""
    from app.services.auth import create_api_key, parse_scopes

    with _session() as s:
        row, key = create_api_key(s, args.name, parse_scopes(args.scopes), "cli")
        s.commit()
    print(f"API key {row.name!r} (id {row.id}, scopes {','.join(row.scopes)}):", file=sys.stderr)
    print(key)
    print("store it now: it is not shown again", file=sys.stderr)
    return 0


def cmd_calibrate_intrinsics(args: argparse.Namespace) -> int:
    """Zhang's method on image files, with a progress bar; writes a JSON result."""
    import json
    from pathlib import Path

    from tqdm import tqdm

    from app.geo.calib_report import intrinsics_report
    from app.geo.errors import GeoError
    from app.geo.patterns import PatternSpec
    from app.geo.zhang import ZhangFlags
    from app.services.intrinsics_fit import Upload, parse_size, run

    cols, rows = parse_size(args.size, "--size")
    spec = PatternSpec(args.pattern, cols, rows, args.spacing_mm, args.marker_mm, args.dictionary)
    flags = ZhangFlags(
        args.fix_aspect_ratio, args.fix_principal_point, args.zero_tangent_dist, args.fix_k3
    )
    paths = [Path(p) for p in args.images]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        print(f"error: no such file: {', '.join(missing)}", file=sys.stderr)
        return 2
    uploads = (Upload(p.name, p.read_bytes()) for p in paths)
    with tqdm(total=len(paths), desc="finding the pattern", unit="image", file=sys.stderr) as bar:
        try:
            res = run(list(uploads), spec, flags, args.outlier_factor, lambda _: bar.update())
        except GeoError as exc:
            print(f"error: {exc.field}: {exc.message}", file=sys.stderr)
            return 2
    summary = res.summary()
    stop = {
        "zoom": args.zoom,
        "fx": res.fx,
        "fy": res.fy,
        "cx": res.cx,
        "cy": res.cy,
        "dist": res.dist,
    }
    text = json.dumps({"result": summary, "stop": stop}, indent=2)
    if args.out:
        Path(args.out).write_text(text + "\n")
    else:
        print(text)
    if args.report:
        Path(args.report).write_bytes(intrinsics_report(res))
    print(
        f"{len(res.views)} views used, {len(res.rejected)} rejected; fx {res.fx:.2f} "
        f"fy {res.fy:.2f} cx {res.cx:.2f} cy {res.cy:.2f}; RMS {res.rms_px:.3f} px",
        file=sys.stderr,
    )
    for r in res.rejected:
        print(f"  rejected {r['name']}: {r['reason']}", file=sys.stderr)
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    """Deliver webhooks until stopped (SIGTERM or Ctrl-C)."""
    import os
    import signal
    import threading

    from app.db.engine import make_engine, make_session_factory
    from app.services import channels, outbox
    from app.services.delivery import from_settings

    settings = get_settings()
    cmd_migrate(args)
    outbox.configure(settings.public_url or f"http://{settings.host}:{settings.port}")
    factory = make_session_factory(make_engine(settings.resolved_database_url()))
    channels.install(factory, settings)
    stop = threading.Event()

    def _stop(*_: object) -> None:
        stop.set()
        outbox.WAKE.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    name = args.name or f"worker-{os.getpid()}"
    print(f"PitWatch delivery worker {name} running", flush=True)
    checker = None
    if settings.run_checks:
        from app.services.checker import start_checker

        checker = start_checker(factory, settings)
    channel_workers = channels.start(factory, settings, name)
    from_settings(factory, settings, name).run(stop, settings.webhook_poll_s)
    channels.stop(channel_workers)
    if checker:
        checker[1].set()
        checker[0].join(timeout=20)
    return 0


def _drift(text: str | None) -> tuple[float, float, float]:
    """PAN,TILT,ROLL degrees of `--drift`."""
    if not text:
        return (0.0, 0.0, 0.0)
    parts = [float(x) for x in text.split(",")]
    if len(parts) != 3 or not all(math.isfinite(x) and abs(x) <= 5 for x in parts):
        raise ValueError("--drift wants PAN,TILT,ROLL in degrees, each within ±5")
    return (parts[0], parts[1], parts[2])


def cmd_demo(args: argparse.Namespace) -> int:
    """The demo site, served, with the camera simulator; or just write the demo video."""
    from pathlib import Path

    if args.write_video:
        from app.demo.video import write_video

        out = write_video(Path(args.write_video), seconds=args.video_seconds)
        print(f"wrote {out.video} ({out.frames} frames), {out.truth} and {out.ptz}")
        return 0
    from app.demo.run import run_demo

    try:
        return run_demo(
            Path(args.data_dir),
            host=args.host,
            port=args.port,
            reset=args.reset,
            speed=args.speed,
            interval_s=args.interval,
            duration_s=args.duration,
            drift=_drift(args.drift),
            drift_after_s=args.drift_after,
            check_every_s=args.check_every,
            stale_dem=args.stale_dem,
        )
    except (RuntimeError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _onvif_password(args: argparse.Namespace) -> str | None:
    """The ONVIF password from the environment variable named (None: an error was printed)."""
    import os
    import re

    if not args.onvif:
        return ""
    if args.ptz or args.ptz_file:
        print("error: --onvif reads the PTZ from the camera: no --ptz/--ptz-file", file=sys.stderr)
        return None
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", args.onvif_password_env):
        print("error: --onvif-password-env wants the NAME of a variable", file=sys.stderr)
        return None
    if args.onvif_password_env not in os.environ:
        print(
            f"error: --onvif: put the camera's password in ${args.onvif_password_env} "
            "(--onvif-password-env names the variable)",
            file=sys.stderr,
        )
        return None
    return os.environ[args.onvif_password_env]


def cmd_detect(args: argparse.Namespace) -> int:
    """The reference detector client."""
    import os
    from datetime import datetime
    from pathlib import Path

    from app.detect.run import Options, parse_ptz, parse_ptz_track, run

    key = args.key or os.environ.get("PITWATCH_API_KEY")
    if not key:
        print("error: give --key or set PITWATCH_API_KEY (an ingest key)", file=sys.stderr)
        return 2
    onvif_password = _onvif_password(args)
    if onvif_password is None:
        return 2
    try:
        opts = Options(
            source=args.source,
            server=args.server,
            api_key=key,
            camera_id=args.camera_id,
            backend=args.backend,
            ptz=parse_ptz(args.ptz, args.ptz_file),
            ptz_track=parse_ptz_track(args.ptz_file),
            weights=Path(args.weights) if args.weights else None,
            classes=tuple(c.strip() for c in args.classes.split(",") if c.strip()),
            motion_class=args.motion_class,
            classify=not args.no_classify,
            templates_dir=Path(args.templates) if args.templates else None,
            server_templates=not args.no_server_templates,
            drop_unknown=args.drop_unknown,
            server_assist=args.server_assist,
            queue_dir=Path(args.queue_dir) if args.queue_dir else None,
            start=datetime.fromisoformat(args.start_time) if args.start_time else None,
            fps=args.fps,
            frame_interval_s=args.frame_interval,
            max_frames=args.max_frames,
            onvif_url=args.onvif,
            onvif_user=args.onvif_user,
            onvif_password=onvif_password,
            settle_s=args.settle_s,
            still_every_s=args.still_every,
            control=not args.no_control,
        )
        up = run(opts)
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.results:
        import json

        Path(args.results).write_text(json.dumps(up.stats.results))
    return 0 if up.pending() == 0 else 1


def _redact(url: str) -> str:
    """A URL with any password hidden."""
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        cred, host = rest.rsplit("@", 1)
        return f"{scheme}://{cred.split(':', 1)[0]}:***@{host}"
    return url


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `pitwatch`."""
    p = argparse.ArgumentParser(prog="pitwatch", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="migrate the database and run the server")
    s.add_argument("--host")
    s.add_argument("--port", type=int)
    s.add_argument("--workers", type=int, default=1, help="API processes (>1: PostgreSQL only)")
    s.add_argument("--log-level", default="info")
    s.set_defaults(func=cmd_serve)

    m = sub.add_parser("migrate", help="apply database migrations")
    m.set_defaults(func=cmd_migrate)

    u = sub.add_parser("create-user", help="create a dashboard user")
    u.add_argument("name")
    u.add_argument("--role", required=True, choices=["viewer", "supervisor", "admin"])
    u.add_argument("--password", help="the password (else asked for)")
    u.add_argument("--password-stdin", action="store_true", help="read the password from stdin")
    u.set_defaults(func=cmd_create_user)

    k = sub.add_parser("create-api-key", help="create an API key (printed once)")
    k.add_argument("name")
    k.add_argument("--scopes", required=True, help="comma-separated: ingest,read,operate,admin")
    k.set_defaults(func=cmd_create_api_key)
    w = sub.add_parser("worker", help="deliver webhooks (for deployments with separate workers)")
    w.add_argument("--name", help="worker name in the delivery log")
    w.set_defaults(func=cmd_worker)
    d = sub.add_parser("demo", help="a synthetic site on SQLite with simulated cameras, served")
    d.add_argument("--data-dir", default="pitwatch-demo", help="where the demo keeps its data")
    d.add_argument("--host", default="127.0.0.1")
    d.add_argument("--port", type=int, default=8000)
    d.add_argument("--reset", action="store_true", help="delete the demo data and start over")
    d.add_argument("--speed", type=float, default=1.0, help="script time per wall-clock second")
    d.add_argument("--interval", type=float, default=2.0, help="seconds between frames")
    d.add_argument("--duration", type=float, help="stop after this many seconds")
    d.add_argument("--write-video", metavar="DIR", help="only write the demo video and its truth")
    d.add_argument("--video-seconds", type=float, default=12.0)
    d.add_argument(
        "--drift",
        metavar="PAN,TILT,ROLL",
        help="knock the towers' heads off by these degrees (the camera checks catch it)",
    )
    d.add_argument(
        "--drift-after", type=float, default=300.0, help="script seconds before the drift"
    )
    d.add_argument("--check-every", type=float, default=60.0, help="seconds between camera checks")
    d.add_argument(
        "--stale-dem",
        action="store_true",
        help="cast on last year's DEM: the newest survey is not given to the server",
    )
    d.set_defaults(func=cmd_demo)
    t = sub.add_parser(
        "detect",
        help="the reference detector client: find equipment, post it",
        allow_abbrev=False,  # `--onvif-password X` must not pass for --onvif-password-env X
    )
    t.add_argument("source", help="video file, rtsp:// or http:// stream, or a folder of images")
    t.add_argument("--server", default="http://127.0.0.1:8000", help="PitWatch base URL")
    t.add_argument("--key", help="ingest API key (better: PITWATCH_API_KEY in the environment)")
    t.add_argument("--camera-id", type=int, required=True)
    t.add_argument("--backend", choices=["motion", "onnx"], default="motion")
    t.add_argument("--ptz", help="fixed PTZ as pan,tilt,zoom")
    t.add_argument(
        "--ptz-file", help="PTZ as JSON (fixed) or JSON lines (.jsonl, one per video frame)"
    )
    t.add_argument("--weights", help="ONNX weights (YOLOv5/v8 layout) for --backend onnx")
    t.add_argument("--classes", default="excavator,truck,bulldozer", help="ONNX class names")
    t.add_argument(
        "--motion-class", default="excavator", help="class of every motion blob (--no-classify)"
    )
    t.add_argument(
        "--no-classify",
        action="store_true",
        help="motion: do not classify blobs (colour, shape, speed, templates); all --motion-class",
    )
    t.add_argument("--templates", metavar="DIR", help="grey silhouettes named <class>_*.png")
    t.add_argument(
        "--no-server-templates",
        action="store_true",
        help="do not fetch the server's template library (GET /api/v1/templates)",
    )
    t.add_argument(
        "--drop-unknown", action="store_true", help="do not send blobs classified unknown"
    )
    t.add_argument(
        "--server-assist",
        action="store_true",
        help="learn metres per pixel from the server's answers; drop blobs of no machine's size",
    )
    t.add_argument("--queue-dir", help="disk queue kept while the server is unreachable")
    t.add_argument("--start-time", help="ISO time of a file's first frame (default: now)")
    t.add_argument("--fps", type=float, default=1.0, help="frame rate of an image folder")
    t.add_argument("--frame-interval", type=float, default=1.0, help="min s between frames sent")
    t.add_argument(
        "--still-every",
        type=float,
        default=300.0,
        help="post a still frame this often even with nothing detected (camera checks); 0: never",
    )
    t.add_argument("--max-frames", type=int)
    t.add_argument(
        "--results", help="write the server's answers (JSON) here (folder or file sources)"
    )
    t.add_argument("--onvif", metavar="URL", help="read PTZ from the camera: http://HOST[:PORT]")
    t.add_argument("--onvif-user", default="admin", help="ONVIF user name")
    t.add_argument(
        "--onvif-password-env",
        metavar="VAR",
        default="PITWATCH_ONVIF_PASSWORD",
        help="environment variable holding the ONVIF password",
    )
    t.add_argument(
        "--settle-s", type=float, default=2.0, help="s of stillness after a move before detecting"
    )
    t.add_argument(
        "--no-control",
        action="store_true",
        help="with --onvif: do not obey the server's look-there moves nor run the patrol",
    )
    t.set_defaults(func=cmd_detect)
    c = sub.add_parser(
        "calibrate-intrinsics", help="Zhang's method on calibration images (writes JSON)"
    )
    c.add_argument("images", nargs="+", help="image files of the pattern")
    c.add_argument(
        "--pattern", required=True, choices=["chessboard", "circles", "acircles", "charuco"]
    )
    c.add_argument(
        "--size", required=True, help="points per row x rows, e.g. 9x6 (ChArUco: squares)"
    )
    c.add_argument("--spacing-mm", type=float, required=True, help="square side or circle spacing")
    c.add_argument("--marker-mm", type=float, help="ChArUco marker side")
    c.add_argument("--dictionary", default="DICT_5X5_100", help="ChArUco ArUco dictionary")
    c.add_argument("--zoom", type=float, default=1.0, help="the zoom the images were taken at")
    c.add_argument("--fix-aspect-ratio", action="store_true")
    c.add_argument("--fix-principal-point", action="store_true")
    c.add_argument("--zero-tangent-dist", action="store_true")
    c.add_argument("--fix-k3", action="store_true")
    c.add_argument(
        "--outlier-factor",
        type=float,
        default=3.0,
        help="drop views whose error exceeds this times the median",
    )
    c.add_argument("--out", help="write the JSON result here (default: stdout)")
    c.add_argument("--report", help="write the PNG report here")
    c.set_defaults(func=cmd_calibrate_intrinsics)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `pitwatch` command."""
    from pydantic import ValidationError

    from app.db.ready import DatabaseUnreachableError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ServiceError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return 2
    except ValidationError as exc:  # a PITWATCH_* setting
        for e in exc.errors():
            name = "PITWATCH_" + "_".join(str(p) for p in e["loc"]).upper()
            print(f"error: {name}: {e['msg']}", file=sys.stderr)
        return 2
    except DatabaseUnreachableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
