"""The site's time zone (PITWATCH_SITE_TIMEZONE): checked when the settings load, given to
the dashboard (GET /auth/ui-config), the demo's default; the per-day statistics count the
site's days and the evidence stamp is an ISO time with the site's offset."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from app.services.evidence import stamp_time
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import fast_alarms, make_site, raise_alarm


def test_the_site_time_zone_setting_is_checked_when_settings_load(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.delenv("PITWATCH_SITE_TIMEZONE", raising=False)
    assert Settings(site_timezone="Asia/Shanghai").site_zone() == ZoneInfo("Asia/Shanghai")
    assert Settings(site_timezone=" Asia/Shanghai ").site_timezone == "Asia/Shanghai"
    assert Settings(site_timezone="").site_timezone is None  # empty: each browser's own
    assert Settings().site_zone() is None
    monkeypatch.setenv("PITWATCH_SITE_TIMEZONE", "America/New_York")
    assert Settings().site_timezone == "America/New_York"
    for bad in ("Not/AZone", "../../etc/passwd", "Asia/Shanghaix", "+08:00"):
        with pytest.raises(ValueError, match="not an IANA time zone"):
            Settings(site_timezone=bad)


def test_evidence_time_stamp_is_iso_with_its_offset() -> None:
    at = datetime(2026, 12, 16, 7, 42, 9, 500000, tzinfo=UTC)
    assert stamp_time(at, ZoneInfo("Asia/Shanghai")) == "2026-12-16 15:42:09 +08:00"
    assert stamp_time(at) == "2026-12-16 07:42:09 +00:00"
    assert stamp_time(at, ZoneInfo("America/St_Johns")) == "2026-12-16 04:12:09 -03:30"


def test_demo_sets_its_site_zone_unless_the_variable_does(monkeypatch, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from app.demo.run import demo_settings

    def zone() -> str | None:
        return demo_settings(tmp_path, "sqlite://", "127.0.0.1", 8000).site_timezone

    monkeypatch.delenv("PITWATCH_SITE_TIMEZONE", raising=False)
    assert zone() == "Asia/Shanghai"  # the demo site is in Jiangxi
    monkeypatch.setenv("PITWATCH_SITE_TIMEZONE", "Europe/Zurich")
    assert zone() == "Europe/Zurich"
    monkeypatch.setenv("PITWATCH_SITE_TIMEZONE", "")
    assert zone() is None  # each browser's own
    monkeypatch.setenv("PITWATCH_SITE_TIMEZONE", "Not/AZone")
    with pytest.raises(ValueError, match="not an IANA time zone"):
        zone()


@pytest.mark.parametrize("zone", ["Asia/Shanghai", None])
def test_ui_config_and_stats_days_follow_the_site_zone(
    db_url: str, tmp_path: Path, zone: str | None
) -> None:
    """An alarm opened at 20:00 UTC counts on the next day in Shanghai, the same day in UTC."""
    settings = make_settings(db_url, tmp_path, site_timezone=zone)
    with TestClient(create_app(settings)) as client:
        cfg = client.get("/api/v1/auth/ui-config", headers=ADMIN).json()
        assert cfg["time_zone"] == zone
        s = make_site(client)
        fast_alarms(client, s.mine_id)
        now = datetime.now(UTC)
        at = (now - timedelta(days=1)).replace(hour=20, minute=0, second=0, microsecond=0)
        assert raise_alarm(client, s, "late", at=at)["alarm_id"]
        st = client.get("/api/v1/stats/alarms?days=5", headers=ADMIN).json()
        assert st["time_zone"] == (zone or "UTC")
        local = at.astimezone(ZoneInfo(zone)) if zone else at
        day = local.date().isoformat()
        assert st["days"][-1] == now.astimezone(ZoneInfo(zone) if zone else UTC).date().isoformat()
        counts = dict(zip(st["days"], st["series"][0]["counts"], strict=True))
        assert counts[day] == 1 and sum(counts.values()) == 1, counts
        if zone:
            assert day == (at + timedelta(days=1)).date().isoformat()
