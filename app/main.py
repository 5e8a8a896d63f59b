"""The FastAPI application: routers, middleware, error handlers, static files."""

from __future__ import annotations

import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import APIRouter, FastAPI, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from app import __version__
from app.api import (
    admin,
    alarms,
    auth,
    calibration_fits,
    calibrations,
    camera_health,
    cameras,
    cap,
    commands,
    datums,
    dems,
    detections,
    errors,
    frames,
    georef,
    health,
    incidents,
    live,
    mines,
    mqtt,
    notifications,
    ogc,
    ortho,
    surveys,
    templates,
    tracks,
    vocabulary,
    volumes,
    webhooks,
    zones,
)
from app.api import events as events_api
from app.api.limits import BodyLimitMiddleware
from app.config import Settings, get_settings
from app.db.engine import make_engine, make_session_factory
from app.db.ready import DatabaseProbe
from app.rules.physics import priors_from
from app.services import channels, dem_files, events, log_redact, outbox
from app.services.checker import start_checker
from app.services.delivery import start_worker
from app.services.warmup import start_warmup

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app for these settings (the environment's by default)."""
    settings = settings or get_settings()
    try:  # checked at start, not at the first detection
        priors_from(settings.physics_priors)
    except (ValueError, TypeError) as exc:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"PITWATCH_PHYSICS_PRIORS: {exc}") from None
    engine = make_engine(settings.resolved_database_url())

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        start_warmup()  # the caster's compiled code, loaded before the first locate needs it
        listener = None
        if engine.dialect.name == "postgresql":
            listener = events.PgListener(events.pg_dsn(engine.url.render_as_string(False)))
            listener.start()
            listener.ready.wait(5)
        worker = None
        channel_workers: list = []
        if settings.run_worker:
            worker = start_worker(app.state.session_factory, settings, f"serve-{os.getpid()}")
            channel_workers = channels.start(
                app.state.session_factory, settings, f"serve-{os.getpid()}"
            )
        checker = None
        if settings.run_checks:
            checker = start_checker(app.state.session_factory, settings)
        yield
        if checker:
            checker[1].set()
            checker[0].join(timeout=20)
        channels.stop(channel_workers)
        if worker:
            worker[1].set()
            outbox.WAKE.set()
            worker[0].join(timeout=20)
        if listener:
            listener.stop()
        engine.dispose()

    app = FastAPI(
        title="PitWatch",
        version=__version__,
        lifespan=lifespan,
        docs_url=None,  # served below from the vendored Swagger UI, not a CDN
        redoc_url=None,  # ReDoc is not vendored
        description="Cross-border and illegal open-pit mining detection from PTZ "
        "tower cameras. Authenticate with `Authorization: Bearer <key>`.",
    )
    app.state.settings = settings
    outbox.configure(settings.public_url or f"http://{settings.host}:{settings.port}")
    events.configure(settings.event_replay_window_s)
    dem_files.configure(settings.data_dir)
    app.state.engine = engine
    app.state.session_factory = make_session_factory(engine)
    channels.install(app.state.session_factory, settings)
    errors.install(app)
    app.add_middleware(BodyLimitMiddleware, settings=settings)

    api = APIRouter(prefix="/api/v1")
    for module in (
        auth,
        admin,
        datums,
        surveys,
        dems,
        mines,
        zones,
        camera_health,
        commands,
        cameras,
        calibrations,
        calibration_fits,
        georef,
        frames,
        ortho,
        detections,
        alarms,
        incidents,
        cap,
        tracks,
        events_api,
        live,
        webhooks,
        notifications,
        mqtt,
        vocabulary,
        volumes,
        templates,
        health,
    ):
        api.include_router(module.router)
    app.state.db_probe = DatabaseProbe(settings.resolved_database_url(), timeout_s=3.0)
    app.include_router(api)
    app.include_router(ogc.router)  # OGC API - Features at the root: /ogc (issue 20)
    app.include_router(cap.root_router)  # GET /alerts.cap, the CAP feed's root alias
    log_redact.install()  # ?key= values stay out of the access log
    if STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    def index() -> RedirectResponse:
        return RedirectResponse("/static/index.html")

    @app.get("/docs", include_in_schema=False)
    def docs(request: Request) -> HTMLResponse:
        """Swagger UI from static/vendor/swagger-ui, so it works with no internet."""
        root = request.scope.get("root_path", "").rstrip("/")
        vendor = f"{root}/static/vendor/swagger-ui"
        return get_swagger_ui_html(
            openapi_url=f"{root}{app.openapi_url}",
            title=f"{app.title} API",
            swagger_js_url=f"{vendor}/swagger-ui-bundle.js",
            swagger_css_url=f"{vendor}/swagger-ui.css",
            swagger_favicon_url=f"{vendor}/favicon-32x32.png",
        )

    return app
