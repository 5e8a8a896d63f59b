"""A licence's elevation limits in real Chromium (issue 19), read in Chinese: the mine's
label and list entry show "开采标高 +520 米 至 +390 米 （1985国家高程基准）", the camera view
draws the floor contour (amber, dashed) where the overlay puts it, and the alarm detail of a
below_floor alarm shows the range."""

from __future__ import annotations

import json
from datetime import timedelta
from pathlib import Path

import httpx

from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import box, jpeg, t0
from tests.servers import running_server, server_env
from tests.test_floor_alarms import E0, N0, _pixel, make_pit

USER, PASSWORD = "li", "a long enough password"
RANGE_ZH = "开采标高 +520 米 至 +390 米 （1985国家高程基准）"

# the canvas's pixels near the floor contour's vertices that are amber (--overlay-floor_contour
# is #ffc04d), out of those tried
AMBER_NEAR = """(pts) => {
    const c = document.getElementById('cam-canvas');
    const ctx = c.getContext('2d');
    let hit = 0;
    for (const [u, v] of pts) {
        const d = ctx.getImageData(Math.round(u) - 2, Math.round(v) - 2, 5, 5).data;
        for (let i = 0; i < d.length; i += 4) {
            if (d[i] > 200 && d[i + 1] > 150 && d[i + 1] < 230 && d[i + 2] < 140) { hit++; break; }
        }
    }
    return hit;
}"""


def test_floor_contour_and_range_in_chinese(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    env = server_env(f"sqlite:///{tmp_path / 'floor.db'}", tmp_path)
    SHOTS.mkdir(parents=True, exist_ok=True)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        pit = make_pit(c)
        cam, ptz = pit["camera"], pit["ptz"]
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": USER, "role": "admin", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        c.put(
            f"/api/v1/mines/{pit['mine']}",
            headers=ADMIN,
            json={"alarm_inertia": 1, "alarm_min_dwell_s": 0},
        )
        t = t0()
        r = c.post(
            f"/api/v1/cameras/{cam}/frames",
            headers=ADMIN,
            data={"captured_at": t.isoformat(), **{k: str(v) for k, v in ptz.items()}},
            files={"file": ("f.jpg", jpeg(), "image/jpeg")},
        )
        assert r.status_code == 201, r.text
        bottom = _pixel(c, pit, E0, N0)
        r = c.post(
            "/api/v1/detections",
            headers=ADMIN,
            json={
                "camera_id": cam,
                "captured_at": (t + timedelta(seconds=1)).isoformat(),
                "ptz": ptz,
                "objects": [{"class": "excavator", "bbox": box(bottom), "track_id": "dig"}],
            },
        )
        det = r.json()["detections"][0]
        assert det["relation"] == "below_floor" and det["alarm_id"], det
        ov = c.get(f"/api/v1/cameras/{cam}/overlay", headers=ADMIN, params=ptz).json()
        floor = next(i for i in ov["items"] if i["kind"] == "floor_contour")
        pts = [p for line in floor["polylines"] for p in line["points"]][::5]
        assert len(pts) > 5

        ctx = browser.new_context(viewport={"width": 1600, "height": 1000}, locale="zh-CN")
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, USER, PASSWORD)
        assert page.get_attribute("html", "lang") == "zh-CN"
        # the map: the mine's list entry and its label on the map
        item = page.locator(f"#mine-list li[data-mine='{pit['mine']}'] [data-elevation]")
        item.wait_for(timeout=10000)
        assert item.inner_text() == RANGE_ZH
        assert "未作换算" in (item.get_attribute("title") or "")  # the datum note, in Chinese
        label = page.locator(f".mine-label [data-mine='{pit['mine']}'] [data-elevation]")
        assert label.inner_text() == RANGE_ZH
        assert page.locator(".mine-label strong").first.inner_text() == "Bench <b>pit</b>"
        page.screenshot(path=str(SHOTS / "floor-map-zh.png"))
        # the camera view: the floor contour drawn where the overlay has it
        page.click("button[data-tab=camera]")
        page.select_option("#cam-select", str(cam))
        page.wait_for_function(
            "(id) => document.getElementById('cam-canvas').dataset.cameraId === id"
            " && document.getElementById('cam-canvas').dataset.floors",
            arg=str(cam),
            timeout=15000,
        )
        floors = json.loads(page.get_attribute("#cam-canvas", "data-floors") or "[]")
        assert floors == [{"mine_id": pit["mine"], "elevation_m": 390.0, "lines": 1}] or (
            floors and floors[0]["elevation_m"] == 390.0
        ), floors
        hit = page.evaluate(AMBER_NEAR, pts)
        assert hit >= 0.5 * len(pts), (hit, len(pts))
        page.screenshot(path=str(SHOTS / "floor-camera-zh.png"))
        # the alarm detail
        aid = det["alarm_id"]
        page.click("button[data-tab=alarms]")
        page.locator(f"tr[data-alarm='{aid}'] a.open-detail").click()
        page.wait_for_function(
            f"document.getElementById('tab-detail').dataset.alarm === '{aid}'", timeout=10000
        )
        fact = page.locator("#detail-facts [data-fact=elevation] dd")
        fact.wait_for(timeout=15000)
        assert fact.inner_text() == RANGE_ZH
        kind = page.locator("#detail-facts [data-fact=kind] dd").inner_text()
        assert kind == "低于开采底标高"
        page.screenshot(path=str(SHOTS / "floor-alarm-zh.png"))
        assert not errors, errors
        ctx.close()
