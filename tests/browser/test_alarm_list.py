"""The alarm list shows what was decided: a resolved alarm's disposition (its vocabulary
label) and note, an acknowledged alarm's note — as text, live and after a reload; a live
redraw of a row keeps the note being typed in it."""

from __future__ import annotations

from pathlib import Path

import httpx

from tests.browser.conftest import SHOTS, XSS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import fast_alarms, make_site, raise_alarm
from tests.servers import running_server, server_env

PASSWORD = "a long enough password"


def test_handled_alarms_show_their_disposition_and_note(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Acknowledged with a note in the page: the note shows; resolved as false positive:
    the label and the new note show; one resolved elsewhere (with markup in its note)
    arrives live with both, as text; a reload shows the same."""
    env = server_env(f"sqlite:///{tmp_path / 'list.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = make_site(c)
        fast_alarms(c, s.mine_id)
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "chen", "role": "supervisor", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        here = raise_alarm(c, s, "here")["alarm_id"]
        elsewhere = raise_alarm(c, s, "elsewhere")["alarm_id"]
        assert here and elsewhere
        page = browser.new_page(viewport={"width": 1920, "height": 1080})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, "chen", PASSWORD)
        page.click("button[data-tab=alarms]")
        row = page.locator(f"tr[data-alarm='{here}']")
        row.wait_for(timeout=5000)
        assert row.locator(".alarm-note").count() == 0  # open, nothing decided yet

        row.locator("input.note").fill("crew sent to check")
        row.locator("button.ack").click()
        page.locator(f"tr[data-alarm='{here}'] .st-acknowledged").wait_for(timeout=5000)
        assert row.locator(".alarm-note").inner_text() == "crew sent to check"
        assert row.locator(".disposition").count() == 0

        row.locator("input.note").fill("dust cloud")
        row.locator("button[data-disposition=false_positive]").click()
        page.locator(f"tr[data-alarm='{here}'] .st-resolved").wait_for(timeout=5000)
        assert row.locator(".disposition").inner_text() == "False positive"
        assert row.locator(".alarm-note").inner_text() == "dust cloud"

        # someone else acknowledges the other alarm while chen types its note: the row is
        # redrawn live and keeps what was typed (and the focus)
        other = page.locator(f"tr[data-alarm='{elsewhere}']")
        other.locator("input.note").fill("half a sentence")
        r = c.post(f"/api/v1/alarms/{elsewhere}/acknowledge", headers=ADMIN, json={"note": "seen"})
        assert r.status_code == 200, r.text
        page.locator(f"tr[data-alarm='{elsewhere}'] .st-acknowledged").wait_for(timeout=5000)
        assert other.locator(".alarm-note").inner_text() == "seen"
        assert other.locator("input.note").input_value() == "half a sentence"
        assert page.evaluate("document.activeElement.classList.contains('note')")

        r = c.post(
            f"/api/v1/alarms/{elsewhere}/resolve",
            headers=ADMIN,
            json={"disposition": "confirmed", "note": XSS},
        )
        assert r.status_code == 200, r.text
        page.locator(f"tr[data-alarm='{elsewhere}'] .st-resolved").wait_for(timeout=5000)
        assert other.locator(".disposition").inner_text() == "Confirmed"
        assert other.locator(".alarm-note").inner_text() == XSS
        assert page.locator("img[src=x]").count() == 0
        page.screenshot(path=str(SHOTS / "alarm-list-decided.png"))

        page.reload()
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        page.click("button[data-tab=alarms]")
        row.wait_for(timeout=5000)
        got = {
            i: (
                page.locator(f"tr[data-alarm='{i}'] .disposition").inner_text(),
                page.locator(f"tr[data-alarm='{i}'] .alarm-note").inner_text(),
            )
            for i in (here, elsewhere)
        }
        assert got == {here: ("False positive", "dust cloud"), elsewhere: ("Confirmed", XSS)}
        assert errors == []
