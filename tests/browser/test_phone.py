"""Phone (390×844, in Chinese, Asia/Shanghai) and tablet (768×1024) layout, with the
desktop (1920×1080) for contrast: no tab scrolls sideways, the map takes the width with its
mines and cameras in a drawer, the alarm list is cards whose buttons a thumb can reach, and
an alarm is acknowledged from its card. At 1920×1080 the list is still a table."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx

from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import fast_alarms, make_site, post_frame, raise_alarm
from tests.servers import running_server, server_env

USER, PASSWORD = "root", "a long enough password"
SIZES: dict[str, dict[str, Any]] = {
    "phone": {
        "viewport": {"width": 390, "height": 844},
        "locale": "zh-CN",
        "timezone_id": "Asia/Shanghai",
        "has_touch": True,
        "is_mobile": True,
    },
    "tablet": {"viewport": {"width": 768, "height": 1024}, "locale": "en-GB", "has_touch": True},
    "desktop": {"viewport": {"width": 1920, "height": 1080}, "locale": "en-GB"},
}
CATALOGUE = {
    "zh-CN": json.loads((ROOT / "static/i18n/zh-CN.json").read_text(encoding="utf-8")),
    "en-GB": json.loads((ROOT / "static/i18n/en.json").read_text(encoding="utf-8")),
}

# the page is no wider than the screen
NO_SIDEWAYS = "() => [document.documentElement.scrollWidth, innerWidth]"
# each visible button of the alarm cards, scrolled to the middle of the screen: inside the
# screen, at least 44 px tall, and what a tap at its centre hits is the button itself
THUMB = """() => Array.from(document.querySelectorAll('#alarm-table tbody tr:not([hidden]) button'))
  .filter((b) => b.offsetParent !== null)
  .map((b) => {
    b.scrollIntoView({ block: 'center', inline: 'nearest' });
    const r = b.getBoundingClientRect();
    const hit = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
    return { text: b.textContent, left: r.left, right: r.right, top: r.top, bottom: r.bottom,
      height: r.height, hits: hit === b || b.contains(hit),
      hitIs: hit ? hit.tagName + '#' + hit.id + '.' + hit.className : null };
  })"""


def scene(c: httpx.Client) -> dict[str, Any]:
    """A site with a fresh frame and three open alarms; an admin to sign in with."""
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    alarms = [raise_alarm(c, s, f"m-{k}")["alarm_id"] for k in range(3)]
    assert all(alarms), alarms
    r = c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": USER, "role": "admin", "password": PASSWORD},
    )
    assert r.status_code == 201, r.text
    return {"site": s, "alarms": alarms}


def test_phone_tablet_and_desktop_layout(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """At each size (one server for the three): every tab fits the width; the map is ≥ 90 %
    of it and its drawer opens and closes (phone, tablet); the alarm cards' buttons are inside
    the screen, tall enough and hit by a tap at their centre; acknowledge works from a card;
    the desktop keeps the table."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    env = server_env(f"sqlite:///{tmp_path / 'phone.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        ids = scene(c)
        for k, size in enumerate(SIZES):
            # a fresh frame: the camera is online, the age of its frame counts in seconds
            post_frame(c, ids["site"], datetime.now(UTC).replace(microsecond=0))
            check_size(browser, base, c, ids["site"].camera_id, ids["alarms"][k], size)


