"""Site administration in the browser: zones drawn and licences edited on the map, a
camera set up with its calibration; alarm filters and paging; wall-screen layout."""

from __future__ import annotations

from pathlib import Path

import httpx

from app.rules.kinds import vocabulary
from tests.browser.conftest import SHOTS, add_user, sign_in, watch_errors
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import make_site, post_frame, raise_alarm, t0
from tests.servers import running_server, server_env

PASSWORD = "a long enough password"


def _user(c: httpx.Client, name: str, role: str) -> None:
    add_user(c, name, role, PASSWORD)


def _watch(page) -> list[str]:  # type: ignore[no-untyped-def]
    """Console errors, uncaught exceptions and server errors of a page; dialogs accepted."""
    page.on("dialog", lambda d: d.accept())
    return watch_errors(page, min_status=500)


def test_admin_draws_a_zone_edits_a_licence_and_sets_up_a_camera(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    env = server_env(f"sqlite:///{tmp_path / 'sites.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = make_site(c)
        _user(c, "root", "admin")
        post_frame(c, s, t0())
        page = browser.new_page(viewport={"width": 1600, "height": 900})
        errors = _watch(page)
        sign_in(page, base, "root", PASSWORD)
        page.click("button[data-tab=admin]")

        # a restricted zone drawn by clicking four corners on the map
        page.fill("#zone-form input[name=name]", "Water source")
        page.click("#zone-form button")
        page.locator("#edit-bar").wait_for()
        assert page.locator("#tab-map").is_visible()
        m = page.locator("#map").bounding_box()
        corners = ((0.20, 0.20), (0.30, 0.20), (0.30, 0.32), (0.20, 0.32))
        for fx, fy in corners:
            page.mouse.click(m["x"] + fx * m["width"], m["y"] + fy * m["height"])
        assert page.locator(".vertex").count() == 4
        page.click("#edit-save")
        page.locator("#admin-zone-list li", has_text="Water source").wait_for(timeout=5000)
        zone = next(
            z
            for z in c.get("/api/v1/restricted-zones", headers=ADMIN).json()["items"]
            if z["name"] == "Water source"
        )
        ring = zone["area"]["coordinates"][0]
        assert len(ring) == 5 and ring[0] == ring[-1]
        # screen right is east, screen down is south
        assert ring[1][0] > ring[0][0] and abs(ring[1][1] - ring[0][1]) < 1e-9
        assert ring[2][1] < ring[1][1] and zone["area_m2"] > 1000

        # the licence of the first mine: drag a vertex, add one at a midpoint, save
        before = c.get(f"/api/v1/mines/{s.mine_id}", headers=ADMIN).json()["licensed_area"]
        n = len(before["coordinates"][0]) - 1
        page.locator("#admin-mine-list li", has_text="AL-1").get_by_text("Edit area").click()
        page.locator("#edit-bar").wait_for()
        assert page.locator(".vertex").count() == n
        v = page.locator(".vertex").first.bounding_box()
        x, y = v["x"] + v["width"] / 2, v["y"] + v["height"] / 2
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 30, y + 20, steps=5)
        page.mouse.move(x + 60, y + 40, steps=5)
        page.mouse.up()
        page.locator(".midpoint").nth(1).click()
        assert page.locator(".vertex").count() == n + 1
        page.screenshot(path=str(SHOTS / "edit-licence.png"))
        page.click("#edit-save")
        page.locator("#tab-admin").wait_for()
        page.wait_for_function("document.querySelectorAll('#edit-bar').length === 0", timeout=5000)
        after = c.get(f"/api/v1/mines/{s.mine_id}", headers=ADMIN).json()["licensed_area"]
        for _ in range(50):
            if after != before:
                break
            page.wait_for_timeout(100)
            after = c.get(f"/api/v1/mines/{s.mine_id}", headers=ADMIN).json()["licensed_area"]
        b0, a0 = before["coordinates"][0], after["coordinates"][0]
        assert len(a0) == len(b0) + 1
        assert a0[0][0] > b0[0][0] and a0[0][1] < b0[0][1]  # moved east and south
        # one vertex inserted after the second; the ring still closes on the moved first one
        assert a0[1] == b0[1] and a0[3:-1] == b0[2:-1] and a0[-1] == a0[0]

        # a two-part licence: both parts are edited at once and it stays a MultiPolygon
        sq = [[8.060, 46.420], [8.064, 46.420], [8.064, 46.423], [8.060, 46.423], [8.060, 46.420]]
        far = [[x + 0.01, y] for x, y in sq]
        r = c.post(
            "/api/v1/mines",
            headers=ADMIN,
            json={
                "name": "Two pits",
                "licence_no": "TP-2",
                "licensed_area": {"type": "MultiPolygon", "coordinates": [[sq], [far]]},
            },
        )
        assert r.status_code == 201, r.text
        two = r.json()["id"]
        page.reload()
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        page.click("button[data-tab=admin]")
        page.locator("#admin-mine-list li", has_text="TP-2").get_by_text("Edit area").click()
        page.locator("#edit-bar").wait_for()
        assert page.locator(".vertex").count() == 8
        assert "in 2 parts" in page.inner_text("#edit-bar")
        v = page.locator(".vertex").nth(5).bounding_box()  # second part, second vertex
        x, y = v["x"] + v["width"] / 2, v["y"] + v["height"] / 2
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 20, y - 20, steps=5)
        page.mouse.up()
        page.click("#edit-save")
        page.wait_for_function("document.querySelectorAll('#edit-bar').length === 0")
        for _ in range(50):
            got = c.get(f"/api/v1/mines/{two}", headers=ADMIN).json()["licensed_area"]
            if got["coordinates"][1][0] != far:
                break
            page.wait_for_timeout(100)
        assert got["type"] == "MultiPolygon" and got["coordinates"][0] == [sq]
        moved = got["coordinates"][1][0]
        assert moved[1][0] > far[1][0] and moved[1][1] > far[1][1]  # north-east
        assert moved[0] == far[0] and moved[2:] == far[2:]

        # a camera: position picked on the map, the DEM and a watched mine chosen
        page.click("#camera-new")
        page.fill("#camera-form input[name=name]", "Tower <b>2</b>")
        page.click("#camera-pick")
        assert page.locator("#tab-map").is_visible()
        page.mouse.click(m["x"] + 0.6 * m["width"], m["y"] + 0.5 * m["height"])
        assert page.locator("#tab-admin").is_visible()
        assert page.input_value("#camera-form input[name=latitude]") != ""
        page.select_option("#camera-mines", [str(s.mine_id)])
        page.fill("#camera-form input[name=mast_height_m]", "25")
        page.click("#camera-form button:text('Save camera')")
        page.locator("#admin-camera-list li", has_text="Tower <b>2</b>").wait_for(timeout=5000)
        cam = next(
            x
            for x in c.get("/api/v1/cameras", headers=ADMIN).json()["items"]
            if x["name"] == "Tower <b>2</b>"
        )
        assert cam["mine_ids"] == [s.mine_id] and cam["mast_height_m"] == 25
        assert abs(cam["latitude"] - 46.43) < 0.05 and abs(cam["longitude"] - 8.05) < 0.08
        assert page.locator("#admin-camera-list b").count() == 0  # the name is text

        # its calibration: the template, a refused edit naming the field, then a good one
        page.select_option("#cal-camera", str(cam["id"]))
        # a new camera gets a template sized to its picture
        page.wait_for_function(
            "document.getElementById('cal-body').value.includes('\"fx1\": 1920')"
        )
        good = page.input_value("#cal-body")
        page.fill("#cal-body", good.replace('"fx1": 1920', '"fx1": -5'))
        page.click("#cal-form button")
        page.locator("#cal-form .error").wait_for(timeout=5000)
        assert "fx1" in page.inner_text("#cal-form .error")
        assert errors and all("422" in e for e in errors)  # the refused POST, logged by Chromium
        errors.clear()
        assert (
            c.get(f"/api/v1/cameras/{cam['id']}/calibrations", headers=ADMIN).json()["items"] == []
        )
        calfile = tmp_path / "cal.json"
        calfile.write_text(good.replace('"fx1": 1920', '"fx1": 2100'))
        page.set_input_files("#cal-file", str(calfile))
        page.click("#cal-form button")
        page.locator("#cal-versions li[data-version='1']").wait_for(timeout=5000)
        assert "active" in page.inner_text("#cal-versions li[data-version='1']")
        cals = c.get(f"/api/v1/cameras/{cam['id']}/calibrations", headers=ADMIN).json()["items"]
        assert len(cals) == 1 and cals[0]["intrinsics"]["fx1"] == 2100
        page.screenshot(path=str(SHOTS / "admin-sites.png"), full_page=True)

        # every tab, as a viewer too: no console errors anywhere
        for tab in ("map", "alarms", "camera", "charts", "admin"):
            page.click(f"button[data-tab={tab}]")
            page.wait_for_timeout(300)
        assert errors == [], errors


