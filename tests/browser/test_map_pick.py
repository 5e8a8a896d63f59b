"""A click on the map shows its point in the picture of the camera that sees it best, in
real Chromium against a real server with two cameras on one mast: A looks far (tilt -8°),
B steeply down (tilt -25°), so ground 950 m west is in B's picture only."""

from __future__ import annotations

import contextlib
import json
import math
import re
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from pyproj import Geod, Transformer

from tests.browser.conftest import SHOTS, sign_in
from tests.browser.test_camera_view import SETTLED
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import PTZ, jpeg, make_site
from tests.servers import running_server, server_env
from tests.test_spatial_api import CAL

USER, PASSWORD = "root", "a long enough password"
PTZ_B = {"pan": 270.0, "tilt": -25.0, "zoom": 1.0}
ZH = json.loads((ROOT / "static" / "i18n" / "zh-CN.json").read_text(encoding="utf-8"))
GEOD = Geod(ellps="WGS84")
ECEF = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)

# the mark drawn on the single view's picture, and which camera that picture is of
MARKED = """() => {
    const c = document.getElementById('cam-canvas');
    return { camera: c.dataset.cameraId ?? null, mark: c.dataset.mark ?? null,
             selected: document.getElementById('cam-select').value };
}"""


def fixed(key: str) -> str:
    """The text of a zh-CN catalogue entry up to its first placeholder."""
    return ZH[key].split("{")[0]


def ground(cam: dict[str, Any], azimuth: float, metres: float) -> tuple[float, float]:
    """[lon, lat] at a horizontal distance and true azimuth from the camera (flat-earth
    offset: exact enough at 2 km to name a terrain point; the test projects that point)."""
    lat, lon = cam["latitude"], cam["longitude"]
    de, dn = metres * math.sin(math.radians(azimuth)), metres * math.cos(math.radians(azimuth))
    return lon + de / (111320 * math.cos(math.radians(lat))), lat + dn / 111320


def pinhole(cam: dict[str, Any], lon: float, lat: float, h: float, ptz: dict[str, float]):  # type: ignore[no-untyped-def]
    """The pixel of a ground point by an independent computation: ECEF (pyproj) to ENU at the
    camera, DESIGN.md §4's level-mount rotation, the pinhole of tests' CAL (no distortion)."""
    la, lo = math.radians(cam["latitude"]), math.radians(cam["longitude"])
    c = np.array(ECEF.transform(cam["longitude"], cam["latitude"], cam["effective_height_m"]))
    p = np.array(ECEF.transform(lon, lat, h)) - c
    east = np.array([-math.sin(lo), math.cos(lo), 0.0])
    north = np.array([-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)])
    up = np.array([math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)])
    d = np.array([p @ east, p @ north, p @ up])
    th, ph = math.radians(ptz["pan"]), math.radians(ptz["tilt"])
    z = np.array([math.sin(th) * math.cos(ph), math.cos(th) * math.cos(ph), math.sin(ph)])
    x = np.array([math.cos(th), -math.sin(th), 0.0])
    y = np.cross(z, x)
    i = CAL["intrinsics"]
    f = i["fx1"] * ptz["zoom"]
    return f * (x @ d) / (z @ d) + i["cx"], f * (y @ d) / (z @ d) + i["cy"]


def project(c: httpx.Client, cid: int, ptz: dict[str, float], pt: tuple[float, float]) -> dict:  # type: ignore[type-arg]
    """POST /project of one point."""
    r = c.post(
        f"/api/v1/cameras/{cid}/project", headers=ADMIN, json={"ptz": ptz, "points": [list(pt)]}
    )
    assert r.status_code == 200, r.text
    return r.json()["results"][0]


def click_map(page, lon: float, lat: float) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Centre the map on a point and click it there; the [lon, lat] the map says was clicked
    (the mouse lands on whole screen pixels)."""
    xy = page.evaluate(
        """async ([lat, lon]) => {
            const m = (await import('/static/js/map.js')).getMap();
            m.setView([lat, lon], 18, { animate: false });
            window.__clicked = null;
            m.once('click', (e) => { window.__clicked = [e.latlng.lng, e.latlng.lat]; });
            const p = m.latLngToContainerPoint([lat, lon]);
            return [p.x, p.y];
        }""",
        [lat, lon],
    )
    box = page.locator("#map").bounding_box()
    page.mouse.click(box["x"] + xy[0], box["y"] + xy[1])
    page.wait_for_function("() => window.__clicked", timeout=5000)
    got = page.evaluate("window.__clicked")
    assert abs(got[0] - lon) < 2e-5 and abs(got[1] - lat) < 2e-5, (got, lon, lat)
    return got[0], got[1]


def answered(page) -> int:  # type: ignore[no-untyped-def]
    """The number of the map click the pick's popup answers (0: none yet)."""
    return int(page.evaluate("document.getElementById('pick-popup')?.dataset.gen ?? 0"))