def check_size(browser, base: str, c: httpx.Client, camera: int, alarm: int, size: str) -> None:  # type: ignore[no-untyped-def]
    """The checks at one size; `alarm` (open) is acknowledged from its card."""
    opts = SIZES[size]
    words = CATALOGUE[opts["locale"]]
    narrow = size != "desktop"
    ctx = browser.new_context(**opts)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    sign_in(page, base, USER, PASSWORD)
    width = opts["viewport"]["width"]

    # the map: (nearly) the whole width; the side panel a drawer on narrow screens
    page.wait_for_function("document.querySelector('#camera-list li[data-camera]')")
    box = page.locator("#map").bounding_box()
    assert box is not None
    toggle, side = page.locator("#side-toggle"), page.locator("#side")
    if narrow:
        assert box["width"] >= 0.9 * width, box
        assert side.is_hidden() and toggle.is_visible()
        assert toggle.bounding_box()["height"] >= 44
        page.screenshot(path=str(SHOTS / f"phone-{size}-map.png"))
        toggle.click()
        assert side.is_visible() and toggle.get_attribute("aria-expanded") == "true"
        assert toggle.inner_text() == words["phone.drawer_close"]
        # the camera's state and the age of its last frame, shown (no hover on a phone),
        # counting up by the second
        li = f"#camera-list li[data-camera='{camera}']"
        page.wait_for_function(f"document.querySelector(`{li}`).dataset.health === 'online'")
        age = page.locator(f"{li} .age")
        assert age.is_visible()
        seconds = age.evaluate("(e) => Number(e.textContent.match(/\\d+/g).at(-1))")
        page.wait_for_function(
            "([sel, was]) => Number(document.querySelector(sel).textContent"
            ".match(/\\d+/g).at(-1)) > was",
            arg=[f"{li} .age", seconds],
            timeout=5000,
        )
        page.screenshot(path=str(SHOTS / f"phone-{size}-drawer.png"))
        sb = side.bounding_box()
        assert sb is not None and sb["x"] >= 0 and sb["x"] + sb["width"] <= width + 0.5
        toggle.click()
        assert side.is_hidden() and toggle.get_attribute("aria-expanded") == "false"
    else:
        assert side.is_visible() and toggle.is_hidden()
    sw, iw = page.evaluate(NO_SIDEWAYS)
    assert sw <= iw, ("map", sw, iw)

    # every tab: nothing wider than the screen; the tab bar itself stays on screen
    tabs = [
        b.get_attribute("data-tab") for b in page.locator("#tabs button").all() if b.is_visible()
    ]
    assert {"map", "alarms", "camera", "charts", "admin"} <= set(tabs), tabs
    for tab in tabs:
        button = page.locator(f"#tabs button[data-tab='{tab}']")
        button.scroll_into_view_if_needed()
        button.click()
        page.locator(f"#tab-{tab}").wait_for(state="visible")
        page.wait_for_timeout(300)
        sw, iw = page.evaluate(NO_SIDEWAYS)
        assert sw <= iw, (tab, sw, iw)
        bb = button.bounding_box()
        assert bb is not None and bb["y"] + bb["height"] <= opts["viewport"]["height"] + 0.5
        assert bb["height"] >= 44 or not narrow, (tab, bb)
        page.screenshot(path=str(SHOTS / f"phone-{size}-{tab}.png"))

    # the alarm list: cards on narrow screens, the table on the desktop
    page.click("#tabs button[data-tab='alarms']")
    row = page.locator(f"#alarm-table tr[data-alarm='{alarm}']")
    row.wait_for()
    layout = page.evaluate("""() => {
        const tr = document.querySelector('#alarm-table tbody tr');
        const head = document.querySelector('#alarm-table thead');
        return { row: getComputedStyle(tr).display, head: head.getBoundingClientRect().height,
                 labels: [...tr.cells].map((td) => td.dataset.label) };
    }""")
    heads = [words[k] for k in ("alarms.col_id", "alarms.col_kind", "alarms.col_status")]
    assert layout["labels"][:3] == heads, layout  # each cell says which column it is
    if not narrow:
        assert layout["row"] == "table-row" and layout["head"] > 10, layout
    else:
        assert layout["row"] == "grid" and layout["head"] <= 1, layout
        buttons = page.evaluate(THUMB)
        assert len(buttons) >= 3 * 2, buttons  # acknowledge (if open), two dispositions
        for b in buttons:
            assert b["left"] >= 0 and b["right"] <= width + 0.5, b
            assert b["top"] >= 0 and b["bottom"] <= opts["viewport"]["height"], b
            assert b["height"] >= 44, b
            assert b["hits"], b  # not under the tab bar or anything else
        # the card's labels are drawn (the header row is hidden)
        before = page.evaluate(
            "() => getComputedStyle(document.querySelector('#alarm-table tbody td'),"
            " '::before').content"
        )
        assert words["alarms.col_id"] in before, before
    row.scroll_into_view_if_needed()
    page.screenshot(path=str(SHOTS / f"phone-{size}-cards.png"))
    row.locator("input.note").fill("crew on the way")
    row.locator("button.ack").click()
    page.locator(f"#alarm-table tr[data-alarm='{alarm}'] .st-acknowledged").wait_for(timeout=5000)
    got = c.get(f"/api/v1/alarms/{alarm}", headers=ADMIN).json()["alarm"]
    assert got["status"] == "acknowledged" and got["note"] == "crew on the way", got
    sw, iw = page.evaluate(NO_SIDEWAYS)
    assert sw <= iw, ("acknowledged", sw, iw)

    # the alarm page, opened from a card, fits too
    page.locator(f"#alarm-table tr[data-alarm='{alarm}'] a.open-detail").click()
    page.locator("#tab-detail").wait_for(state="visible")
    page.wait_for_timeout(500)
    sw, iw = page.evaluate(NO_SIDEWAYS)
    page.screenshot(path=str(SHOTS / f"phone-{size}-detail.png"), full_page=True)
    assert sw <= iw, ("detail", sw, iw)
    assert errors == [], errors
    ctx.close()
