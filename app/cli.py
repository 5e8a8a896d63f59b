"""The `pitwatch` command line: serve, migrate, users, API keys, intrinsics calibration."""

from __future__ import annotations

import argparse
import getpass
import sys
from collections.abc import Sequence

from app.config import get_settings
from app.errors import ServiceError


def _session():  # type: ignore[no-untyped-def]
    """A database session on the configured database (migrated first)."""
    from app.db.engine import make_engine, make_session_factory
    from app.db.migrate import upgrade

    url = get_settings().resolved_database_url()
    upgrade(url)
    return make_session_factory(make_engine(url))()


def cmd_migrate(_: argparse.Namespace) -> int:
    """Apply all migrations."""
    from app.db.migrate import upgrade

    url = get_settings().resolved_database_url()
    upgrade(url)
    print(f"database at {_redact(url)} is at the newest schema")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """Migrate, then run the HTTP server."""
    import uvicorn

    settings = get_settings()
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
        proxy_headers=True,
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
    from app.services import outbox
    from app.services.delivery import from_settings

    settings = get_settings()
    cmd_migrate(args)
    outbox.configure(settings.public_url or f"http://{settings.host}:{settings.port}")
    factory = make_session_factory(make_engine(settings.resolved_database_url()))
    stop = threading.Event()

    def _stop(*_: object) -> None:
        stop.set()
        outbox.WAKE.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    name = args.name or f"worker-{os.getpid()}"
    print(f"PitWatch delivery worker {name} running", flush=True)
    from_settings(factory, settings, name).run(stop, settings.webhook_poll_s)
    return 0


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
    s.add_argument("--workers", type=int, default=1, help="API processes (PostgreSQL only)")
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
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ServiceError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
