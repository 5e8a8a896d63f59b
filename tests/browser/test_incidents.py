"""The incident list in the browser: incidents arrive live (a warning that escalates is one
row), the badge counts those needing action, bulk acknowledge with a note, resolve and undo
in a row, the episodes under an incident open the alarm page; at 1920×1080 in zh-CN and
at 390×844 without horizontal scroll."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import httpx

from tests.browser.conftest import SHOTS, XSS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import t0
from tests.servers import running_server, server_env
from tests.test_incidents_api import _see, _site

PASSWORD = "a long enough password"


def _status(c: httpx.Client, i: int) -> str:
    return str(c.get(f"/api/v1/incidents/{i}", headers=ADMIN).json()["incident"]["status"])


def test_incidents_live_bulk_undo_and_episodes(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    env = server_env(f"sqlite:///{tmp_path / 'inc.db'}", tmp_path, PITWATCH_RESOLVE_UNDO_S="8")
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = _site(c)  # type: ignore[arg-type]
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "li", "role": "supervisor", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        ctx = browser.new_context(
            viewport={"width": 1920, "height": 1080},
            locale="zh-CN",
            timezone_id="Asia/Shanghai",
        )
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, "li", PASSWORD)
        page.click("button[data-tab=incidents]")
        assert page.locator("button[data-tab=incidents]").inner_text().startswith("事件")

        # live: a warning near the boundary, then the same machine across it: one row
        t = t0()
        _see(c, s, "near", t)  # type: ignore[arg-type]
        row = page.locator("#incident-table tbody tr[data-incident]")
        row.first.wait_for(timeout=10000)
        assert row.first.get_attribute("data-level") == "warning"
        assert page.locator("#incident-count").is_hidden()  # a warning needs no action
        _see(c, s, "cross", t + timedelta(seconds=20))  # type: ignore[arg-type]
        page.wait_for_selector("#incident-table tr[data-level=violation].needs-action")
        assert row.count() == 1
        assert page.locator("#incident-count").inner_text() == "1"
        assert "越界开采" in row.first.inner_text()  # the kind in Chinese, not cross_border
        assert "cross_border" not in page.locator("#tab-incidents").inner_text()
        # a restricted zone: a second incident
        for k in range(3):
            _see(c, s, "zone", t + timedelta(seconds=30 + 10 * k), track="ex-z")  # type: ignore[arg-type]
        page.wait_for_function(
            "document.querySelectorAll('#incident-table tbody tr[data-incident]').length === 2"
        )
        assert page.locator("#incident-count").inner_text() == "2"
        page.screenshot(path=str(SHOTS / "incidents-zh-1920.png"))
        ids = [int(x) for x in row.evaluate_all("rs => rs.map(r => r.dataset.incident)")]

        # bulk acknowledge both with one note (user text stays text)
        page.click("#bulk-all")
        assert page.locator("#bulk-count").inner_text() == "已选 2 个"
        page.fill("#bulk-note", XSS)
        page.click("#bulk-ack")
        page.wait_for_function(
            "[...document.querySelectorAll('#incident-table tbody tr[data-incident]')]"
            ".every(r => r.dataset.status === 'acknowledged')"
        )
        assert all(_status(c, i) == "acknowledged" for i in ids)
        assert page.locator("#incident-count").is_hidden()
        assert page.locator("#incident-table img").count() == 0
        assert XSS in page.locator("#incident-table .alarm-note").first.inner_text()

        # resolve one as a false positive, then undo it
        one = page.locator(f"tr[data-incident='{ids[0]}']")
        one.locator("button[data-disposition=false_positive]").click()
        one.locator("button.undo").wait_for(timeout=5000)
        assert _status(c, ids[0]) == "resolved"
        one.locator("button.undo").click()
        page.wait_for_selector(f"tr[data-incident='{ids[0]}'][data-status=acknowledged]")
        assert _status(c, ids[0]) == "acknowledged"

        # the episodes of the boundary incident, and an alarm page from one of them
        boundary = next(
            i
            for i in ids
            if c.get(f"/api/v1/incidents/{i}", headers=ADMIN).json()["incident"]["kind"]
            == "cross_border"
        )
        page.click(f"tr[data-incident='{boundary}'] button.open-incident")
        links = page.locator(f"tr.episodes[data-of='{boundary}'] button[data-alarm]")
        links.first.wait_for(timeout=5000)
        assert links.count() == 2
        alarm = links.first.get_attribute("data-alarm")
        links.first.click()
        page.wait_for_selector("#tab-detail:not([hidden])")
        page.wait_for_function(
            f"document.getElementById('detail-title').textContent.includes('{alarm}')"
        )
        assert errors == []

        # phone: the list as cards, no horizontal scroll, the bulk buttons reachable
        phone = ctx.new_page()
        phone.set_viewport_size({"width": 390, "height": 844})
        phone.goto(f"{base}/")
        phone.wait_for_selector("body[data-ready='1']", timeout=15000)
        phone.click("button[data-tab=incidents]")
        phone.locator("#incident-table tbody tr[data-incident]").first.wait_for(timeout=5000)
        assert phone.evaluate("document.documentElement.scrollWidth <= innerWidth")
        for sel in ("#bulk-all", "#bulk-ack"):
            b = phone.locator(sel).bounding_box()
            assert b and b["x"] >= 0 and b["x"] + b["width"] <= 390, (sel, b)
        box = phone.locator("#incident-table tbody tr[data-incident] button.resolve").first
        bb = box.bounding_box()
        assert bb and bb["x"] + bb["width"] <= 390
        phone.screenshot(path=str(SHOTS / "incidents-zh-390.png"), full_page=True)
        ctx.close()
