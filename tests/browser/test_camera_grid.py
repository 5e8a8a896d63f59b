"""The camera grid in real Chromium: nine cameras, two of them sending a frame with a located
detection every 200 ms. Every cell shows its own camera's picture with only its own boxes,
follows its new frames, opens its camera alone when clicked; 3×3 fits a 1920×1080 screen
without scrolling and a 390×844 phone gets one column."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx

from tests.browser.conftest import SHOTS, sign_in
from tests.browser.test_camera_view import (
    PTZ_B,
    SETTLED,
    Feed,
    foreign_boxes,
    jpeg_id,
    owner,
)
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import PTZ, SPOTS, box, jpeg, make_site
from tests.servers import running_server, server_env
from tests.test_spatial_api import CAL

USER, PASSWORD = "root", "a long enough password"
NAMES = [f"Tower {x}" for x in "ABCDEFGHI"]
ZH = json.loads((ROOT / "static" / "i18n" / "zh-CN.json").read_text(encoding="utf-8"))
EN = json.loads((ROOT / "static" / "i18n" / "en.json").read_text(encoding="utf-8"))

# every picture drawn in a cell, as the page saw it then: the cell's camera, the canvas's
RECORDER = """() => {
    window.__cells = [];
    for (const cell of document.querySelectorAll('#cam-grid .cam-cell')) {
        const canvas = cell.querySelector('canvas');
        new MutationObserver(() => {
            window.__cells.push({
                cell: cell.dataset.cameraId, camera: canvas.dataset.cameraId,
                frame: canvas.dataset.frameId, boxes: canvas.dataset.boxes,
                img: cell.querySelector('img').getAttribute('src'),
            });
        }).observe(canvas, { attributes: true, attributeFilter: ['data-boxes'] });
    }
}"""

CELLS = """() => [...document.querySelectorAll('#cam-grid .cam-cell')].map((cell) => {
    const canvas = cell.querySelector('canvas');
    const r = cell.getBoundingClientRect();
    return {
        cell: cell.dataset.cameraId, camera: canvas.dataset.cameraId ?? null,
        frame: canvas.dataset.frameId ?? null, boxes: canvas.dataset.boxes ?? null,
        img: cell.querySelector('img').getAttribute('src'),
        name: cell.querySelector('.cam-cell-name').textContent,
        time: cell.querySelector('figcaption time').textContent,
        health: cell.querySelector('.cam-cell-health').textContent,
        empty: cell.querySelector('.cam-cell-empty').hidden ? null
            : cell.querySelector('.cam-cell-empty').textContent,
        x: r.x, y: r.y, w: r.width, h: r.height,
    };
})"""

PAGE = """() => { const d = document.documentElement;
    return { sw: d.scrollWidth, sh: d.scrollHeight, iw: innerWidth, ih: innerHeight }; }"""


def scene(c: httpx.Client, base: str) -> tuple[dict[int, dict[str, Any]], list[int], datetime]:
    """Nine cameras on one mast: A and B fed live (the feed's set-up), C-G with one fresh
    frame, H with one frame 30 min old, I with none. The fed cameras, all ids in order, and
    the feed's first capture time."""
    s = make_site(c)
    a = s.camera_id
    r = c.put(f"/api/v1/cameras/{a}", headers=ADMIN, json={"name": NAMES[0]})
    assert r.status_code == 200, r.text
    cam = r.json()
    keep = ("latitude", "longitude", "mast_height_m", "image_width", "image_height")
    ids = [a]
    for name in NAMES[1:]:
        r = c.post(
            "/api/v1/cameras",
            headers=ADMIN,
            json={
                "name": name,
                **{k: cam[k] for k in keep},
                "dem_id": cam["dem_id"],
                "mine_ids": cam["mine_ids"],
            },
        )
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
        r = c.post(f"/api/v1/cameras/{ids[-1]}/calibrations", headers=ADMIN, json=CAL)
        assert r.status_code == 201, r.text
    b = ids[1]
    far = c.post(
        f"/api/v1/cameras/{b}/project",
        headers=ADMIN,
        json={"ptz": PTZ_B, "points": [list(SPOTS["far"])]},
    ).json()["results"][0]
    assert far["in_frame"] and far["visible"], far
    fed: dict[int, dict[str, Any]] = {
        a: {"ptz": PTZ, "bbox": box(s.px["inside"], 60, 40), "parity": 0, "jpeg": jpeg(seed=1)},
        b: {"ptz": PTZ_B, "bbox": box((far["u"], far["v"]), 60, 40), "parity": 1},
    }
    fed[b]["jpeg"] = jpeg(seed=2)
    now = datetime.now(UTC).replace(microsecond=0)
    for k, cid in enumerate(ids[2:8]):
        at = now - timedelta(minutes=30) if k == 5 else now
        r = c.post(
            f"/api/v1/cameras/{cid}/frames",
            headers=ADMIN,
            data={"captured_at": at.isoformat(), **{q: str(v) for q, v in PTZ.items()}},
            files={"file": ("f.jpg", jpeg(seed=10 + k), "image/jpeg")},
        )
        assert r.status_code == 201, r.text
    r = c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": USER, "role": "admin", "password": PASSWORD},
    )
    assert r.status_code == 201, r.text
    return fed, ids, now - timedelta(minutes=20)


