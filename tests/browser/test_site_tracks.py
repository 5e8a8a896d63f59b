"""Site tracks in real Chromium, at 1920×1080 (zh-CN) and 390×844 (en): two towers see one
excavator (real detections through POST /detections, fused by the server); the map draws
its path, a marker at its newest position and its 1-sigma circle, the popup names its class
and both cameras (a name made of markup stays text) with the source and sigma; a new pair
of detections moves it live (track.updated); the alarm's page shows one evidence picture
per camera, each that camera's frame, captioned with the camera's name."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import PTZ, Site, batch, box, fast_alarms, make_site
from tests.servers import running_server, server_env
from tests.test_tracks_api import CAM2, PTZ2, _detect, _frame, _second_camera

USER, PASSWORD = "li", "a long enough password"
ZH = json.loads((ROOT / "static/i18n/zh-CN.json").read_text("utf-8"))
EN = json.loads((ROOT / "static/i18n/en.json").read_text("utf-8"))
NAME2 = "<img src=x onerror=alert(2)>塔"


def _pair(c: httpx.Client, s: Site, c2: int, px2: dict, at: datetime, k: int) -> tuple[dict, dict]:  # type: ignore[type-arg]
    """Both cameras see the excavator at `at` (the second half a second later), with frames."""
    f1 = _frame(c, s.camera_id, PTZ, at, 1920, 1080, seed=k)
    u, v = s.px["cross"]
    obj1 = {"class": "excavator", "bbox": box((u + 2 * k, v)), "track_id": "e-1"}
    d1 = _detect(c, batch(s, [obj1], at, frame_id=f1))
    at2 = at + timedelta(seconds=0.5)
    f2 = _frame(c, c2, PTZ2, at2, CAM2["width"], CAM2["height"], seed=10 + k)
    # the second tower sees the spot at 2.2 m per pixel: 2.5 x 1.8 px is a 5.6 x 4 m machine
    # (the server judges box sizes; 40 x 30 px there were 90 m and raised no alarm)
    obj2 = {"class": "excavator", "bbox": box(px2["cross"], w=2.5, h=1.8), "track_id": "A"}
    body = {"camera_id": c2, "captured_at": at2.isoformat(), "ptz": PTZ2, "frame_id": f2}
    d2 = _detect(c, {**body, "objects": [obj2]})
    return d1, d2


def _scene(c: httpx.Client) -> dict[str, Any]:
    """Two cameras, three pairs of detections five minutes ago; a supervisor."""
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    c2, px2 = _second_camera(c, s, name=NAME2)
    r = c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": USER, "role": "supervisor", "password": PASSWORD},
    )
    assert r.status_code == 201, r.text
    t = datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=5)
    dets = [_pair(c, s, c2, px2, t + timedelta(seconds=10 * k), k) for k in range(3)]
    st = {d["site_track_id"] for pair in dets for d in pair}
    alarm = {d["alarm_id"] for pair in dets for d in pair}
    assert len(st) == 1 and len(alarm) == 1 and None not in alarm, (st, alarm)
    return {"site": s, "c2": c2, "px2": px2, "st": st.pop(), "alarm": alarm.pop()}


@pytest.mark.parametrize(
    ("size", "locale"),
    [((1920, 1080), "zh-CN"), ((390, 844), "en")],
    ids=["desktop-zh", "phone-en"],
)
def test_site_track_on_the_map_and_every_camera_on_the_alarm_page(  # type: ignore[no-untyped-def]
    browser, tmp_path: Path, size: tuple[int, int], locale: str
) -> None:
    """The map's site track (path, marker, circle, popup, live move) and the alarm page's
    evidence from both cameras."""
    words = ZH if locale == "zh-CN" else EN
    env = server_env(f"sqlite:///{tmp_path / 'tracks.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        sc = _scene(c)
        s, st_id, alarm_id = sc["site"], sc["st"], sc["alarm"]
        track = c.get(f"/api/v1/tracks/{st_id}", headers=ADMIN).json()
        assert {p["source"] for p in track["points"]} == {"fused", "single"}
        ctx = browser.new_context(viewport={"width": size[0], "height": size[1]}, locale=locale)
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, USER, PASSWORD)
        tag = f"{size[0]}x{size[1]}-{locale}"

        # the path (fused stretches solid, single ones dashed), the marker and its circle
        marker = f"path.site-track-marker[data-site-track='{st_id}']"
        page.wait_for_selector(marker, timeout=15000)
        n = len(track["points"])
        assert page.get_attribute(marker, "data-points") == str(n)
        last = track["points"][-1]
        assert page.get_attribute(marker, "data-source") == last["source"]
        circle = page.locator(f"path.site-track-sigma[data-site-track='{st_id}']")
        assert circle.count() == 1
        assert float(circle.get_attribute("data-sigma")) == pytest.approx(last["sigma_m"], abs=0.01)
        lines = page.locator(f"path.site-track-line[data-site-track='{st_id}']")
        sources = {e.get_attribute("data-source") for e in lines.all()}
        assert sources == {"fused", "single"}, sources
        dashes = {
            e.get_attribute("data-source"): e.get_attribute("stroke-dasharray") for e in lines.all()
        }
        assert dashes["fused"] in (None, "") and dashes["single"], dashes
        legend = page.locator("#map-legend [data-site-source]")
        assert legend.count() == 2
        # zoomed in on the machine, the circle's diameter on screen is 2 sigma at the scale
        # bar's metres per pixel
        for _ in range(12):
            box_ = page.locator(marker).bounding_box()
            assert box_
            page.mouse.move(box_["x"] + box_["width"] / 2, box_["y"] + box_["height"] / 2)
            page.mouse.wheel(0, -400)
            page.wait_for_timeout(350)
        page.wait_for_timeout(600)
        geo = page.evaluate(
            """(id) => {
                const c = document.querySelector(`path.site-track-sigma[data-site-track='${id}']`);
                const b = c.getBoundingClientRect();
                const bar = document.querySelector('.leaflet-control-scale-line');
                return { w: b.width, h: b.height, text: bar.textContent.trim(),
                         bar: bar.getBoundingClientRect().width }; }""",
            st_id,
        )
        value, unit = geo["text"].split()
        m_per_px = float(value) * (1000 if unit == "km" else 1) / geo["bar"]
        want = 2 * last["sigma_m"] / m_per_px
        assert want > 8, geo  # zoomed in far enough to measure
        assert geo["w"] == pytest.approx(want, rel=0.15, abs=2), (geo, want)
        assert geo["h"] == pytest.approx(want, rel=0.15, abs=2), (geo, want)
        page.screenshot(path=str(SHOTS / f"site-track-zoom-{tag}.png"))

        # the popup: class, both cameras by name (markup stays text), source, sigma; the
        # alarm's marker lies over the machine's, so it is switched off as a user would
        page.hover(".leaflet-control-layers")
        page.locator(
            ".leaflet-control-layers-overlays label", has_text=words["map.layer.alarms"]
        ).click()
        page.mouse.move(0, size[1] - 1)  # the switcher folds away
        page.locator(marker).click()
        pop = page.locator(f".site-track-popup[data-site-track='{st_id}']")
        pop.wait_for(timeout=5000)
        text = pop.inner_text()
        assert "Eggishorn" in text and NAME2 in text, text
        assert page.locator("img[src=x]").count() == 0
        sigma = words["sitetrack.sigma_m"].replace("{n}", f"{last['sigma_m']:.1f}")
        assert sigma in text, (sigma, text)
        fused = words["sitetrack.source_fused"].replace("{n}", "2")
        single = words["sitetrack.source_single"]
        assert (fused if last["source"] == "fused" else single) in text, text
        page.wait_for_timeout(400)  # the popup's fade-in, for the picture
        page.screenshot(path=str(SHOTS / f"site-track-map-{tag}.png"))

        # live: a new pair of detections adds its points to the drawn track
        _pair(c, s, sc["c2"], sc["px2"], datetime.now(UTC).replace(microsecond=0), 5)
        page.wait_for_selector(f"{marker}[data-points='{n + 2}']", timeout=15000, state="attached")

        # the alarm page: one picture per camera, captioned with its name
        page.evaluate("() => document.querySelector('#tabs button[data-tab=alarms]').click()")
        page.locator(f"tr[data-alarm='{alarm_id}'] a.open-detail").click()
        page.wait_for_function(
            f"document.getElementById('tab-detail').dataset.alarm === '{alarm_id}'",
            timeout=10000,
        )
        imgs = page.locator("#detail-cameras img")
        imgs.first.wait_for(timeout=10000)
        assert imgs.count() == 2
        page.wait_for_function(
            "() => [...document.querySelectorAll('#detail-cameras img')]"
            ".every((i) => i.complete && i.naturalWidth > 0)",
            timeout=15000,
        )
        sizes = page.evaluate(
            "() => Object.fromEntries([...document.querySelectorAll('#detail-cameras img')]"
            ".map((i) => [i.dataset.camera, [i.naturalWidth, i.naturalHeight]]))"
        )
        assert sizes == {str(s.camera_id): [1920, 1080], str(sc["c2"]): [1280, 720]}, sizes
        captions = page.locator("#detail-cameras figcaption").all_inner_texts()
        assert "Eggishorn" in captions[0] and words["detail.camera_own"] in captions[0]
        assert NAME2 in captions[1], captions
        cams = page.inner_text("#detail-facts [data-fact='cameras'] dd")
        assert cams == f"Eggishorn{words['sitetrack.sep']}{NAME2}", cams
        assert page.locator("img[src=x]").count() == 0
        # nothing sticks out sideways on a phone
        wide = page.evaluate("() => document.documentElement.scrollWidth")
        assert wide <= size[0], wide
        page.locator("#detail-cameras").scroll_into_view_if_needed()
        page.screenshot(path=str(SHOTS / f"site-track-alarm-{tag}.png"), full_page=True)
        assert errors == [], errors
        ctx.close()
