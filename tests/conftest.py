"""Shared fixtures: a real SQLite file and a real PostgreSQL database per run."""

from __future__ import annotations

import os
import shutil
import sqlite3
import uuid
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from app.config import Settings
from app.db.base import Base
from app.db.migrate import upgrade
from app.main import create_app

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
DEMS = SHARED / "dem"
ADMIN_KEY = "test-bootstrap-admin-key-0123456789"
ADMIN = {"Authorization": f"Bearer {ADMIN_KEY}"}
PG_SERVER = os.environ.get("PITWATCH_TEST_PG", "postgresql+psycopg://postgres@127.0.0.1:5432")
IN_CI = os.environ.get("CI", "").lower() == "true"


def _pg_unavailable_reason() -> str | None:
    """None when the PostgreSQL server answers, else why not."""
    try:
        eng = create_engine(f"{PG_SERVER}/postgres", isolation_level="AUTOCOMMIT")
        with eng.connect() as c:
            c.execute(text("select 1"))
        eng.dispose()
        return None
    except Exception as exc:
        return f"PostgreSQL at {PG_SERVER} does not answer: {str(exc).splitlines()[0][:160]}"


@pytest.fixture(scope="session")
def pg_base_url() -> Iterator[str]:
    """A fresh PostgreSQL database for this test run, dropped at the end."""
    reason = _pg_unavailable_reason()
    if reason:
        if IN_CI:
            pytest.fail(f"CI=true but {reason}")
        pytest.skip(reason)
    name = f"pitwatch_test_{uuid.uuid4().hex[:10]}"
    admin = create_engine(f"{PG_SERVER}/postgres", isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = f"{PG_SERVER}/{name}"
    try:
        yield url
    finally:
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


_pg_migrated: set[str] = set()


def _truncate_pg(url: str) -> None:
    """Empty every table (ids restart) so each test starts clean."""
    eng = create_engine(url)
    with eng.begin() as c:
        names = ", ".join(f'"{t.name}"' for t in Base.metadata.sorted_tables)
        c.execute(text(f"TRUNCATE {names} RESTART IDENTITY CASCADE"))
    eng.dispose()


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A SQLite file migrated once per run by Alembic, from empty; tests start from copies
    of it (tests/test_migrations.py goes down and up again from such a copy)."""
    path = tmp_path_factory.mktemp("sqlite-template") / "pitwatch.db"
    upgrade(f"sqlite:///{path}")
    with closing(sqlite3.connect(path)) as conn:  # all in the main file before it is copied
        busy, _, _ = conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
    assert busy == 0, "the migrated template's WAL could not be checkpointed"
    return path


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A migrated, empty database on each backend."""
    if request.param == "sqlite":
        path = tmp_path / "pitwatch.db"
        shutil.copyfile(request.getfixturevalue("sqlite_template"), path)
        return f"sqlite:///{path}"
    url = request.getfixturevalue("pg_base_url")
    if url not in _pg_migrated:
        upgrade(url)
        _pg_migrated.add(url)
    _truncate_pg(url)
    return url


@pytest.fixture
def pg_url(request: pytest.FixtureRequest) -> str:
    """A migrated, empty PostgreSQL database (for tests that are about PostgreSQL)."""
    url = request.getfixturevalue("pg_base_url")
    if url not in _pg_migrated:
        upgrade(url)
        _pg_migrated.add(url)
    _truncate_pg(url)
    return url


def make_settings(db_url: str, tmp_path: Path, **overrides: object) -> Settings:
    """Settings for a test app on `db_url` (the camera checker off unless asked for: the
    tests of the checks run it by hand, so their timing is theirs)."""
    overrides.setdefault("run_checks", False)
    return Settings(
        data_dir=tmp_path / "data", database_url=db_url, bootstrap_admin_key=ADMIN_KEY, **overrides
    )  # type: ignore[arg-type]


@pytest.fixture
def client(db_url: str, tmp_path: Path) -> Iterator[TestClient]:
    """An in-process client of an app on a real database."""
    with TestClient(create_app(make_settings(db_url, tmp_path))) as c:
        yield c


@pytest.fixture
def hooked(db_url: str, tmp_path: Path) -> Iterator[TestClient]:
    """A client of an app with a webhook endpoint for every event (not delivered)."""
    settings = make_settings(db_url, tmp_path, run_worker=False, webhook_allow_private=True)
    with TestClient(create_app(settings)) as c:
        r = c.post(
            "/api/v1/webhooks",
            headers=ADMIN,
            json={"url": "http://127.0.0.1:9/hook", "event_types": ["*"]},
        )
        assert r.status_code == 201, r.text
        yield c


def upload_dem(client: TestClient, filename: str, nodata: float | None = None) -> dict:
    """Upload one of the shared DEMs; returns the response body."""
    data = {"name": filename.split(".")[0]}
    if nodata is not None:
        data["nodata"] = str(nodata)
    with open(DEMS / filename, "rb") as f:
        r = client.post(
            "/api/v1/dems", headers=ADMIN, data=data, files={"file": (filename, f, "image/tiff")}
        )
    assert r.status_code == 201, r.text
    return r.json()
