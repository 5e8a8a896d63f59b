"""The alarm page in the browser, at 1920×1080 (zh-CN, Asia/Shanghai) and 390×844 (en):
the mini map has the hillshade image and the licence (an expired one in its own colour);
the facts are there (mine, licence, camera, distance in words, position in the licence's
CRS); the crop is at least 200 px wide; the replay's slider changes the picture and the
box; acknowledge with a note works from the page; the exports are this alarm's."""

from __future__ import annotations

import json
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest
from pyproj import Transformer

from tests.browser.conftest import SHOTS, XSS
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import PTZ, Site, batch, box, fast_alarms, jpeg, make_site, t0
from tests.servers import running_server, server_env

USER, PASSWORD = "wang", "a long enough password"
ZH = json.loads((ROOT / "static/i18n/zh-CN.json").read_text("utf-8"))
EN = json.loads((ROOT / "static/i18n/en.json").read_text("utf-8"))
SQUARE = [(8.055, 46.425), (8.065, 46.425), (8.065, 46.435), (8.055, 46.435), (8.055, 46.425)]
NOTE = "<b>crew sent</b>"


def _frame(c: httpx.Client, s: Site, at: Any, seed: int) -> str:
    """Upload a frame of its own texture; its id."""
    r = c.post(
        f"/api/v1/cameras/{s.camera_id}/frames",
        headers=ADMIN,
        data={"captured_at": at.isoformat(), **{k: str(v) for k, v in PTZ.items()}},
        files={"file": ("f.jpg", jpeg(seed=seed), "image/jpeg")},
    )
    assert r.status_code == 201, r.text
    return r.json()["frame_id"]  # type: ignore[no-any-return]


def _detect(
    c: httpx.Client, s: Site, spot: str, at: Any, track: str, dx: float = 0, **kw: Any
) -> dict[str, Any]:
    """One excavator at a spot (moved `dx` pixels); its detection."""
    u, v = s.px[spot]
    obj = {"class": "excavator", "bbox": box((u + dx, v)), "track_id": track}
    r = c.post("/api/v1/detections", headers=ADMIN, json=batch(s, [obj], at, **kw))
    assert r.status_code == 201, r.text
    return r.json()["detections"][0]  # type: ignore[no-any-return]


def _scene(c: httpx.Client) -> tuple[Site, int, int]:
    """A licence given in EPSG:2056, a cross-border episode of four detections (three with
    frames of their own picture, one with none) and an alarm in the expired licence."""
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    fast_alarms(c, s.expired_id)
    lv95 = Transformer.from_crs("EPSG:4326", "EPSG:2056", always_xy=True)
    ring = [list(lv95.transform(lon, lat)) for lon, lat in SQUARE]
    r = c.put(
        f"/api/v1/mines/{s.mine_id}",
        headers=ADMIN,
        json={"licensed_area": {"type": "Polygon", "coordinates": [ring]}, "crs": "EPSG:2056"},
    )
    assert r.status_code == 200, r.text
    r = c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": USER, "role": "supervisor", "password": PASSWORD},
    )
    assert r.status_code == 201, r.text
    t = t0()
    dets = []
    for k in range(3):
        at = t + timedelta(seconds=10 * k)
        f = _frame(c, s, at, seed=k + 1)
        dets.append(_detect(c, s, "cross", at, "exc-9", dx=6 * k, frame_id=f))
    dets.append(_detect(c, s, "cross", t + timedelta(seconds=200), "exc-9", dx=18))
    cross = dets[0]["alarm_id"]
    assert cross and {d["alarm_id"] for d in dets} == {cross}
    expired = _detect(c, s, "expired", t + timedelta(seconds=5), "old-1")["alarm_id"]
    assert expired and expired != cross
    return s, cross, expired


def _open(page, alarm_id: int) -> None:  # type: ignore[no-untyped-def]
    """Open an alarm's page from the list and wait for the crop, the map and the replay."""
    page.click("button[data-tab=alarms]")
    page.locator(f"tr[data-alarm='{alarm_id}'] a.open-detail").click()
    page.wait_for_function(
        f"document.getElementById('tab-detail').dataset.alarm === '{alarm_id}'", timeout=10000
    )
    page.wait_for_function(
        "() => { const i = document.querySelector('#detail-map img.detail-hillshade');"
        " return i && i.complete && i.naturalWidth > 0; }",
        timeout=10000,
    )
    page.wait_for_selector("#detail-map path.licence-own", timeout=10000)
    page.wait_for_selector("#replay-canvas[data-step='0']", timeout=10000)


def _canvas(page) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    """The replay canvas: a hash of its pixels, its frame and the pixels in the box colour."""
    return page.evaluate("""() => {
        const c = document.getElementById('replay-canvas');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let h = 0, red = 0;
        for (let i = 0; i < d.length; i += 4) {
            h = (h * 31 + d[i] + 7 * d[i + 1] + 13 * d[i + 2]) >>> 0;
            if (d[i] > 230 && d[i + 1] < 110 && d[i + 2] < 110) red++;
        }
        return { hash: h, red, frame: c.dataset.frame, step: c.dataset.step,
                 missing: !document.getElementById('replay-missing').hidden };
    }""")


