"""Alembic migrations: up and down on SQLite and PostgreSQL; models match migrations."""

from __future__ import annotations

from pathlib import Path

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, inspect, select
from sqlalchemy.orm import Session

from app.db.alarm_models import Alarm, Incident
from app.db.base import Base
from app.db.detection_models import Detection
from app.db.migrate import downgrade, upgrade
from app.main import create_app
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import fast_alarms, make_site, raise_alarm


def test_upgrade_downgrade_and_no_drift(db_url: str) -> None:
    engine = create_engine(db_url)
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        diff = compare_metadata(ctx, Base.metadata)
    assert diff == [], f"models and migrations differ: {diff}"
    assert set(Base.metadata.tables) <= set(inspect(engine).get_table_names())
    downgrade(db_url, "base")
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    upgrade(db_url)
    assert set(Base.metadata.tables) <= set(inspect(engine).get_table_names())
    engine.dispose()


def test_alarms_stored_before_incidents_get_one_each(db_url: str, tmp_path: Path) -> None:
    """Migration 0009 on a database with alarms: each gets an incident with its state."""
    with TestClient(create_app(make_settings(db_url, tmp_path))) as c:
        s = make_site(c)
        fast_alarms(c, s.mine_id)
        ids = [
            raise_alarm(c, s, f"t{k}", spot)["alarm_id"]
            for k, spot in enumerate(("cross", "cross"))
        ]
        r = c.post(
            f"/api/v1/alarms/{ids[0]}/resolve",
            headers=ADMIN,
            json={"disposition": "confirmed", "note": "fined"},
        )
        assert r.status_code == 200, r.text

    def links() -> list[tuple[int, int | None]]:
        engine = create_engine(db_url)
        with Session(engine) as db:
            got = list(db.execute(select(Detection.id, Detection.alarm_id).order_by(Detection.id)))
        engine.dispose()
        return [tuple(r) for r in got]  # type: ignore[misc]

    before = links()
    assert before and all(alarm for _, alarm in before)
    downgrade(db_url, "0008")
    upgrade(db_url)
    # rebuilding `alarms` (SQLite batch mode) must not cascade into the rows that name them
    assert links() == before
    engine = create_engine(db_url)
    with Session(engine) as db:
        alarms = {a.id: a for a in db.scalars(select(Alarm))}
        incidents = {i.id: i for i in db.scalars(select(Incident))}
    engine.dispose()
    assert sorted(alarms) == sorted(ids) and len(incidents) == 2
    for a in alarms.values():
        inc = incidents[a.incident_id]
        assert (inc.kind, inc.status, inc.mine_id, inc.track_ids) == (
            a.kind,
            a.status,
            a.mine_id,
            [a.track_id],
        )
        assert (inc.opened_at, inc.last_seen_at, inc.disposition, inc.note) == (
            a.opened_at,
            a.last_seen_at,
            a.disposition,
            a.note,
        )
        assert inc.level == "violation" and inc.episode_count == 1
