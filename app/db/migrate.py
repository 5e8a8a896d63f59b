"""Apply Alembic migrations from code (used by `pitwatch serve` and `pitwatch migrate`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from alembic import command
from alembic.config import Config

from app.db.engine import make_engine

ROOT = Path(__file__).resolve().parents[2]


def alembic_config(url: str) -> Config:
    """An Alembic config pointing at this checkout's migrations and `url`."""
    cfg = Config()
    cfg.set_main_option("script_location", str(ROOT / "migrations"))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def _run(url: str, step: Callable[[Config], None]) -> None:
    """Run an Alembic command in one transaction. On SQLite, with foreign keys off while it
    runs: batch mode rebuilds a table by dropping it, and a drop with foreign keys on
    deletes its rows first, firing every ON DELETE of the rows that point at them (which
    set `detections.alarm_id` to NULL). The keys are checked after and must all hold."""
    engine = make_engine(url)
    sqlite = engine.dialect.name == "sqlite"
    with engine.connect() as conn:
        if sqlite:
            conn.exec_driver_sql("PRAGMA foreign_keys=OFF")  # outside a transaction
            conn.commit()
        with conn.begin():
            cfg = alembic_config(url)
            cfg.attributes["connection"] = conn
            step(cfg)
        if sqlite:
            broken = conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
            conn.exec_driver_sql("PRAGMA foreign_keys=ON")
            conn.commit()
            if broken:
                raise RuntimeError(f"foreign keys broken by the migration: {broken[:5]}")
    engine.dispose()


def upgrade(url: str, revision: str = "head") -> None:
    """Migrate the database at `url` up to `revision`."""
    _run(url, lambda cfg: command.upgrade(cfg, revision))


def downgrade(url: str, revision: str = "base") -> None:
    """Migrate the database at `url` down to `revision`."""
    _run(url, lambda cfg: command.downgrade(cfg, revision))