def test_alarm_filters_paging_and_wall_screen(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    env = server_env(
        f"sqlite:///{tmp_path / 'wall.db'}",
        tmp_path,
        PITWATCH_ALARM_INERTIA="1",
        PITWATCH_ALARM_MIN_DWELL_S="0",
    )
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = make_site(c)
        _user(c, "wall", "viewer")
        post_frame(c, s, t0())
        kinds = {}
        for spot in ("cross", "expired", "zone"):
            d = raise_alarm(c, s, f"t-{spot}", spot)
            assert d["alarm_id"], d
            kinds[spot] = c.get(f"/api/v1/alarms/{d['alarm_id']}", headers=ADMIN).json()["alarm"]
        page = browser.new_page(viewport={"width": 1920, "height": 1080})
        errors = _watch(page)
        page.goto(f"{base}/static/index.html?alarm_page=2")
        page.fill("input[name=username]", "wall")
        page.fill("input[name=password]", PASSWORD)
        page.click("button[type=submit]")
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        page.wait_for_function(
            "[...document.querySelectorAll('.leaflet-image-layer')].every(i => i.complete)"
        )
        page.screenshot(path=str(SHOTS / "wall-map-1080p.png"))
        # the legend and the filters come from the server's vocabulary, in its labels
        vocab = vocabulary()
        css = (ROOT / "static" / "app.css").read_text()
        coloured = [t for t in vocab["relations"] if f"--relation-{t['value']}:" in css]
        legend = page.locator("#map-legend [data-relation]")
        assert [e.get_attribute("data-relation") for e in legend.all()] == [
            t["value"] for t in coloured
        ]
        assert [e.inner_text().strip() for e in legend.all()] == [t["label"] for t in coloured]
        assert "cross_border" in [t["value"] for t in coloured]
        for sel, group in (("#f-kind", "alarm_kinds"), ("#f-status", "alarm_statuses")):
            opts = page.locator(f"{sel} option")
            got = [(o.get_attribute("value"), o.inner_text()) for o in opts.all()]
            assert got == [("", "any")] + [(t["value"], t["label"]) for t in vocab[group]]
        page.click("button[data-tab=alarms]")
        rows = page.locator("#alarm-table tr[data-alarm]")
        assert rows.count() == 2 and page.locator("#alarm-more").is_visible()
        page.click("#alarm-more")
        page.wait_for_function(
            "document.querySelectorAll('#alarm-table tr[data-alarm]').length === 3"
        )
        assert page.locator("#alarm-more").is_hidden()
        # newest first
        ids = [int(r.get_attribute("data-alarm")) for r in rows.all()]
        assert ids == sorted(ids, reverse=True)
        page.select_option("#f-kind", "expired_licence")
        page.wait_for_function(
            "document.querySelectorAll('#alarm-table tr[data-alarm]').length === 1"
        )
        assert rows.first.get_attribute("data-alarm") == str(kinds["expired"]["id"])
        page.select_option("#f-kind", "")
        page.select_option("#f-mine", str(s.mine_id))
        page.wait_for_function(
            "document.querySelectorAll('#alarm-table tr[data-alarm]').length === 1"
        )
        assert rows.first.get_attribute("data-alarm") == str(kinds["cross"]["id"])
        page.select_option("#f-mine", "")
        page.fill("#f-since", "2999-01-01T00:00")
        page.dispatch_event("#f-since", "change")
        page.wait_for_function(
            "document.querySelectorAll('#alarm-table tr[data-alarm]').length === 0"
        )
        page.fill("#f-since", "")
        page.dispatch_event("#f-since", "change")
        page.wait_for_function(
            "document.querySelectorAll('#alarm-table tr[data-alarm]').length === 2"
        )
        page.screenshot(path=str(SHOTS / "wall-alarms-1080p.png"))
        # at 1920x1080 and on a 1366x768 laptop nothing is wider than the window
        for vw, vh in ((1920, 1080), (1366, 768)):
            page.set_viewport_size({"width": vw, "height": vh})
            for tab in ("map", "alarms", "camera", "charts"):
                page.click(f"button[data-tab={tab}]")
                page.wait_for_timeout(200)
                wide = page.evaluate("document.scrollingElement.scrollWidth")
                assert wide <= vw, (tab, vw, wide)
        page.click("button[data-tab=camera]")
        page.set_viewport_size({"width": 1920, "height": 1080})
        page.wait_for_function("document.getElementById('cam-info').textContent.includes('pan')")
        # the picture settled (no load in flight: the picture element is not being replaced)
        page.wait_for_function("!document.getElementById('cam-view').dataset.loading")
        # the picture fits the wall screen's height: canvas and image stay aligned
        img = page.locator("#cam-img").bounding_box()
        canvas = page.locator("#cam-canvas").bounding_box()
        assert img["y"] + img["height"] <= 1080 and abs(img["width"] - canvas["width"]) < 1
        assert abs(img["height"] - canvas["height"]) < 1
        page.screenshot(path=str(SHOTS / "wall-camera-1080p.png"))
        assert errors == [], errors


def test_import_form_takes_the_site_transformation_and_lists_it(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """A Xian 1980 corner list printed X = northing: refused without its towgs84 (the
    message is shown), imported with it; the mine list says how it was transformed."""
    env = server_env(f"sqlite:///{tmp_path / 'datum.db'}", tmp_path)
    csv = tmp_path / "corners.csv"
    corners = [(2_860_000, 489_000), (2_860_000, 489_500), (2_860_500, 489_500)]
    csv.write_text(
        "mine,ring,point,x,y\n"
        + "".join(f"Dongkeng,0,{i},{x},{y}\n" for i, (x, y) in enumerate(corners))
    )
    log = tmp_path / "server.log"
    with running_server(env, log_path=log) as base, httpx.Client(base_url=base, timeout=60) as c:
        _user(c, "root", "admin")
        page = browser.new_page(viewport={"width": 1600, "height": 900})
        errors = _watch(page)
        sign_in(page, base, "root", PASSWORD)
        page.click("button[data-tab=admin]")
        page.set_input_files("#import-form input[name=file]", str(csv))
        page.fill("#import-form input[name=crs]", "EPSG:2383")
        page.select_option("#import-form select[name=xy_order]", "northing_easting")
        page.click("#import-go")
        try:
            page.locator("#import-form .error", has_text="Xian 1980").wait_for(timeout=20000)
        finally:
            page.screenshot(path=str(SHOTS / "admin-import-datum-refused.png"))
        page.fill("#import-form input[name=towgs84]", "24,-123,-94,0.02,-0.25,-0.13,1.1")
        page.click("#import-go")
        page.locator("#import-result", has_text="7-parameter Helmert").wait_for(timeout=20000)
        assert page.locator("#import-form .error").count() == 0
        item = page.locator("#admin-mine-list li", has_text="Dongkeng")
        item.wait_for(timeout=5000)
        assert "EPSG:2383" in item.inner_text() and "accuracy not stated" in item.inner_text()
        page.screenshot(path=str(SHOTS / "admin-import-datum.png"))
        assert [e for e in errors if "422" not in e] == [], log.read_text()[-4000:]
