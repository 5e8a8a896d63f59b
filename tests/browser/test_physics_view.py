"""Physics in the dashboard (issue 21), in real Chromium at 1920×1080 and 390×844, zh-CN in
Asia/Shanghai: a box too large for its class is drawn grey, dashed and faint, with its
verdict and measured size on the picture and its reason under it, beside a plausible box in
its relation's colour; on the alarm page a supervisor adds the machine to the template
library ("加入模板") and the library lists it; a viewer has no such button."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest

from tests.browser.conftest import SHOTS, watch_errors
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import PTZ, Site, batch, box, fast_alarms, make_site, t0
from tests.servers import running_server, server_env

ZH = json.loads((ROOT / "static/i18n/zh-CN.json").read_text("utf-8"))
ZONE = "Asia/Shanghai"
PASSWORD = "a long enough password"

# the canvas pixels of a box's top edge (the overlay canvas is transparent off its
# drawings): per column the strongest alpha, with its colour, over `n` rows from the edge's
# row down (inside the line, clear of the label above the box)
EDGE = """([x1, x2, y, n]) => {
    const c = document.getElementById('cam-canvas');
    const d = c.getContext('2d').getImageData(0, y, c.width, n).data;
    const out = [];
    for (let x = Math.ceil(x1); x <= Math.floor(x2); x++) {
        let best = [0, 0, 0, 0];
        for (let r = 0; r < n; r++) {
            const i = (r * c.width + x) * 4;
            if (d[i + 3] > best[3]) best = [d[i], d[i + 1], d[i + 2], d[i + 3]];
        }
        out.push(best);
    }
    return out;
}"""


def painted(boxes: list[list[float]]) -> bytes:
    """A 1920x1080 frame of dark ground with a construction-yellow block in each box."""
    img = np.full((1080, 1920, 3), 55, np.uint8)
    img[540:, :] = (45, 60, 70)
    for x1, y1, x2, y2 in boxes:
        img[int(y1) : int(y2) + 1, int(x1) : int(x2) + 1] = (0, 190, 250)
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 92])[1].tobytes()


def scene(c: httpx.Client) -> tuple[Site, dict[str, Any], dict[str, Any]]:
    """One frame with a plausible excavator across the licence edge (it opens an alarm)
    and a 'truck' 40x24 px at 2.7 km, some 60 m wide (too large: stored, no alarm)."""
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    real = box(s.px["cross"], 8, 5)
    huge = box(s.px["inside"], 40, 24)
    t = t0()
    r = c.post(
        f"/api/v1/cameras/{s.camera_id}/frames",
        headers=ADMIN,
        data={"captured_at": t.isoformat(), **{k: str(v) for k, v in PTZ.items()}},
        files={"file": ("f.jpg", painted([real, huge]), "image/jpeg")},
    )
    assert r.status_code == 201, r.text
    objs = [
        {"class": "excavator", "bbox": real, "track_id": "exc-1"},
        {"class": "truck", "bbox": huge, "track_id": "blob-1"},
    ]
    r = c.post(
        "/api/v1/detections",
        headers=ADMIN,
        json=batch(s, objs, t, frame_id=r.json()["frame_id"]),
    )
    assert r.status_code == 201, r.text
    ok, bad = r.json()["detections"]
    assert ok["plausibility"] == "plausible" and ok["alarm_id"], ok
    assert bad["plausibility"] == "too_large" and bad["alarm_id"] is None, bad
    assert bad["physics"]["width_m"] > 40 and "wide" in bad["physics"]["reason"], bad
    for name, role in (("wang", "supervisor"), ("li", "viewer")):
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": name, "role": role, "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
    return s, ok, bad


def sign_in(page, base: str, user: str) -> None:  # type: ignore[no-untyped-def]
    """Sign in as `user`."""
    page.goto(f"{base}/")
    page.fill("input[name=username]", user)
    page.fill("input[name=password]", PASSWORD)
    page.click("#signin-form button[type=submit]")
    page.wait_for_selector("body[data-ready='1']", timeout=15000)


def tab(page, name: str) -> None:  # type: ignore[no-untyped-def]
    """Open a tab (scrolled into view: the phone's tab bar scrolls)."""
    button = page.locator(f"#tabs button[data-tab='{name}']")
    button.scroll_into_view_if_needed()
    button.click()
    page.locator(f"#tab-{name}").wait_for(state="visible")


def open_alarm(page, alarm_id: int) -> None:  # type: ignore[no-untyped-def]
    """Open an alarm's page from the list."""
    page.evaluate("delete document.getElementById('tab-detail').dataset.alarm")
    page.locator(f"tr[data-alarm='{alarm_id}'] a.open-detail").click()
    page.wait_for_function(
        f"document.getElementById('tab-detail').dataset.alarm === '{alarm_id}'", timeout=10000
    )


def num(x: float) -> str:
    """A value as the dashboard prints it (one decimal)."""
    return f"{x:.1f}"


@pytest.mark.parametrize("size", [(1920, 1080), (390, 844)], ids=["desktop", "phone"])
def test_implausible_box_is_greyed_and_a_crop_joins_the_templates(  # type: ignore[no-untyped-def]
    browser, tmp_path: Path, size: tuple[int, int]
) -> None:
    """The greyed box, its reason, the template button and the library."""
    env = server_env(f"sqlite:///{tmp_path / 'phys.db'}", tmp_path, PITWATCH_SITE_TIMEZONE=ZONE)
    SHOTS.mkdir(parents=True, exist_ok=True)
    tag = f"{size[0]}x{size[1]}"
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s, ok, bad = scene(c)
        ctx = browser.new_context(
            viewport={"width": size[0], "height": size[1]}, locale="zh-CN", timezone_id=ZONE
        )
        page = ctx.new_page()
        errors = watch_errors(page)
        sign_in(page, base, "wang")

        # the map: the implausible detection's marker greyed and faint, the other coloured
        page.wait_for_selector("#map path.det-implausible", timeout=15000)
        marks = page.eval_on_selector_all(
            "#map path.det-marker",
            "(ps) => ps.map((p) => ({ grey: p.classList.contains('det-implausible'),"
            " fill: p.getAttribute('fill'), opacity: Number(p.getAttribute('fill-opacity')) }))",
        )
        grey_fill = page.evaluate(
            "getComputedStyle(document.documentElement).getPropertyValue('--implausible')"
        ).strip()
        assert sorted(m["grey"] for m in marks) == [False, True], marks
        for m in marks:
            assert (m["fill"] == grey_fill) == m["grey"] and (m["opacity"] < 0.5) == m["grey"], m

        # the camera view: both boxes drawn, the implausible one greyed with its verdict
        tab(page, "camera")
        page.select_option("#cam-select", str(s.camera_id))
        page.wait_for_function(
            "(n) => JSON.parse(document.getElementById('cam-canvas').dataset.boxes ?? '[]')"
            ".length === n",
            arg=2,
            timeout=15000,
        )
        drawn = {b["id"]: b for b in json.loads(page.get_attribute("#cam-canvas", "data-boxes"))}
        assert not drawn[ok["id"]].get("greyed") and "plausibility" not in drawn[ok["id"]]
        grey = drawn[bad["id"]]
        assert grey["greyed"] is True and grey["plausibility"] == "too_large", grey
        label = grey["label"]
        assert ZH["class.truck"] in label and ZH["plausibility.too_large"] in label, label
        assert num(bad["physics"]["width_m"]) in label and "宽" in label, label
        # pixels: the plausible box's edge solid and opaque in its relation's colour (red);
        # the implausible one dashed (gaps along its edge), faint and grey
        red = page.evaluate(
            "getComputedStyle(document.documentElement).getPropertyValue('--relation-cross_border')"
        ).strip()
        assert red, "no cross_border colour"
        k = page.evaluate(
            "() => { const c = document.getElementById('cam-canvas');"
            " return Math.min(8, Math.max(1, 0.7 * 1920 / c.clientWidth)); }"
        )
        rows = max(1, int(k))
        x1, y1, x2, _ = drawn[ok["id"]]["bbox"]
        solid = page.evaluate(EDGE, [x1 + 1, x2 - 1, round(y1), rows])
        assert all(p[3] == 255 for p in solid), solid
        assert all(p[0] > 200 and p[1] < 140 for p in solid), solid  # red
        gx1, gy1, gx2, _ = drawn[bad["id"]]["bbox"]
        dashed = page.evaluate(EDGE, [gx1 + 2 * k, gx2 - 2 * k, round(gy1), rows])
        inked = [p for p in dashed if p[3] > 0]
        gaps = [p for p in dashed if p[3] == 0]
        assert inked and gaps, dashed  # dashed
        assert len(gaps) >= 0.2 * len(dashed), (len(gaps), len(dashed))
        assert all(p[3] < 200 for p in inked), inked  # faint (globalAlpha)
        assert all(max(p[:3]) - min(p[:3]) < 40 for p in inked if p[3] > 100), inked  # grey
        # the reason, under the picture, in Chinese: the verdict and the measured size (the
        # server's English sentence with the class's limits is in the box's tooltip)
        note = page.locator(f"#cam-implausible li[data-detection='{bad['id']}']")
        note.wait_for(state="visible")
        text = note.inner_text()
        assert ZH["plausibility.too_large"] in text, text
        assert f"{bad['physics']['width_m']:.1f}" in text and "wide" not in text, text
        assert page.locator(f"#cam-implausible li[data-detection='{ok['id']}']").count() == 0
        head = page.inner_text("#cam-implausible .implausible-title")
        assert head == ZH["plausibility.list_title"].replace("{n}", "1"), head
        # and as the tooltip of the greyed box
        bx = page.locator("#cam-canvas").bounding_box()
        cu, cv = (gx1 + gx2) / 2, (gy1 + drawn[bad["id"]]["bbox"][3]) / 2
        page.mouse.move(bx["x"] + cu / 1920 * bx["width"], bx["y"] + cv / 1080 * bx["height"])
        page.wait_for_function(
            "(r) => document.getElementById('cam-canvas').title.includes(r)",
            arg=bad["physics"]["reason"],
            timeout=5000,
        )
        page.locator("#cam-view").scroll_into_view_if_needed()
        page.screenshot(path=str(SHOTS / f"physics-camera-{tag}.png"))

        # the alarm page: "加入模板" by the crop, and the library lists the machine
        tab(page, "alarms")
        open_alarm(page, ok["alarm_id"])
        add = page.locator("#detail-crop-figure button.tpl-add")
        add.wait_for(state="visible")
        assert add.inner_text() == ZH["template.add"] == "加入模板"
        assert add.get_attribute("data-detection") == str(ok["id"])
        assert c.get("/api/v1/templates", headers=ADMIN).json()["items"] == []
        add.scroll_into_view_if_needed()
        add.click()
        status = page.locator("#detail-crop-figure .tpl-status[data-template-id]")
        status.wait_for(state="visible", timeout=10000)
        listed = c.get("/api/v1/templates", headers=ADMIN).json()["items"]
        assert len(listed) == 1, listed
        tp = listed[0]
        assert tp["detection_id"] == ok["id"] and tp["class"] == "excavator"
        assert tp["created_by"] == "user:wang"
        assert status.get_attribute("data-template-id") == str(tp["id"])
        want = (
            ZH["template.added"]
            .replace("{id}", str(tp["id"]))
            .replace("{cls}", ZH["class.excavator"])
            .replace("{w}", str(tp["width"]))
            .replace("{h}", str(tp["height"]))
        )
        assert status.inner_text() == want
        png = c.get(tp["png_url"], headers=ADMIN)
        sil = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_UNCHANGED)
        assert sil.shape == (tp["height"], tp["width"])
        assert add.is_disabled()  # one click, one template
        page.screenshot(path=str(SHOTS / f"physics-alarm-added-{tag}.png"))
        # the page opened again: the library already holds it, and the page says so
        tab(page, "alarms")
        open_alarm(page, ok["alarm_id"])
        add = page.locator("#detail-crop-figure button.tpl-add")
        add.wait_for(state="visible")
        assert add.is_enabled()
        add.scroll_into_view_if_needed()
        add.click()
        page.wait_for_selector("#detail-crop-figure .tpl-status.error", timeout=10000)
        err = page.inner_text("#detail-crop-figure .tpl-status.error")
        assert err.startswith(ZH["template.failed"].split("{")[0]) and f"template {tp['id']}" in err
        assert len(c.get("/api/v1/templates", headers=ADMIN).json()["items"]) == 1
        page.locator("#detail-crop-figure").scroll_into_view_if_needed()
        page.screenshot(path=str(SHOTS / f"physics-alarm-{tag}.png"))
        # (the browser logs the 409 it was answered; nothing else went wrong)
        assert [e for e in errors if "status of 409" not in e] == [], errors
        ctx.close()

        # a viewer sees the crop but no button (and its key could not add one)
        ctx = browser.new_context(
            viewport={"width": size[0], "height": size[1]}, locale="zh-CN", timezone_id=ZONE
        )
        page = ctx.new_page()
        sign_in(page, base, "li")
        tab(page, "alarms")
        open_alarm(page, ok["alarm_id"])
        page.locator("#detail-crop-figure").wait_for(state="visible", timeout=10000)
        page.wait_for_function(
            "() => document.getElementById('detail-crop').complete", timeout=10000
        )
        assert page.locator("button.tpl-add").count() == 0
        ctx.close()