def popup(page, before: int) -> str:  # type: ignore[no-untyped-def]
    """The pick's answer on the map to a click after the one numbered `before`."""
    page.wait_for_function(
        """(n) => { const p = document.getElementById('pick-popup');
                    return p && p.dataset.done && Number(p.dataset.gen) > n; }""",
        arg=before,
        timeout=15000,
    )
    return page.inner_text("#pick-popup .pick-text")


def test_map_click_shows_the_point_in_the_camera_that_sees_it(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Camera A shown; a click on ground only B sees switches the view to B with the crosshair
    at B's projected pixel (checked against an independent projection); ground hidden by
    terrain says hidden and is marked hidden; ground no camera sees says so; a slow answer
    of an earlier click never wins over a later one; admin pairing keeps the click."""
    env = server_env(f"sqlite:///{tmp_path / 'pick.db'}", tmp_path)
    SHOTS.mkdir(parents=True, exist_ok=True)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = make_site(c)
        a = s.camera_id
        r = c.put(f"/api/v1/cameras/{a}", headers=ADMIN, json={"name": "Tower A"})
        assert r.status_code == 200, r.text
        cam = r.json()
        keep = ("latitude", "longitude", "mast_height_m", "image_width", "image_height")
        r = c.post(
            "/api/v1/cameras",
            headers=ADMIN,
            json={"name": "Tower B", **{k: cam[k] for k in keep}, "dem_id": cam["dem_id"]},
        )
        assert r.status_code == 201, r.text
        b = r.json()["id"]
        assert (
            c.post(f"/api/v1/cameras/{b}/calibrations", headers=ADMIN, json=CAL).status_code == 201
        )
        now = datetime.now(UTC).replace(microsecond=0)
        for cid, ptz, seed in ((a, PTZ, 1), (b, PTZ_B, 2)):
            r = c.post(
                f"/api/v1/cameras/{cid}/frames",
                headers=ADMIN,
                data={"captured_at": now.isoformat(), **{k: str(v) for k, v in ptz.items()}},
                files={"file": ("f.jpg", jpeg(seed=seed), "image/jpeg")},
            )
            assert r.status_code == 201, r.text
        # the three points, and that the scene is what the test says it is
        only_b = ground(cam, 270, 950)
        hidden = ground(cam, 270, 800)
        nowhere = ground(cam, 90, 1500)
        pa, pb = project(c, a, PTZ, only_b), project(c, b, PTZ_B, only_b)
        assert not pa["in_frame"] and pb["in_frame"] and pb["visible"], (pa, pb)
        ha, hb = project(c, a, PTZ, hidden), project(c, b, PTZ_B, hidden)
        assert not ha["in_frame"] and hb["in_frame"] and not hb["visible"], (ha, hb)
        na, nb = project(c, a, PTZ, nowhere), project(c, b, PTZ_B, nowhere)
        assert not na["in_frame"] and not nb["in_frame"], (na, nb)
        u, v = pinhole(cam, *only_b, pb["height_m"], PTZ_B)  # independent of the server
        assert abs(u - pb["u"]) < 1 and abs(v - pb["v"]) < 1, ((u, v), pb)
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": USER, "role": "admin", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text

        ctx = browser.new_context(
            viewport={"width": 1920, "height": 1080}, locale="zh-CN", timezone_id="Asia/Shanghai"
        )
        page = ctx.new_page()
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, USER, PASSWORD)
        page.click("button[data-tab=camera]")
        page.select_option("#cam-select", str(a))
        page.wait_for_function(SETTLED, arg=str(a), timeout=10000)
        page.click("button[data-tab=map]")

        # ground only B sees: the camera tab switches to B, the crosshair at B's pixel
        n = answered(page)
        clicked = click_map(page, *only_b)
        pb = project(c, b, PTZ_B, clicked)  # the very point clicked
        u, v = pinhole(cam, *clicked, pb["height_m"], PTZ_B)
        text = popup(page, n)
        want = (
            re.escape(ZH["camera.pick_seen"])
            .replace(r"\{camera\}", "Tower\\ B")
            .replace(r"\{range\}", re.escape(ZH["camera.range_m"]).replace(r"\{n\}", r"(\d+)"))
            .replace(r"\{u\}", str(math.floor(pb["u"] + 0.5)))
            .replace(r"\{v\}", str(math.floor(pb["v"] + 0.5)))
        )
        m = re.fullmatch(want, text)
        assert m, (text, want)
        dist = GEOD.inv(cam["longitude"], cam["latitude"], *only_b)[2]
        assert abs(int(m.group(1)) - dist) < 5, (text, dist)  # the range to camera B
        page.wait_for_function(
            "(b) => { const c = document.getElementById('cam-canvas');"
            " return c.dataset.cameraId === b && c.dataset.mark; }",
            arg=str(b),
            timeout=10000,
        )
        got = page.evaluate(MARKED)
        mark = json.loads(got["mark"])
        assert got["selected"] == str(b), got
        assert abs(mark["u"] - pb["u"]) < 0.5 and abs(mark["v"] - pb["v"]) < 0.5, (mark, pb)
        assert abs(mark["u"] - u) < 1.5 and abs(mark["v"] - v) < 1.5, (mark, u, v)
        assert mark["hidden"] is False, mark
        page.screenshot(path=str(SHOTS / "map-pick-popup.png"))
        # the popup's button opens the camera view, where the mark is drawn again
        page.click("#pick-popup .pick-open")
        page.locator("#tab-camera").wait_for(state="visible", timeout=5000)
        page.wait_for_function(SETTLED, arg=str(b), timeout=10000)
        page.wait_for_function(
            "() => !document.getElementById('cam-view').dataset.loading", timeout=10000
        )
        assert json.loads(page.evaluate(MARKED)["mark"]) == mark
        page.screenshot(path=str(SHOTS / "map-pick-camera.png"))
        # the mark is drawn on the picture: the crosshair's pixels are the picked colour
        px = page.evaluate(
            """([u, v]) => { const c = document.getElementById('cam-canvas');
                const ctx = c.getContext('2d');
                return [...ctx.getImageData(Math.round(u) + 15, Math.round(v), 1, 1).data]; }""",
            [mark["u"], mark["v"]],
        )
        assert px[3] > 200, px  # an opaque stroke 15 px right of the centre (the cross's arm)

        # ground hidden by terrain from both: said so, and marked hidden where it is in frame
        page.click("button[data-tab=map]")
        n = answered(page)
        hb = project(c, b, PTZ_B, click_map(page, *hidden))
        text = popup(page, n)
        assert text.startswith(fixed("camera.pick_hidden")) and "Tower B" in text, text
        page.wait_for_function(
            "() => JSON.parse(document.getElementById('cam-canvas').dataset.mark ?? 'null')"
            "?.hidden === true",
            timeout=10000,
        )
        mark = json.loads(page.evaluate(MARKED)["mark"])
        assert abs(mark["u"] - hb["u"]) < 0.5 and abs(mark["v"] - hb["v"]) < 0.5, (mark, hb)
        page.screenshot(path=str(SHOTS / "map-pick-hidden.png"))

        # ground behind both cameras: no camera sees it, and no mark is left on a picture
        n = answered(page)
        click_map(page, *nowhere)
        assert popup(page, n) == ZH["camera.pick_none"]
        page.wait_for_function(
            "() => !document.getElementById('cam-canvas').dataset.mark", timeout=10000
        )

        # fast clicks: the first click's projections held back until after the second
        # click's answer; that late answer must not replace the second click's result
        held: list[Any] = []
        holding = [True]

        def hold(route) -> None:  # type: ignore[no-untyped-def]
            if holding[0]:
                held.append(route)
            else:
                route.continue_()

        page.route("**/api/v1/cameras/*/project", hold)
        click_map(page, *only_b)
        page.wait_for_function(
            "() => document.querySelector('#pick-popup .pick-text')", timeout=5000
        )
        page.wait_for_timeout(500)
        assert len(held) == 2, "the first click's projections were not held"
        holding[0] = False
        n = answered(page)
        click_map(page, *hidden)
        text = popup(page, n)
        assert text.startswith(fixed("camera.pick_hidden")), text
        for route in held:
            with contextlib.suppress(Exception):  # the page aborted it, as it should
                route.continue_()
        page.wait_for_timeout(1500)
        assert page.inner_text("#pick-popup .pick-text") == text
        got = page.evaluate(MARKED)
        assert got["camera"] == str(b) and json.loads(got["mark"])["hidden"] is True, got
        page.unroute("**/api/v1/cameras/*/project")

        # in grid mode the point is marked in the cell of the camera that sees it
        page.click("button[data-tab=camera]")
        page.click("#cam-modes button[data-mode=grid]")
        page.click("button[data-tab=map]")
        n = answered(page)
        pg = project(c, b, PTZ_B, click_map(page, *only_b))
        text = popup(page, n)
        assert "Tower B" in text and text.endswith(ZH["camera.pick_in_grid"]), text
        page.click("#pick-popup .pick-open")
        cell = f"#cam-grid .cam-cell[data-camera-id='{b}']"
        # (the cell may still carry the previous click's mark for a moment: wait for this one)
        page.wait_for_function(
            "([s, v]) => { const m = document.querySelector(s + ' canvas')?.dataset.mark;"
            " return m && Math.abs(JSON.parse(m).v - v) < 0.5; }",
            arg=[cell, pg["v"]],
            timeout=10000,
        )
        mark = json.loads(page.get_attribute(f"{cell} canvas", "data-mark"))
        assert abs(mark["u"] - pg["u"]) < 0.5 and abs(mark["v"] - pg["v"]) < 0.5, (mark, pg)
        assert "cam-cell-marked" in (page.get_attribute(cell, "class") or "")
        other = f"#cam-grid .cam-cell[data-camera-id='{a}']"
        assert page.get_attribute(f"{other} canvas", "data-mark") is None
        assert "cam-cell-marked" not in (page.get_attribute(other, "class") or "")
        page.screenshot(path=str(SHOTS / "map-pick-grid.png"))
        page.click("#cam-modes button[data-mode=single]")

        # an admin pairing a picture pixel with a map point keeps the map click
        page.click("button[data-tab=camera]")
        page.wait_for_function(SETTLED, arg=str(b), timeout=10000)
        page.locator("#cam-canvas").click(position={"x": 300, "y": 200})
        page.wait_for_function(
            "() => document.getElementById('rp-result').textContent.length > 0", timeout=5000
        )
        page.wait_for_function(  # the click's own locate answer is in
            "(p) => document.getElementById('cam-pick').textContent.startsWith(p)",
            arg=fixed("camera.pixel_status"),
            timeout=10000,
        )
        page.click("button[data-tab=map]")
        page.evaluate("() => document.getElementById('cam-pick').textContent = ''")
        page.evaluate("async () => (await import('/static/js/map.js')).getMap().closePopup()")
        click_map(page, *only_b)
        page.wait_for_function(
            "() => document.querySelectorAll('#rp-list li').length === 1", timeout=5000
        )
        page.wait_for_timeout(500)
        assert page.locator("#pick-popup").count() == 0  # not looked for in the pictures
        assert page.inner_text("#cam-pick") == ""
        assert errors == [], errors
        ctx.close()

        # on a phone the answer and its button are on screen and the button works
        ctx = browser.new_context(
            viewport={"width": 390, "height": 844}, is_mobile=True, has_touch=True
        )
        page = ctx.new_page()
        sign_in(page, base, USER, PASSWORD)
        click_map(page, *only_b)
        text = popup(page, 0)
        assert "Tower B" in text, text
        btn = page.locator("#pick-popup .pick-open").bounding_box()
        assert btn and btn["x"] >= 0 and btn["x"] + btn["width"] <= 390, btn
        assert btn["y"] >= 0 and btn["y"] + btn["height"] <= 844, btn
        page.screenshot(path=str(SHOTS / "map-pick-phone.png"))
        page.locator("#pick-popup .pick-open").tap()
        page.locator("#tab-camera").wait_for(state="visible", timeout=5000)
        page.wait_for_function(SETTLED, arg=str(b), timeout=10000)
        assert json.loads(page.evaluate(MARKED)["mark"])["hidden"] is False
        assert page.evaluate("document.documentElement.scrollWidth") <= 390
        page.screenshot(path=str(SHOTS / "map-pick-phone-camera.png"))
        ctx.close()
