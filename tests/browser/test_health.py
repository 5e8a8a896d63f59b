"""Health and alerts in the page: the connection indicator (live / reconnecting / offline),
the banner when the server is unreachable, writes refused (not queued) while it is, the
return to live with the lists resynchronised; and the alerts: one sound and one desktop
notification per new alarm or incident, none when switched off, the settings remembered by
the browser."""

from __future__ import annotations

import json
import os
import re
import signal
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN, ROOT, make_settings
from tests.ingest_helpers import Site, fast_alarms, make_site, raise_alarm
from tests.servers import PIDS, free_port, running_server, server_env

USER, PASSWORD = "chen", "a long enough password"
CATALOGUE = {
    "zh-CN": json.loads((ROOT / "static/i18n/zh-CN.json").read_text(encoding="utf-8")),
    "en-GB": json.loads((ROOT / "static/i18n/en.json").read_text(encoding="utf-8")),
}
SIZES: dict[str, dict[str, Any]] = {
    "desktop": {"viewport": {"width": 1920, "height": 1080}, "locale": "en-GB"},
    "phone": {
        "viewport": {"width": 390, "height": 844},
        "locale": "zh-CN",
        "timezone_id": "Asia/Shanghai",
        "has_touch": True,
    },
}
# records what the page asks of the Notification API and of the audio (one oscillator per sound)
RECORD = """
window.__notes = [];
window.__sounds = 0;
if (window.Notification) {
  const Real = window.Notification;
  window.Notification = class extends Real {
    constructor(title, options) {
      super(title, options);
      window.__notes.push({ title, body: options?.body, tag: options?.tag, n: this });
    }
  };
}
const start = OscillatorNode.prototype.start;
OscillatorNode.prototype.start = function (...args) {
  window.__sounds += 1;
  return start.apply(this, args);
};
"""
NOTES = "() => window.__notes.map(({ title, body, tag }) => ({ title, body, tag }))"


def supervisor(c: httpx.Client) -> None:
    """A supervisor to sign in with."""
    r = c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": USER, "role": "supervisor", "password": PASSWORD},
    )
    assert r.status_code == 201, r.text


def state(page) -> str:  # type: ignore[no-untyped-def]
    """The connection indicator's state."""
    return page.get_attribute("#conn", "data-state") or ""


def wait_state(page, want: str, timeout: float) -> None:  # type: ignore[no-untyped-def]
    """Wait until the indicator shows `want`."""
    page.wait_for_function(
        "(s) => document.getElementById('conn').dataset.state === s", arg=want, timeout=timeout
    )


def kill(base: str) -> None:
    """Stop the server at once (as a crash or a cut cable would) and wait until it is gone."""
    os.kill(PIDS[base], signal.SIGKILL)
    for _ in range(100):
        try:
            httpx.get(f"{base}/api/v1/health", timeout=0.5)
        except httpx.HTTPError:
            return
        time.sleep(0.05)
    pytest.fail("the server still answers")


def raise_while_down(db_url: str, tmp_path: Path, site: Site, track: str) -> int:
    """An alarm written to the database while the page's server is down (an in-process app
    on the same database), so that only a resynchronisation can show it."""
    with TestClient(create_app(make_settings(db_url, tmp_path))) as tc:
        alarm = raise_alarm(tc, site, track)["alarm_id"]
    assert alarm
    return int(alarm)


