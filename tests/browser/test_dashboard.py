"""The dashboard in real Chromium (Playwright) against a real `pitwatch serve`."""

from __future__ import annotations

from pathlib import Path

import httpx

from tests.browser.conftest import SHOTS, XSS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import (
    PTZ,
    batch,
    box,
    fast_alarms,
    jpeg,
    make_site,
    post_frame,
    raise_alarm,
    t0,
)
from tests.servers import running_server, server_env


def test_sign_in_map_live_alarm_workflow_and_camera_view(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Sign in; mines and cameras on the map; an alarm appears live and is handled; the
    camera canvas has the boundary drawn; the XSS mine name is text; no console errors."""
    tiles = "Tianditu|https://t0.tianditu.gov.cn/img_w/wmts?tk=KEY&x={x}&y={y}&l={z}|Tianditu"
    env = server_env(f"sqlite:///{tmp_path / 'ui.db'}", tmp_path, PITWATCH_TILE_LAYERS=tiles)
    SHOTS.mkdir(parents=True, exist_ok=True)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = make_site(c)
        fast_alarms(c, s.mine_id)
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "chen", "role": "supervisor", "password": "a long enough password"},
        )
        assert r.status_code == 201, r.text
        shot_at = t0()  # the frame and the alarm's detection share a time (boxes within 5 s)
        post_frame(c, s, shot_at)
        page = browser.new_page(viewport={"width": 1600, "height": 900})
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        dialogs: list[str] = []
        page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
        page.goto(f"{base}/")
        page.fill("input[name=username]", "chen")
        page.fill("input[name=password]", "a long enough password")
        page.click("button[type=submit]")
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        # two licences and the zone are drawn; the camera is a marker
        assert page.locator(".leaflet-overlay-pane path").count() >= 3
        assert page.locator("#mine-list li").count() == 2
        assert page.locator("#mine-list").get_by_text(XSS).count() == 1  # text, not an image
        assert page.locator("#f-mine option", has_text=XSS).count() == 1
        assert page.locator("img[src=x]").count() == 0
        assert page.locator("path.camera-wedge").count() == 1  # its view direction
        assert "270°" in page.inner_text("#camera-list")
        base_layers = page.inner_text(".leaflet-control-layers-base")
        assert "Tianditu" in base_layers and "Hillshade" in base_layers
        page.wait_for_function(
            "[...document.querySelectorAll('.leaflet-image-layer')].every(i => i.complete)"
        )
        page.screenshot(path=str(SHOTS / "map.png"))

        page.click("button[data-tab=alarms]")
        alarm_id = raise_alarm(c, s, "ui", at=shot_at)["alarm_id"]
        row = page.locator(f"tr[data-alarm='{alarm_id}']")
        row.wait_for(timeout=2000)  # live over /events, no reload
        # kind and status as the vocabulary labels them, the wire values in attributes
        assert "cross-border" in row.inner_text() and "open" in row.inner_text()
        assert row.locator("td[data-kind='cross_border']").count() == 1
        assert page.inner_text("#alarm-count") == "1 shown"  # the live row is counted
        # on the map: a marker, the mine turns red, the badge counts it
        assert page.locator(".alarm-marker").count() == 1
        assert page.inner_text("#open-count") == "1"
        assert page.locator(".leaflet-overlay-pane path[stroke='#ff5a5a']").count() == 1
        row.locator("button.ack").click()
        page.locator(f"tr[data-alarm='{alarm_id}'] .st-acknowledged").wait_for(timeout=5000)
        page.locator(f"tr[data-alarm='{alarm_id}'] button[data-disposition=false_positive]").click()
        page.locator(f"tr[data-alarm='{alarm_id}'] .st-resolved").wait_for(timeout=5000)
        page.wait_for_function("document.querySelectorAll('.alarm-marker').length === 0")
        assert page.inner_text("#open-count") == "0"
        assert page.locator(".leaflet-overlay-pane path[stroke='#ff5a5a']").count() == 0
        got = c.get(f"/api/v1/alarms/{alarm_id}", headers=ADMIN).json()
        assert got["alarm"]["disposition"] == "false_positive"
        assert [e["actor"] for e in got["audit"]][-2:] == ["user:chen", "user:chen"]

        page.screenshot(path=str(SHOTS / "alarms.png"))
        # alarm detail: evidence, mini map, audit trail
        page.locator(f"tr[data-alarm='{alarm_id}'] a.open-detail").click()
        page.wait_for_function(
            "document.getElementById('detail-evidence').complete"
            " && document.getElementById('detail-evidence').naturalWidth === 1920",
            timeout=10000,
        )
        assert page.locator("#detail-audit li").count() == 3
        assert page.locator("#detail-map path").count() >= 2  # position and ellipse
        page.screenshot(path=str(SHOTS / "alarm-detail.png"))
        page.click("button[data-tab=charts]")
        page.locator(f"#chart-legend li[data-series='{s.mine_id}']").wait_for(timeout=5000)
        assert (
            page.locator(f"#chart-legend li[data-series='{s.mine_id}']").inner_text() == f"{XSS}: 1"
        )
        page.click("button[data-tab=camera]")
        assert page.locator("#tab-map").is_hidden()
        page.wait_for_function(
            "document.getElementById('cam-info').textContent.includes('pan')", timeout=10000
        )
        green = page.evaluate("""() => {
            const c = document.getElementById('cam-canvas');
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let n = 0;
            for (let i = 0; i < d.length; i += 4) {
                if (d[i + 3] > 0 && d[i + 1] > 150 && d[i] < 120) n++;
            }
            return n;
        }""")
        assert green > 500  # the licence boundary is drawn in pixels
        red = page.evaluate("""() => {
            const c = document.getElementById('cam-canvas');
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let n = 0;
            for (let i = 0; i < d.length; i += 4) {
                if (d[i + 3] > 0 && d[i] > 230 && d[i + 1] < 110 && d[i + 2] < 110) n++;
            }
            return n;
        }""")
        assert red > 50  # the cross-border detection's box and label
        lines = page.evaluate("""() => {
            const c = document.getElementById('cam-canvas');
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let horizon = 0, sky = 0;
            for (let i = 0; i < d.length; i += 4) {
                const [r, g, b, a] = [d[i], d[i + 1], d[i + 2], d[i + 3]];
                if (a > 150 && r > 100 && r < 150 && g > 170 && g < 220 && b > 230) horizon++;
                if (a > 60 && a < 170 && r > 240 && g > 240 && b > 240) sky++;
            }
            return { horizon, sky };
        }""")
        assert lines["horizon"] > 200 and lines["sky"] > 500, lines  # horizon and skyline drawn
        page.screenshot(path=str(SHOTS / "camera.png"))
        # clicking the picture locates the pixel and marks it on the map
        cu, cv = s.px["inside"]
        box_ = page.locator("#cam-canvas").bounding_box()
        page.mouse.click(
            box_["x"] + (cu + 0.5) / 1920 * box_["width"],
            box_["y"] + (cv + 0.5) / 1080 * box_["height"],
        )
        page.wait_for_function(
            "document.getElementById('cam-pick').textContent.includes('marked')", timeout=10000
        )
        assert page.locator("path.picked-point").count() == 1
        lat = float(page.inner_text("#cam-pick").split("→ ")[1].split(",")[0])
        assert abs(lat - 46.430) < 0.001
        # and a click on the map shows where that point falls in the picture
        page.click("button[data-tab=map]")
        box_ = page.locator("#map").bounding_box()
        page.mouse.click(box_["x"] + box_["width"] * 0.45, box_["y"] + box_["height"] * 0.55)
        # (the camera that sees it best, tests/browser/test_map_pick.py): answered on the map
        page.wait_for_function(
            "document.getElementById('pick-popup')?.dataset.done === '1'", timeout=10000
        )
        assert page.inner_text("#cam-pick") == page.inner_text("#pick-popup .pick-text")
        # the camera turns: its wedge and footprint follow the new frame's PTZ, live
        r = c.post(
            f"/api/v1/cameras/{s.camera_id}/frames",
            headers=ADMIN,
            data={
                "captured_at": t0().isoformat(),
                **{k: str(v) for k, v in PTZ.items()},
                "pan": str(PTZ["pan"] + 25),
            },
            files={"file": ("f.jpg", jpeg(), "image/jpeg")},
        )
        assert r.status_code == 201, r.text
        want = f"{round((PTZ['pan'] + 25) % 360)}°"
        page.wait_for_function(
            f"document.getElementById('camera-list').textContent.includes('{want}')", timeout=5000
        )
        assert page.locator("path.camera-wedge").count() == 1
        assert dialogs == [] and errors == [], (dialogs, errors)


def test_admin_pages_and_roles(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """An admin creates a key (shown once), is told why a private webhook URL is refused,
    imports mines from a file and pairs reference points; a viewer sees no workflow buttons."""
    env = server_env(f"sqlite:///{tmp_path / 'admin.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = make_site(c)
        for name, role in (("root", "admin"), ("vera", "viewer")):
            r = c.post(
                "/api/v1/users",
                headers=ADMIN,
                json={"username": name, "role": role, "password": "a long enough password"},
            )
            assert r.status_code == 201
        post_frame(c, s, t0())
        fast_alarms(c, s.mine_id)
        c.post(
            "/api/v1/detections",
            headers=ADMIN,
            json=batch(
                s, [{"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "a"}], t0()
            ),
        )
        page = browser.new_page(viewport={"width": 1600, "height": 900})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, "root", "a long enough password")
        # the cross-border detection posted before sign-in is on the map, in its colour
        dot = page.locator("path.det-marker")
        assert dot.count() == 1 and dot.get_attribute("fill") == "#ff5a5a"
        page.click("button[data-tab=admin]")
        page.fill("#key-form input[name=name]", "detector-2")
        page.click("#key-form button")
        page.wait_for_function(
            "document.getElementById('key-secret').textContent.startsWith('pwk_')"
        )
        page.locator("#key-list li", has_text="detector-2").wait_for(timeout=5000)
        page.fill("#hook-form input[name=url]", "http://127.0.0.1:9/hook")
        page.click("#hook-form button")
        page.locator("#hook-form .error").wait_for(timeout=5000)
        assert "non-public address" in page.inner_text("#hook-form .error")
        gj = tmp_path / "mines.geojson"
        gj.write_text(
            '{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": '
            '{"name": "Imported pit", "licence_no": "IMP-1"}, "geometry": {"type": "Polygon",'
            ' "coordinates": [[[8.07, 46.44], [8.08, 46.44], [8.08, 46.45], [8.07, 46.44]]]}}]}'
        )
        page.set_input_files("#import-form input[type=file]", str(gj))
        page.click("#import-go")
        page.wait_for_function(
            "document.getElementById('import-result').textContent.includes('imported')"
        )
        assert c.get("/api/v1/mines", headers=ADMIN).json()["items"][-1]["licence_no"] == "IMP-1"
        # reference-point tool: a pixel in the picture, then the point on the map
        page.click("button[data-tab=camera]")
        page.wait_for_function("document.getElementById('cam-info').textContent.includes('pan')")
        page.locator("#cam-canvas").click(position={"x": 300, "y": 300})
        page.click("button[data-tab=map]")
        page.mouse.click(500, 400)
        page.click("button[data-tab=admin]")
        assert page.locator("#rp-list li").count() == 1
        page.click("#rp-fit")
        page.wait_for_function(
            "document.getElementById('rp-result').textContent.includes('refused')"
        )
        assert "needs at least 2 points" in page.inner_text("#rp-result")
        page.screenshot(path=str(SHOTS / "admin.png"))
        # a viewer: no admin tab, no workflow buttons. Their page gets another colour for
        # cross-border detections: the map and its legend take it from the CSS palette
        viewer = browser.new_page()
        viewer.goto(f"{base}/")
        viewer.evaluate(
            "document.documentElement.style.setProperty('--relation-cross_border', '#123456')"
        )
        viewer.fill("input[name=username]", "vera")
        viewer.fill("input[name=password]", "a long enough password")
        viewer.click("button[type=submit]")
        viewer.wait_for_selector("body[data-ready='1']", timeout=15000)
        assert viewer.locator("path.det-marker").get_attribute("fill") == "#123456"
        swatch = viewer.locator("#map-legend [data-relation=cross_border] .sw")
        assert swatch.evaluate("e => getComputedStyle(e).backgroundColor") == "rgb(18, 52, 86)"
        viewer.click("button[data-tab=alarms]")
        assert viewer.locator("#admin-tab").is_hidden()
        assert viewer.locator("#alarm-table tr[data-alarm]").count() == 1
        assert viewer.locator("#alarm-table button.ack").is_hidden()
        assert errors == []


def test_fresh_install_with_no_data_signs_in(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """No DEM, mine or camera yet: the page still comes up, without errors."""
    env = server_env(f"sqlite:///{tmp_path / 'empty.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "first", "role": "admin", "password": "a long enough password"},
        )
        assert r.status_code == 201
        page = browser.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        sign_in(page, base, "first", "a long enough password")
        assert page.locator("#mine-list li").count() == 0
        assert errors == []
