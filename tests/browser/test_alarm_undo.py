"""Undo of a disposition in the page: after False positive in the list or Confirm in the
alarm detail an "Undo (N s)" button puts the alarm back (acknowledged or open); left alone
it goes away when the window ends and the alarm stays resolved."""

from __future__ import annotations

from pathlib import Path

import httpx

from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import fast_alarms, make_site, raise_alarm
from tests.servers import running_server, server_env

PASSWORD = "a long enough password"


def test_resolve_then_undo_in_the_list_and_the_detail(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """List: acknowledged → False positive → Undo: acknowledged again, no disposition, the
    undo in the trail. Detail: open → Confirm → Undo: open again, here and in the list.
    A third resolution left alone: its button is gone after the 4 s window."""
    env = server_env(f"sqlite:///{tmp_path / 'undo.db'}", tmp_path, PITWATCH_RESOLVE_UNDO_S="4")
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = make_site(c)
        fast_alarms(c, s.mine_id)
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "chen", "role": "supervisor", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        acked, opened, left = (raise_alarm(c, s, t)["alarm_id"] for t in ("a", "b", "c"))
        assert acked and opened and left
        r = c.post(f"/api/v1/alarms/{acked}/acknowledge", headers=ADMIN, json={"note": "crew"})
        assert r.status_code == 200, r.text
        page = browser.new_page(viewport={"width": 1920, "height": 1080})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, "chen", PASSWORD)
        page.click("button[data-tab=alarms]")

        # in the list: acknowledged → resolved → back to acknowledged
        row = page.locator(f"tr[data-alarm='{acked}']")
        row.locator(".st-acknowledged").wait_for(timeout=5000)
        assert row.locator("button.undo").count() == 0
        row.locator("button[data-disposition=false_positive]").click()
        row.locator(".st-resolved").wait_for(timeout=5000)
        undo = row.locator("button.undo")
        assert undo.inner_text().startswith("Undo (") and undo.inner_text().endswith(" s)")
        page.screenshot(path=str(SHOTS / "alarm-undo-offered.png"))
        undo.click()
        row.locator(".st-acknowledged").wait_for(timeout=5000)
        assert row.locator(".disposition").count() == 0 and row.locator("button.undo").count() == 0
        assert row.locator("button[data-disposition=confirmed]").count() == 1
        trail = c.get(f"/api/v1/alarms/{acked}", headers=ADMIN).json()["audit"]
        assert [e["action"] for e in trail][-2:] == ["alarm.resolve", "alarm.resolve_undo"]
        assert trail[-1]["actor"] == trail[-2]["actor"] and "chen" in trail[-1]["actor"]

        # in the detail: open → resolved → back to open (the list row follows)
        page.locator(f"tr[data-alarm='{opened}'] a.open-detail").click()
        title = page.locator("#detail-title")
        page.wait_for_function(
            f"document.getElementById('detail-title').textContent.startsWith('Alarm {opened}:')"
        )
        assert title.inner_text().endswith("(open)")
        page.click("#detail-actions button[data-disposition=confirmed]")
        page.wait_for_function(
            "document.getElementById('detail-title').textContent.endsWith('(resolved)')"
        )
        page.click("#detail-actions button.undo")
        page.wait_for_function(
            "document.getElementById('detail-title').textContent.endsWith('(open)')"
        )
        assert page.locator("#detail-actions button[data-disposition=confirmed]").count() == 1
        assert c.get(f"/api/v1/alarms/{opened}", headers=ADMIN).json()["alarm"]["status"] == "open"
        page.click("#detail-back")
        page.locator(f"tr[data-alarm='{opened}'] .st-open").wait_for(timeout=5000)

        # left alone: the offer ends with the window, the alarm stays resolved
        other = page.locator(f"tr[data-alarm='{left}']")
        other.locator("button[data-disposition=confirmed]").click()
        other.locator("button.undo").wait_for(timeout=5000)
        other.locator("button.undo").wait_for(state="detached", timeout=8000)
        assert other.locator(".st-resolved").count() == 1
        assert c.get(f"/api/v1/alarms/{left}", headers=ADMIN).json()["alarm"]["status"] == (
            "resolved"
        )
        assert errors == []