@pytest.mark.parametrize("size", list(SIZES))
def test_server_away_refused_and_back(browser, tmp_path: Path, size: str) -> None:  # type: ignore[no-untyped-def]
    """Live; the stream alone failing → "reconnecting" without the banner, then live again;
    the server killed → "offline", the banner counts down, Acknowledge is refused with the
    whole message and is not carried out later; an alarm written meanwhile shows once the
    server is back on the same port (live again by itself); killed again, "Retry now" brings
    it back before the next automatic try."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    opts = SIZES[size]
    words = CATALOGUE[opts["locale"]]
    db_url = f"sqlite:///{tmp_path / 'health.db'}"
    env = server_env(db_url, tmp_path)
    port = free_port()
    with running_server(env, port=port) as base, httpx.Client(base_url=base, timeout=60) as c:
        site = make_site(c)
        fast_alarms(c, site.mine_id)
        supervisor(c)
        first = raise_alarm(c, site, "before")["alarm_id"]
        ctx = browser.new_context(**opts)
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(f"{e} {e.stack}"))
        # the stream alone fails (the server answers): reconnecting, no banner; then live
        page.route("**/api/v1/events*", lambda route: route.abort())
        sign_in(page, base, USER, PASSWORD)
        wait_state(page, "reconnecting", 10000)
        banner = page.locator("#conn-banner")
        assert banner.is_hidden()
        assert page.inner_text("#conn .conn-text") == words["health.state_reconnecting"]
        page.unroute("**/api/v1/events*")
        wait_state(page, "live", 10000)
        # the waits between tries: doubling from 1 s up to 30 s, less up to 30 % at random
        waits = page.evaluate("""async () => {
            const { backoff } = await import('/static/js/health.js');
            return [0, 1, 2, 3, 4, 5, 6, 20].map((n) => [backoff(n, () => 0), backoff(n, () => 1)]);
        }""")
        assert waits == [
            [1000, 700],
            [2000, 1400],
            [4000, 2800],
            [8000, 5600],
            [16000, 11200],
            [30000, 21000],
            [30000, 21000],
            [30000, 21000],
        ], waits
        conn = page.locator("#conn")
        assert (
            conn.get_attribute("aria-live") == "polite" and conn.get_attribute("role") == "status"
        )
        assert page.inner_text("#conn .conn-text") == words["health.state_live"]
        assert banner.is_hidden()

        page.click("#tabs button[data-tab=alarms]")
        page.locator(f"#alarm-table tr[data-alarm='{first}']").wait_for()

        # the server goes away
        kill(base)
        wait_state(page, "offline", 15000)
        banner.wait_for(state="visible")
        text = page.inner_text("#conn-banner .conn-banner-text")
        pattern = re.escape(words["health.banner"]).replace(re.escape("{n}"), r"\d+")
        assert re.fullmatch(pattern, text), text
        assert page.inner_text("#conn .conn-text") == words["health.state_offline"]
        page.screenshot(path=str(SHOTS / f"health-offline-{size}.png"))

        # a write is refused with the whole message (nothing queued)
        row = page.locator(f"#alarm-table tr[data-alarm='{first}']")
        row.locator("input.note").fill("sent a crew")
        row.locator("button.ack").click()
        refusal = row.locator(".error.offline")
        refusal.wait_for(timeout=10000)
        assert refusal.inner_text() == words["api.offline_write"]
        box = refusal.bounding_box()
        assert box is not None and box["x"] + box["width"] <= opts["viewport"]["width"]
        clipped = refusal.evaluate("(e) => e.scrollWidth > e.clientWidth + 1")
        assert not clipped  # the message is shown whole, wrapped
        refusal.scroll_into_view_if_needed()
        page.screenshot(path=str(SHOTS / f"health-refused-{size}.png"))

        # meanwhile an alarm is raised (the page cannot hear of it live)
        during = raise_while_down(db_url, tmp_path, site, "during")

        # the server is back on the same port: live again by itself, the list resynchronised
        with running_server(env, port=port) as again:
            assert again == base
            wait_state(page, "live", 45000)
            assert banner.is_hidden()
            page.locator(f"#alarm-table tr[data-alarm='{during}']").wait_for(timeout=10000)
            # the refused acknowledgement was not carried out behind the supervisor's back
            got = c.get(f"/api/v1/alarms/{first}", headers=ADMIN).json()["alarm"]
            assert got["status"] == "open" and not got["note"], got
            page.screenshot(path=str(SHOTS / f"health-back-{size}.png"))

            # gone again, long enough for the retries to space out; "Retry now" beats them
            kill(base)
            wait_state(page, "offline", 15000)
            page.wait_for_function(
                "() => Number((document.querySelector('#conn-banner .conn-banner-text')"
                ".textContent.match(/\\d+/) ?? [0])[0]) >= 12",
                timeout=60000,
            )
        with running_server(env, port=port):  # (its start takes seconds on a loaded machine)
            shown = re.search(r"\d+", page.inner_text("#conn-banner .conn-banner-text"))
            left = int(shown.group()) if shown else 0
            assert left >= 3, left  # the automatic try is still seconds away
            started = time.monotonic()
            page.click("#conn-banner button.retry-now")
            wait_state(page, "live", 5000)
            assert time.monotonic() - started < left
            assert banner.is_hidden()
        assert errors == [], errors
        ctx.close()


def test_alerts_sound_and_desktop_notifications(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Sound is on by default; desktop notifications, switched on (permission granted),
    show the alarm (or, once the server groups alarms, the incident) with its mine and
    distance; one excursion gives one notification and one sound; a click on it opens it;
    both switched off: none; the settings survive a reload."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    words = CATALOGUE["en-GB"]
    # each excursion its own incident (10 min apart, more than the gap), so each may alert
    env = server_env(f"sqlite:///{tmp_path / 'alerts.db'}", tmp_path, PITWATCH_INCIDENT_GAP_S="60")
    start = datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=40)
    at = {
        track: start + timedelta(minutes=10 * k) for k, track in enumerate(("one", "two", "three"))
    }
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        site = make_site(c)
        fast_alarms(c, site.mine_id)
        supervisor(c)
        mine = c.get(f"/api/v1/mines/{site.mine_id}", headers=ADMIN).json()["name"]
        ctx = browser.new_context(viewport={"width": 1920, "height": 1080}, locale="en-GB")
        ctx.grant_permissions(["notifications"], origin=base)
        ctx.add_init_script(RECORD)
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, USER, PASSWORD)  # the sign-in click is the gesture that wakes audio
        wait_state(page, "live", 10000)

        # the settings: sound on by default, desktop notifications off until asked for
        page.click("#notify-button")
        assert page.locator("#notify-panel").is_visible()
        assert page.is_checked("#notify-sound") and not page.is_checked("#notify-desktop")
        page.check("#notify-desktop")
        page.wait_for_function("() => document.getElementById('notify-note').textContent !== ''")
        assert page.inner_text("#notify-note") == words["notify.allowed"]
        page.screenshot(path=str(SHOTS / "alerts-settings.png"))
        page.keyboard.press("Escape")
        assert page.locator("#notify-panel").is_hidden()

        # one excursion: one notification, one sound
        alarm = raise_alarm(c, site, "one", at=at["one"])["alarm_id"]
        page.click("#tabs button[data-tab=alarms]")
        page.locator(f"#alarm-table tr[data-alarm='{alarm}']").wait_for(timeout=10000)
        page.wait_for_function("() => window.__notes.length > 0", timeout=10000)
        page.wait_for_timeout(3000)  # anything that would follow for the same excursion
        notes = page.evaluate(NOTES)
        assert len(notes) == 1, notes
        assert page.evaluate("window.__sounds") == 1
        got = c.get(f"/api/v1/alarms/{alarm}", headers=ADMIN).json()["alarm"]
        note = notes[0]
        assert mine in note["body"] and str(round(got["max_distance_outside_m"])) in note["body"]
        if got.get("incident_id") is None:
            # no incidents yet: the alarm alerts
            assert note["tag"] == f"alarm-{alarm}", note
            assert note["title"].startswith(words["notify.title_alarm"].split("{")[0]), note
        else:
            # WAITS ON THE LEAD'S INCIDENTS: the incident alerts, the alarm does not
            assert note["tag"] == f"incident-{got['incident_id']}", note
        # a click on the notification focuses the page and opens what it is about
        page.evaluate("() => window.__notes[0].n.onclick()")
        if got.get("incident_id") is None:
            page.locator("#tab-detail").wait_for(state="visible", timeout=5000)
            page.wait_for_function(
                "(id) => document.getElementById('detail-title').textContent.includes(id)",
                arg=str(alarm),
            )
        else:
            page.locator("#tab-incidents").wait_for(state="visible", timeout=5000)

        # both switched off: nothing for the next excursion
        page.click("#notify-button")
        page.uncheck("#notify-sound")
        page.uncheck("#notify-desktop")
        page.click("#notify-close")
        quiet = raise_alarm(c, site, "two", at=at["two"])["alarm_id"]
        page.click("#tabs button[data-tab=alarms]")
        page.locator(f"#alarm-table tr[data-alarm='{quiet}']").wait_for(timeout=10000)
        page.wait_for_timeout(2500)
        assert len(page.evaluate(NOTES)) == 1 and page.evaluate("window.__sounds") == 1
        other = c.get(f"/api/v1/alarms/{quiet}", headers=ADMIN).json()["alarm"]
        if got.get("incident_id") is not None:  # a new incident, which would have alerted
            assert other["incident_id"] not in (None, got["incident_id"]), other

        # remembered by this browser
        page.reload()
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        assert not page.is_checked("#notify-sound") and not page.is_checked("#notify-desktop")
        page.click("#notify-button")
        page.check("#notify-sound")
        page.reload()
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        assert page.is_checked("#notify-sound") and not page.is_checked("#notify-desktop")
        wait_state(page, "live", 10000)
        page.mouse.click(5, 300)  # a gesture, as a supervisor's first tap would be
        loud = raise_alarm(c, site, "three", at=at["three"])["alarm_id"]
        page.click("#tabs button[data-tab=alarms]")
        page.locator(f"#alarm-table tr[data-alarm='{loud}']").wait_for(timeout=10000)
        page.wait_for_function("() => window.__sounds === 1", timeout=10000)
        assert page.evaluate(NOTES) == []  # desktop notifications stayed off
        assert errors == [], errors
        ctx.close()
