"""Language and time in the dashboard: a zh-CN browser sees Chinese (tabs, code labels, no
raw wire codes), the 中文 / English switch works and is remembered; times are shown in the
site's zone with its offset (PITWATCH_SITE_TIMEZONE), else in the browser's; a bad zone
name stops the server at start."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import httpx
import pytest

from tests.browser.conftest import SHOTS
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import fast_alarms, make_site, raise_alarm
from tests.servers import running_server, server_env

USER, PASSWORD = "zhang", "a long enough password"
SIZES = {"desktop": (1920, 1080), "phone": (390, 844)}
ZH = json.loads((ROOT / "static/i18n/zh-CN.json").read_text("utf-8"))
EN = json.loads((ROOT / "static/i18n/en.json").read_text("utf-8"))
SHOWN = re.compile(r"(\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2}) ([+-]\d{2}:\d{2})")


def _site_with_alarm(c: httpx.Client, role: str = "admin") -> dict[str, Any]:
    """A site, a user, one open cross-border alarm; the alarm as the server has it."""
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    r = c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": USER, "role": role, "password": PASSWORD},
    )
    assert r.status_code == 201, r.text
    alarm_id = raise_alarm(c, s, "tz")["alarm_id"]
    assert alarm_id
    a = c.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()["alarm"]
    assert a["kind"] == "cross_border"
    return a


def _sign_in(page, base: str) -> None:  # type: ignore[no-untyped-def]
    """Sign in (the form's labels are already in the page's language)."""
    page.goto(f"{base}/")
    page.fill("input[name=username]", USER)
    page.fill("input[name=password]", PASSWORD)
    page.click("#signin-form button[type=submit]")
    page.wait_for_selector("body[data-ready='1']", timeout=15000)


def _shown_time(page, alarm_id: int) -> tuple[datetime, str]:  # type: ignore[no-untyped-def]
    """The opening time the alarm list shows for the alarm: wall time and offset."""
    row = page.locator(f"tr[data-alarm='{alarm_id}']")
    row.wait_for(timeout=5000)
    m = SHOWN.search(row.inner_text())
    assert m, row.inner_text()
    return datetime.fromisoformat(m.group(1)), m.group(2)


def _overflowing(page) -> list[str]:  # type: ignore[no-untyped-def]
    """Visible buttons and tabs whose text does not fit, and a page wider than the screen."""
    return page.evaluate("""() => {
        const out = [];
        const page = document.documentElement.scrollWidth;
        if (page > innerWidth + 1) out.push('page ' + page);
        const sel = 'header button, nav button, #who *, .tab:not([hidden]) button';
        for (const b of document.querySelectorAll(sel)) {
            const r = b.getBoundingClientRect();
            if (!r.width || getComputedStyle(b).visibility === 'hidden') continue;
            if (b.scrollWidth > b.clientWidth + 1 || r.right > innerWidth + 1) {
                out.push(`${b.textContent.trim()} ${b.scrollWidth}>${b.clientWidth}`);
            }
        }
        return out;
    }""")


@pytest.mark.parametrize("size", list(SIZES))
def test_zh_cn_dashboard_in_the_site_zone_and_the_language_switch(  # type: ignore[no-untyped-def]
    browser, tmp_path: Path, size: str
) -> None:
    """zh-CN browser in New York, site in Shanghai: Chinese tabs and kind label, no raw code
    in the page, the alarm's time with +08:00 equal to the server's UTC time + 8 h; the
    switch to English reloads in English and stays so after a reload."""
    env = server_env(
        f"sqlite:///{tmp_path / 'i18n.db'}", tmp_path, PITWATCH_SITE_TIMEZONE="Asia/Shanghai"
    )
    SHOTS.mkdir(parents=True, exist_ok=True)
    w, h = SIZES[size]
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        cfg = c.get("/api/v1/auth/ui-config", headers=ADMIN).json()
        assert cfg["time_zone"] == "Asia/Shanghai"
        a = _site_with_alarm(c)
        ctx = browser.new_context(
            viewport={"width": w, "height": h}, locale="zh-CN", timezone_id="America/New_York"
        )
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{base}/")
        page.wait_for_selector("#signin-form:visible")
        assert page.get_attribute("html", "lang") == "zh-CN"
        assert page.inner_text("#signin-form h2") == ZH["signin.title"]
        if size == "desktop":
            page.screenshot(path=str(SHOTS / "i18n-zh-signin.png"))
        _sign_in(page, base)

        # the tabs and the header in Chinese, the switch shows which language is on
        for tab in ("map", "alarms", "camera", "charts", "admin"):
            text = page.inner_text(f"#tabs button[data-tab={tab}]")
            assert ZH[f"tab.{tab}"] in text, (tab, text)
        on = page.locator(".lang-switch button[aria-pressed=true]")
        assert on.get_attribute("data-lang") == "zh-CN" and on.inner_text() == "中文"
        assert page.inner_text("#signout") == ZH["header.sign_out"]
        assert page.inner_text("#map-legend summary") == ZH["map.legend"]
        page.wait_for_function(
            "[...document.querySelectorAll('.leaflet-image-layer')].every(i => i.complete)"
        )
        assert not _overflowing(page), _overflowing(page)
        page.screenshot(path=str(SHOTS / f"i18n-zh-map-{size}.png"))

        # the alarm list: the kind's Chinese label, never the wire code
        page.click("#tabs button[data-tab=alarms]")
        row = page.locator(f"tr[data-alarm='{a['id']}']")
        row.wait_for(timeout=5000)
        assert row.locator("[data-kind]").inner_text().strip() == ZH["code.cross_border"]
        assert row.locator("[data-status]").inner_text().strip() == ZH["code.open"]
        body = page.evaluate("document.body.innerText")
        for raw in ("cross_border", "cross-border", "false_positive", "near_boundary"):
            assert raw not in body, raw
        assert not _overflowing(page), _overflowing(page)
        page.screenshot(path=str(SHOTS / f"i18n-zh-alarms-{size}.png"))

        # the time: the site's zone (not the browser's New York), with its offset
        wall, offset = _shown_time(page, a["id"])
        opened = datetime.fromisoformat(a["opened_at"])
        assert offset == "+08:00"
        assert wall == (opened + timedelta(hours=8)).replace(tzinfo=None)

        # the admin tab in Chinese
        page.click("#tabs button[data-tab=admin]")
        page.locator("#user-list li").first.wait_for(timeout=5000)
        assert page.inner_text("#user-form h3") == ZH["admin.users"]
        assert (
            page.get_attribute("#mine-form input[name=name]", "placeholder")
            == ZH["admin.mine_name_ph"]
        )
        assert f"{USER}（{ZH['role.admin']}）" in page.inner_text("#user-list")
        assert not _overflowing(page), _overflowing(page)
        page.screenshot(path=str(SHOTS / f"i18n-zh-admin-{size}.png"), full_page=True)
        page.click("#tabs button[data-tab=charts]")
        page.locator("#chart-title").wait_for()
        page.wait_for_function(
            "(z) => document.getElementById('chart-title').textContent.includes(z)",
            arg="Asia/Shanghai",
        )
        if size == "desktop":
            page.screenshot(path=str(SHOTS / "i18n-zh-charts.png"))

        # to English: the page reloads in English, and stays English after another reload
        page.click(".lang-switch button[data-lang=en]")
        page.wait_for_function("document.documentElement.lang === 'en'", timeout=15000)
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        assert page.inner_text("#tabs button[data-tab=map]") == EN["tab.map"]
        page.reload()
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        assert page.get_attribute("html", "lang") == "en"
        assert page.inner_text("#tabs button[data-tab=map]") == EN["tab.map"]
        assert page.evaluate("localStorage.getItem('pitwatch.lang')") == "en"
        page.click("#tabs button[data-tab=alarms]")
        row.wait_for(timeout=5000)
        assert row.locator("[data-kind]").inner_text().strip() == EN["code.cross_border"]
        assert _shown_time(page, a["id"])[1] == "+08:00"  # the zone does not follow the language
        assert not errors, errors
        ctx.close()


def test_without_a_site_zone_times_are_in_the_browsers_zone(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """No PITWATCH_SITE_TIMEZONE: ui-config says null and a New York browser shows New York
    time with New York's offset at that instant."""
    env = {
        k: v
        for k, v in server_env(f"sqlite:///{tmp_path / 'nozone.db'}", tmp_path).items()
        if k != "PITWATCH_SITE_TIMEZONE"
    }
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        assert c.get("/api/v1/auth/ui-config", headers=ADMIN).json()["time_zone"] is None
        a = _site_with_alarm(c, role="supervisor")
        ctx = browser.new_context(
            viewport={"width": 390, "height": 844}, locale="en-US", timezone_id="America/New_York"
        )
        page = ctx.new_page()
        _sign_in(page, base)
        assert page.get_attribute("html", "lang") == "en"
        page.click("#tabs button[data-tab=alarms]")
        wall, offset = _shown_time(page, a["id"])
        local = datetime.fromisoformat(a["opened_at"]).astimezone(ZoneInfo("America/New_York"))
        off = local.strftime("%z")
        assert offset == f"{off[:3]}:{off[3:]}" and offset in ("-05:00", "-04:00")
        assert wall == local.replace(tzinfo=None)
        zone = page.get_attribute("#who .who-name", "title")
        assert "America/New_York" in zone, zone
        ctx.close()


def test_an_unknown_site_zone_stops_the_server(tmp_path: Path) -> None:
    """PITWATCH_SITE_TIMEZONE=Not/AZone: `pitwatch serve` exits at once naming the variable."""
    env = server_env(
        f"sqlite:///{tmp_path / 'bad.db'}", tmp_path, PITWATCH_SITE_TIMEZONE="Not/AZone"
    )
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "serve", "--port", "1"],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "PITWATCH_SITE_TIMEZONE" in r.stderr and "Not/AZone" in r.stderr, r.stderr