def open_grid(page) -> None:  # type: ignore[no-untyped-def]
    """The camera tab in grid mode, every cell with a camera's picture drawn (or its note)."""
    page.click("button[data-tab=camera]")
    page.click("#cam-modes button[data-mode=grid]")
    page.wait_for_function(
        """() => { const cells = [...document.querySelectorAll('#cam-grid .cam-cell')];
            return cells.length === 9 && cells.every((c) =>
                c.querySelector('canvas').dataset.frameId
                || !c.querySelector('.cam-cell-empty').hidden); }""",
        timeout=20000,
    )


def check_cells(cells: list[dict[str, Any]], fed: dict[int, dict[str, Any]], feed: Feed,
                ids: list[int], cat: dict[str, str]) -> None:  # fmt: skip
    """Each cell shows its own camera: the canvas says so, its boxes are that camera's own
    (none for cameras that sent no detection), its picture is that camera's frame."""
    by = {int(x["cell"]): x for x in cells}
    assert list(by) == ids, cells  # one cell per camera, in the camera list's order
    for k, cid in enumerate(ids):
        x = by[cid]
        assert x["name"] == NAMES[k], x
        if cid == ids[8]:  # no frame at all
            assert x["frame"] is None and x["empty"] == cat["camera.no_frame_yet"], x
            assert x["health"] == cat["camera.health_offline"], x
            continue
        assert x["camera"] == str(cid), x
        assert jpeg_id(x["img"]) == x["frame"], x  # the picture and the boxes of one frame
        assert x["time"], x
        if cid in fed:
            assert foreign_boxes(fed, cid, x["boxes"]) == [], x
            assert owner(feed, fed, x["frame"]) == cid, x
        else:
            assert json.loads(x["boxes"]) == [], x  # no detection of its own: no box
            want = "camera.health_offline" if cid == ids[7] else "camera.health_online"
            assert x["health"] == cat[want], x