def _to_step(page, k: int) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    """Move the slider to step k as a user would (an input event) and read the canvas."""
    page.eval_on_selector(
        "#replay-slider",
        "(s, k) => { s.value = k; s.dispatchEvent(new Event('input', { bubbles: true })); }",
        k,
    )
    page.wait_for_selector(f"#replay-canvas[data-step='{k}']", timeout=5000)
    return _canvas(page)


def _fact(page, key: str) -> str:  # type: ignore[no-untyped-def]
    """The text of a fact."""
    return page.inner_text(f"#detail-facts [data-fact='{key}'] dd")  # type: ignore[no-any-return]


@pytest.mark.parametrize(
    ("size", "locale"),
    [((1920, 1080), "zh-CN"), ((390, 844), "en")],
    ids=["desktop-zh", "phone-en"],
)
def test_alarm_page(browser, tmp_path: Path, size: tuple[int, int], locale: str) -> None:  # type: ignore[no-untyped-def]
    """Everything a supervisor decides with, on one page, in both sizes."""
    words = ZH if locale == "zh-CN" else EN
    env = server_env(
        f"sqlite:///{tmp_path / 'page.db'}", tmp_path, PITWATCH_SITE_TIMEZONE="Asia/Shanghai"
    )
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s, cross, expired = _scene(c)
        detail = c.get(f"/api/v1/alarms/{cross}", headers=ADMIN).json()
        ctx = browser.new_context(
            viewport={"width": size[0], "height": size[1]},
            locale=locale,
            timezone_id="Asia/Shanghai",
        )
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{base}/")
        page.fill("input[name=username]", USER)
        page.fill("input[name=password]", PASSWORD)
        page.click("#signin-form button[type=submit]")
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        _open(page, cross)
        tag = f"{size[0]}x{size[1]}-{locale}"

        # the mini map: the hillshade of the camera's DEM under the licence
        hill = page.get_attribute("#detail-map img.detail-hillshade", "src")
        assert hill == detail["hillshade"]["url"]
        palette = page.evaluate("""() => { const s = getComputedStyle(document.documentElement);
            return { valid: s.getPropertyValue('--licence-valid').trim(),
                     expired: s.getPropertyValue('--licence-expired').trim() }; }""")
        assert palette["valid"] and palette["expired"] and palette["valid"] != palette["expired"]
        own = page.locator("#detail-map path.licence-own")
        assert own.get_attribute("stroke") == palette["valid"]
        assert page.locator("#detail-map path.alarm-position").count() == 1
        assert page.locator("#detail-map path.uncertainty").count() == 1
        assert page.locator("#detail-map path.track-path").count() == 1
        assert page.locator("#detail-map path.zone").count() >= 1

        # the facts
        assert page.inner_text("#detail-title").startswith(words["detail.title"].split("{")[0])
        assert _fact(page, "mine") == XSS  # a name made of markup stays text
        assert _fact(page, "licence") == "AL-1"
        assert words["detail.valid_today"] in _fact(page, "validity")
        assert _fact(page, "camera") == "Eggishorn"
        n = f"{detail['boundary_distance_m']:.0f}"
        distance = _fact(page, "distance")
        assert (
            words["detail.distance_outside"].replace("{signed}", f"+{n}").replace("{n}", n)
            in distance
        )
        assert words["detail.distance_sign"] in distance
        lv95 = Transformer.from_crs("EPSG:4326", "EPSG:2056", always_xy=True)
        x, y = lv95.transform(detail["alarm"]["longitude"], detail["alarm"]["latitude"])
        assert _fact(page, "position_crs") == f"EPSG:2056: x = {x:.2f}, y = {y:.2f} (metre)"
        lat, lon = detail["alarm"]["latitude"], detail["alarm"]["longitude"]
        assert _fact(page, "position").startswith(f"{lat:.6f}, {lon:.6f}")
        assert _fact(page, "detections") == "4"
        assert words["detail.ongoing"] in _fact(page, "state")
        assert "+08:00" in _fact(page, "first_seen")  # the site's zone, shown
        assert _fact(page, "duration") == " ".join(
            [
                words["detail.dur_min"].replace("{n}", "3"),
                words["detail.dur_s"].replace("{n}", "20"),
            ]
        )

        # the crop: at least 200 px wide as loaded and as shown
        page.wait_for_function(
            "document.getElementById('detail-crop').complete"
            " && document.getElementById('detail-crop').naturalWidth > 0",
            timeout=10000,
        )
        crop = page.eval_on_selector(
            "#detail-crop",
            "i => ({ natural: i.naturalWidth, shown: i.getBoundingClientRect().width })",
        )
        assert crop["natural"] >= 480 and crop["shown"] >= 200, crop

        # this alarm's exports, not all alarms'
        sheet = page.get_attribute("#detail-sheet", "href")
        assert sheet == f"/api/v1/alarms/{cross}/sheet.html?lang={locale}"
        got = page.request.get(f"{base}{sheet}")
        assert got.status == 200 and words["detail.fact_licence"] in got.text()
        assert page.get_attribute("#detail-json", "href") == f"/api/v1/alarms/{cross}/export.json"
        # the sheet as it prints: both pictures shown, the facts in this language
        sheet_page = ctx.new_page()
        sheet_page.on("pageerror", lambda e: errors.append(str(e)))
        sheet_page.goto(f"{base}{sheet}")
        sheet_page.emulate_media(media="print")
        widths = sheet_page.eval_on_selector_all(
            "img", "xs => xs.map(i => i.complete && i.naturalWidth)"
        )
        assert len(widths) == 2 and widths[0] == 1920 and widths[1] >= 480, widths
        assert sheet_page.inner_text("[data-fact=mine] td") == XSS
        sheet_page.screenshot(path=str(SHOTS / f"alarm-sheet-{tag}.png"), full_page=True)
        sheet_page.close()
        assert (
            page.locator(
                "#tab-detail a[href*='export.csv'], #tab-detail a[href*='export.geojson']"
            ).count()
            == 0
        )

        # the replay: the slider changes the picture and the box
        first = _canvas(page)
        assert first["step"] == "0" and first["red"] > 30 and not first["missing"]
        second = _to_step(page, 1)
        third = _to_step(page, 2)
        assert len({first["frame"], second["frame"], third["frame"]}) == 3
        assert len({first["hash"], second["hash"], third["hash"]}) == 3
        assert second["red"] > 30 and third["red"] > 30
        page.locator("#detail-replay").scroll_into_view_if_needed()
        page.screenshot(path=str(SHOTS / f"alarm-page-replay-{tag}.png"))
        last = _to_step(page, 3)  # no frame kept for this one: said so, the box still drawn
        assert last["frame"] == "" and last["missing"] and last["red"] > 30
        assert words["detail.replay_no_frame"].split("(")[0].split("（")[0] in page.inner_text(
            "#replay-missing"
        )
        _to_step(page, 0)
        page.click("#replay-play")
        page.wait_for_selector("#replay-canvas[data-step='2']", timeout=5000)
        page.locator("#detail-map path.replay-position").wait_for(timeout=5000)

        page.evaluate("window.scrollTo(0, 0)")
        page.screenshot(path=str(SHOTS / f"alarm-page-{tag}.png"))
        page.screenshot(path=str(SHOTS / f"alarm-page-full-{tag}.png"), full_page=True)
        assert page.evaluate("document.documentElement.scrollWidth") <= size[0] + 1

        # acknowledge with a note, from the page (the buttons within reach on a phone too)
        page.fill("#detail-note", NOTE)
        ack = page.locator("#detail-actions button.ack")
        box_ = ack.bounding_box()
        assert (
            box_ and box_["y"] + box_["height"] <= size[1] and box_["x"] + box_["width"] <= size[0]
        )
        ack.click()
        page.wait_for_function(
            "document.querySelector('#detail-facts [data-fact=note] dd')?.textContent === "
            + json.dumps(NOTE),
            timeout=5000,
        )
        a = c.get(f"/api/v1/alarms/{cross}", headers=ADMIN).json()["alarm"]
        assert a["status"] == "acknowledged" and a["note"] == NOTE
        assert page.locator("#detail-actions button.ack").count() == 0
        assert page.locator("#detail-actions button[data-disposition=confirmed]").count() == 1
        assert NOTE in page.inner_text("#detail-audit")
        assert page.input_value("#detail-note") == ""  # said with the acknowledgement

        # live: a new detection of the episode shows on the open page; a typed note stays
        page.fill("#detail-note", "typing…")
        later = datetime.fromisoformat(detail["alarm"]["last_seen_at"]) + timedelta(seconds=10)
        _detect(c, s, "cross", later, "exc-9", dx=18)
        shown = "document.querySelector('#detail-facts [data-fact=detections] dd')?.textContent"
        page.wait_for_function(f"{shown} === '5'", timeout=10000)
        assert page.input_value("#detail-note") == "typing…"

        # the expired licence: drawn in its own colour, and said so
        _open(page, expired)
        exp = page.locator("#detail-map path.licence-own")
        assert exp.get_attribute("stroke") == palette["expired"]
        assert exp.get_attribute("stroke-dasharray")
        assert words["detail.expired_today"] in _fact(page, "validity")
        assert words["detail.invalid_at_opening"] in _fact(page, "validity")
        page.evaluate("window.scrollTo(0, 0)")
        page.screenshot(path=str(SHOTS / f"alarm-page-expired-{tag}.png"))
        assert errors == []
        ctx.close()