def test_grid_of_live_cameras(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Nine cells, two following frames posted every 200 ms: own pictures, own boxes only,
    live updates, a click opens the camera; 3×3 without scrolling at 1920×1080, one column
    at 390×844 in zh-CN."""
    env = server_env(f"sqlite:///{tmp_path / 'grid.db'}", tmp_path)
    SHOTS.mkdir(parents=True, exist_ok=True)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        fed, ids, start = scene(c, base)
        feed = Feed(base, fed, start)
        with httpx.Client(base_url=base, timeout=60) as c2:
            for cid in fed:
                feed.post(c2, cid)
        feed.k = 1
        a, b = ids[0], ids[1]

        ctx = browser.new_context(viewport={"width": 1920, "height": 1080})
        page = ctx.new_page()
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, USER, PASSWORD)
        open_grid(page)
        page.evaluate(RECORDER)
        cells = page.evaluate(CELLS)
        check_cells(cells, fed, feed, ids, EN)
        # 3×3, all on screen, no scrolling
        assert len({round(x["x"]) for x in cells}) == 3, cells
        assert len({round(x["y"]) for x in cells}) == 3, cells
        for x in cells:
            assert x["x"] >= 0 and x["x"] + x["w"] <= 1920, x
            assert x["y"] >= 0 and x["y"] + x["h"] <= 1080, x
        size = page.evaluate(PAGE)
        assert size["sh"] <= size["ih"] and size["sw"] <= size["iw"], size
        assert min(x["w"] for x in cells) > 400, cells  # the pictures use the screen
        first = {int(x["cell"]): x["frame"] for x in cells}

        feed.thread.start()
        try:
            # both fed cells follow their camera's new frames, more than once
            for _ in range(2):
                page.wait_for_function(
                    """([ids, was]) => ids.every((id, k) => document.querySelector(
                        `#cam-grid canvas[data-camera-id="${id}"]`).dataset.frameId !== was[k])""",
                    arg=[[a, b], [first[a], first[b]]],
                    timeout=10000,
                )
                now = {int(x["cell"]): x["frame"] for x in page.evaluate(CELLS)}
                first = {**first, a: now[a], b: now[b]}
            page.wait_for_timeout(1500)
            check_cells(page.evaluate(CELLS), fed, feed, ids, EN)
            page.screenshot(path=str(SHOTS / "camera-grid-1920.png"))
            draws = page.evaluate("window.__cells")
            assert sum(d["cell"] == str(a) for d in draws) >= 2, draws
            assert sum(d["cell"] == str(b) for d in draws) >= 2, draws
            for d in draws:  # every picture ever drawn in a cell was its own camera's
                assert d["camera"] == d["cell"], d
                cid = int(d["cell"])
                assert jpeg_id(d["img"]) == d["frame"], d
                if cid in fed:
                    assert foreign_boxes(fed, cid, d["boxes"]) == [], d
                    assert owner(feed, fed, d["frame"]) == cid, d
                else:
                    assert json.loads(d["boxes"]) == [], d
            # a click on B's cell opens B alone
            page.click(f"#cam-grid .cam-cell[data-camera-id='{b}']")
            page.wait_for_function(SETTLED, arg=str(b), timeout=10000)
            assert page.input_value("#cam-select") == str(b)
            assert page.is_visible("#cam-single") and not page.is_visible("#cam-grid")
            pressed = page.get_attribute("#cam-modes button[data-mode=single]", "aria-pressed")
            assert pressed == "true"
            shown = page.evaluate("document.getElementById('cam-canvas').dataset.boxes")
            assert foreign_boxes(fed, b, shown) == [], shown
            assert errors == [], errors
            ctx.close()

            # a phone, in Chinese: one column, no sideways scrolling, live, a tap opens
            ctx = browser.new_context(
                viewport={"width": 390, "height": 844},
                locale="zh-CN",
                timezone_id="Asia/Shanghai",
                is_mobile=True,
                has_touch=True,
            )
            page = ctx.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            sign_in(page, base, USER, PASSWORD)
            open_grid(page)
            cells = page.evaluate(CELLS)
            check_cells(cells, fed, feed, ids, ZH)
            assert len({round(x["x"]) for x in cells}) == 1, cells
            assert all(x["w"] >= 340 and x["x"] + x["w"] <= 390 for x in cells), cells
            size = page.evaluate(PAGE)
            assert size["sw"] <= 390, size
            was = next(x["frame"] for x in cells if x["cell"] == str(a))
            page.wait_for_function(
                """([id, was]) => document.querySelector(
                    `#cam-grid canvas[data-camera-id="${id}"]`).dataset.frameId !== was""",
                arg=[a, was],
                timeout=10000,
            )
            page.screenshot(path=str(SHOTS / "camera-grid-390.png"))
            page.screenshot(path=str(SHOTS / "camera-grid-390-full.png"), full_page=True)
            page.locator(f"#cam-grid .cam-cell[data-camera-id='{ids[5]}']").tap()
            page.wait_for_function(SETTLED, arg=str(ids[5]), timeout=10000)
            assert page.input_value("#cam-select") == str(ids[5])
            page.screenshot(path=str(SHOTS / "camera-grid-390-opened.png"))
            assert errors == [], errors
            ctx.close()
        finally:
            feed.stop.set()
            feed.thread.join(timeout=10)
        assert feed.errors == [], feed.errors[:3]
