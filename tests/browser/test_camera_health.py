"""Camera health and pose in real Chromium: a camera whose head turned by a known rotation
(the Aletsch photo warped by K·R·K⁻¹) is red with "pose drifted" in the map's camera list
and on its marker's ring; its pose panel shows the errors the API measured, the chart one
point per measured check above the threshold line; "check now", "capture reference view"
and "accept correction" work from the panel; the camera_fault alarm reads sensibly in the
list and on its page. A supervisor on a phone, in Chinese, sees the panel without the admin
buttons. Screenshots at 1920×1080 and 390×844."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np

from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import PTZ, make_site
from tests.servers import running_server, server_env
from tests.test_spatial_api import CAL

PHOTO = ROOT.parent / "shared" / "data" / "photo-aletsch" / "07861v.jpg"
TURN_DEG = 0.3  # the head turned about its own vertical axis by this much
ADMIN_USER, SUP_USER, PASSWORD = "root", "sup", "a long enough password"
CATALOGUE = {
    lang: json.loads((ROOT / "static" / "i18n" / f"{lang}.json").read_text("utf-8"))
    for lang in ("en", "zh-CN")
}
# the pose panel of camera `id` is drawn and not loading
# the picture of camera `id` is drawn and no switch is under way
SETTLED = """(id) => document.getElementById('cam-canvas').dataset.cameraId === id
    && !document.getElementById('cam-view').classList.contains('cam-switching')"""
PANEL = """(id) => { const p = document.getElementById('pose-panel');
    return !p.hidden && p.dataset.camera === id && !p.dataset.loading
        && p.querySelector('#pose-facts') !== null; }"""
FACTS = """() => Object.fromEntries([...document.querySelectorAll('#pose-facts [data-fact]')]
    .map((f) => [f.dataset.fact, f.querySelector('dd').textContent]))"""
CHART = """() => { const s = document.getElementById('pose-chart');
    return { points: [...s.querySelectorAll('circle.pose-pt')].map((c) => ({
                 id: Number(c.dataset.check), error: Number(c.dataset.error),
                 over: c.classList.contains('over'), cy: Number(c.getAttribute('cy')) })),
             threshold: Number(s.querySelector('.pose-threshold').dataset.value),
             thresholdY: Number(s.querySelector('.pose-threshold').getAttribute('y1')),
             top: Number(s.dataset.top) }; }"""


def frames() -> tuple[bytes, bytes]:
    """The photo at the camera's size, and the same after the head turned by TURN_DEG
    about the camera's vertical axis (an independent OpenCV warp with the calibration's K)."""
    img = cv2.resize(cv2.imread(str(PHOTO)), (1920, 1080), interpolation=cv2.INTER_AREA)
    i = CAL["intrinsics"]
    k = np.array([[i["fx1"], 0, i["cx"]], [0, i["fy1"], i["cy"]], [0, 0, 1.0]])
    r, _ = cv2.Rodrigues(np.array([0.0, math.radians(TURN_DEG), 0.0]))
    turned = cv2.warpPerspective(
        img, k @ r @ np.linalg.inv(k), (1920, 1080), borderMode=cv2.BORDER_REFLECT
    )
    enc = lambda a: cv2.imencode(".jpg", a, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()  # noqa: E731
    return enc(img), enc(turned)


def post(c: httpx.Client, cid: int, jpeg: bytes, at: datetime) -> None:
    """A still frame at the site's PTZ."""
    r = c.post(
        f"/api/v1/cameras/{cid}/frames",
        headers=ADMIN,
        data={"captured_at": at.isoformat(), **{k: str(v) for k, v in PTZ.items()}},
        files={"file": ("f.jpg", jpeg, "image/jpeg")},
    )
    assert r.status_code == 201, r.text


def scene(c: httpx.Client) -> dict[str, Any]:
    """A calibrated camera whose first frame became its reference view, then three frames
    after the head turned, each checked (drift at the third: red, a camera_fault alarm);
    a second camera that never sent anything; an admin and a supervisor."""
    s = make_site(c)
    ref, turned = frames()
    t = datetime.now(UTC) - timedelta(minutes=20)
    post(c, s.camera_id, ref, t)
    refs = c.get(f"/api/v1/cameras/{s.camera_id}/reference-views", headers=ADMIN).json()
    assert len(refs) == 1, refs  # the first still frame after calibrating
    events: list[str] = []
    for k in range(3):
        post(c, s.camera_id, turned, t + timedelta(minutes=k + 1))
        r = c.post(f"/api/v1/cameras/{s.camera_id}/pose-health/check", headers=ADMIN)
        assert r.status_code == 200, r.text
        events += r.json()["events"]
    assert events == ["camera.drifted"], events
    dem_id = c.get(f"/api/v1/cameras/{s.camera_id}", headers=ADMIN).json()["dem_id"]
    r = c.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={
            "name": "Tower B",
            "latitude": 46.4400,
            "longitude": 8.0850,
            "mast_height_m": 20,
            "image_width": 1920,
            "image_height": 1080,
            "dem_id": dem_id,
            "mine_ids": [s.mine_id],
        },
    )
    assert r.status_code == 201, r.text
    silent = r.json()["id"]
    for user, role in ((ADMIN_USER, "admin"), (SUP_USER, "supervisor")):
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": user, "role": role, "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
    return {"camera": s.camera_id, "silent": silent}


def deg(x: float | None, signed: bool = True) -> str:
    """Degrees as the panel prints them (an independent formatting of the API's number)."""
    assert x is not None
    s = f"{abs(x):.3f}"
    if not signed:
        return f"{s}°"
    return ("\u2212" if x < 0 and float(s) != 0 else "+") + s + "°"


def watch(page) -> list[str]:  # type: ignore[no-untyped-def]
    """Console errors and page errors (HTTP refusals are the panel's own messages)."""
    errors: list[str] = []
    page.on(
        "console",
        lambda m: (
            errors.append(m.text)
            if m.type == "error" and not m.text.startswith("Failed to load resource")
            else None
        ),
    )
    page.on("pageerror", lambda e: errors.append(str(e)))
    return errors


def open_camera(page, cid: int) -> None:  # type: ignore[no-untyped-def]
    """The camera tab, single view, camera `cid`, its panel drawn."""
    page.click("button[data-tab=camera]")
    page.locator("#tab-camera").wait_for(state="visible")
    if page.get_attribute("#cam-modes button[data-mode=single]", "aria-pressed") != "true":
        page.click("#cam-modes button[data-mode=single]")
    page.select_option("#cam-select", str(cid))
    page.wait_for_function(PANEL, arg=str(cid), timeout=15000)


def test_camera_health_badges_pose_panel_and_actions(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Badges and ring from GET /cameras/health, the pose panel's figures and chart against
    the API, its three actions, the camera_fault alarm; the phone in Chinese."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    env = server_env(
        f"sqlite:///{tmp_path / 'camhealth.db'}", tmp_path, PITWATCH_RUN_CHECKS="false"
    )
    en = CATALOGUE["en"]
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        ids = scene(c)
        cam, silent = str(ids["camera"]), str(ids["silent"])
        ph = c.get(f"/api/v1/cameras/{cam}/pose-health", headers=ADMIN).json()
        latest = ph["latest"]
        # the API measured the turn (an independent check of what the panel will show):
        # a turn about the camera's own vertical axis at tilt -8° is mostly pan, with roll
        # of about TURN·sin(8°)
        assert abs(abs(latest["pan_error_deg"]) - TURN_DEG) < 0.02, latest
        assert abs(abs(latest["roll_error_deg"]) - TURN_DEG * math.sin(math.radians(8))) < 0.01
        assert ph["state"] == "drifted" and ph["reference_views"] == 1

        page = browser.new_page(viewport={"width": 1920, "height": 1080}, locale="en-GB")
        errors = watch(page)
        failed: list[str] = []  # HTTP refusals: none expected for the admin's steps
        page.on("response", lambda r: failed.append(r.url) if r.status >= 400 else None)
        page.on("dialog", lambda d: d.accept())
        sign_in(page, base, ADMIN_USER, PASSWORD)

        # the camera list: a red badge with its reasons; the silent camera amber
        li = f"#camera-list li[data-camera='{cam}']"
        page.wait_for_function(f"document.querySelector(`{li}`)?.dataset.state === 'red'")
        badge = page.locator(f"{li} .cam-state")
        assert badge.get_attribute("class") == "cam-state cam-state-red"
        assert badge.inner_text() == en["camhealth.state.red"]
        assert en["camhealth.reason.drifted"] in page.inner_text(f"{li} .cam-reasons")
        assert en["camhealth.drifted_by"].replace("{n}", f"{ph['error_deg']:.2f}") in (
            badge.get_attribute("title") or ""
        )
        quiet = f"#camera-list li[data-camera='{silent}']"
        assert page.get_attribute(quiet, "data-state") == "amber"
        assert en["camhealth.reason.never_seen"] in page.inner_text(f"{quiet} .cam-reasons")
        # the map marker's ring in the palette's red; the frame-age fill is kept
        ring = page.evaluate("""() => {
            const css = getComputedStyle(document.documentElement);
            const p = document.querySelector('path.camera-marker[data-state=red]');
            return { stroke: p?.getAttribute('stroke'), fill: p?.getAttribute('fill'),
                     red: css.getPropertyValue('--cam-health-red').trim(),
                     amber: document.querySelector('path.camera-marker[data-state=amber]')
                         ?.getAttribute('stroke'),
                     amberCss: css.getPropertyValue('--cam-health-amber').trim() };
        }""")
        assert ring["stroke"] == ring["red"] and ring["amber"] == ring["amberCss"], ring
        assert page.locator("#map-legend [data-state]").count() == 3
        page.screenshot(path=str(SHOTS / "camera-health-map-desktop.png"))

        # the pose panel shows the API's numbers
        open_camera(page, ids["camera"])
        facts = page.evaluate(FACTS)
        assert facts["pan"] == deg(latest["pan_error_deg"]), facts
        assert facts["tilt"] == deg(latest["tilt_error_deg"]), facts
        assert facts["roll"] == deg(latest["roll_error_deg"]), facts
        assert facts["error"].startswith(deg(latest["error_deg"], signed=False)), facts
        assert f"{latest['error_m']:.1f}" in facts["error"], facts
        assert str(latest["inliers"]) in facts["method"], facts
        assert en["pose.method.registration"] in facts["method"], facts
        assert facts["pose"].startswith(en["pose.state.drifted"]), facts
        assert facts["references"] == "1", facts
        assert page.get_attribute("#pose-state", "class") == "cam-state cam-state-red"
        # the chart: one point per measured check, each above the threshold line
        ch = page.evaluate(CHART)
        measured = [x for x in ph["history"] if x["error_deg"] is not None]
        assert sorted(p["id"] for p in ch["points"]) == sorted(x["id"] for x in measured)
        by_id = {x["id"]: x["error_deg"] for x in measured}
        assert all(abs(p["error"] - by_id[p["id"]]) < 1e-9 for p in ch["points"]), ch
        assert ch["threshold"] == ph["threshold_deg"] and all(p["over"] for p in ch["points"])
        assert all(p["cy"] < ch["thresholdY"] for p in ch["points"]), ch  # drawn above it
        assert ch["top"] >= max(by_id.values())
        page.screenshot(path=str(SHOTS / "camera-health-panel-desktop.png"))

        # check now: a fourth measured check, in the panel and its chart
        page.click("#pose-check")
        page.wait_for_function(
            "() => document.querySelectorAll('#pose-chart circle.pose-pt').length === 4",
            timeout=20000,
        )
        assert page.inner_text("#pose-msg").startswith(en["pose.checked"].split("{n}")[0])
        after = c.get(f"/api/v1/cameras/{cam}/pose-health", headers=ADMIN).json()
        assert len(after["history"]) == 4
        # a check made elsewhere (the background checker, another supervisor) arrives live
        r = c.post(f"/api/v1/cameras/{cam}/pose-health/check", headers=ADMIN)
        assert r.status_code == 200, r.text
        page.wait_for_function(
            "() => document.querySelectorAll('#pose-chart circle.pose-pt').length === 5",
            timeout=10000,
        )

        # capture a reference view: the count goes from 1 to 2, as the API says
        page.click("#pose-ref")
        page.wait_for_function(
            "() => document.getElementById('pose-ref-count')?.textContent === '2'",
            timeout=10000,
        )
        refs = c.get(f"/api/v1/cameras/{cam}/reference-views", headers=ADMIN).json()
        assert len(refs) == 2 and page.locator("#pose-refs li").count() == 2
        assert page.locator(f"#pose-refs li[data-ref='{refs[0]['id']}'] img").count() == 1

        # the camera_fault alarm in the list: its kind's label, the camera, no mine
        page.click("button[data-tab=alarms]")
        row = page.locator("#alarm-table tr:has(td[data-kind=camera_fault])")
        row.wait_for(timeout=5000)
        cells = row.locator("td").all_inner_texts()
        assert cells[1] == en["code.camera_fault"] and cells[3] == "" and cells[4] == "Eggishorn"
        row.locator("a.open-detail").click()
        page.wait_for_function(
            "() => document.querySelector('#detail-facts [data-fact=camera_health]') !== null"
        )
        health = page.inner_text("#detail-facts [data-fact=camera_health] dd")
        assert en["camhealth.reason.drifted"].split()[0] in health, health
        page.wait_for_function(
            "(t) => document.getElementById('detail-replay').textContent.includes(t)",
            arg=en["camhealth.no_replay"],
        )
        # resolved as a fault, not as a violation
        confirm = page.inner_text("#detail-actions .resolve-confirmed")
        assert confirm == en["camhealth.resolve_confirmed"], confirm
        page.screenshot(path=str(SHOTS / "camera-health-fault-alarm-desktop.png"))

        # accept the correction: a new calibration version, and nothing left to accept
        open_camera(page, ids["camera"])
        page.click("#pose-accept")
        page.wait_for_function(
            "() => document.getElementById('pose-msg').textContent.includes('2')", timeout=10000
        )
        assert page.inner_text("#pose-msg") == en["pose.accepted"].replace("{v}", "2")
        cals = c.get(f"/api/v1/cameras/{cam}/calibrations", headers=ADMIN).json()["items"]
        assert [x["version"] for x in cals if x["is_active"]] == [2]
        assert page.is_disabled("#pose-accept")
        # the camera is trusted again; its pose is not known until the new version is measured
        page.wait_for_function(PANEL, arg=cam)
        assert page.evaluate(FACTS)["pose"].startswith(en["pose.state.unknown"])
        page.wait_for_function(
            "(w) => document.getElementById('pose-state').textContent === w",
            arg=en["camhealth.state.green"],
        )
        assert errors == [] and failed == [], (errors, failed)
        page.close()

        # a supervisor on a phone, in Chinese: the panel under the picture, check now only
        zh = CATALOGUE["zh-CN"]
        page = browser.new_page(
            viewport={"width": 390, "height": 844},
            locale="zh-CN",
            timezone_id="Asia/Shanghai",
            has_touch=True,
            is_mobile=True,
        )
        errors = watch(page)
        sign_in(page, base, SUP_USER, PASSWORD)
        open_camera(page, ids["camera"])
        assert page.inner_text("#pose-title") == zh["pose.title"]
        assert page.locator("#pose-check").is_visible()
        assert page.locator("#pose-ref").count() == 0 and page.locator("#pose-accept").count() == 0
        width = page.evaluate("() => [document.documentElement.scrollWidth, innerWidth]")
        assert width[0] <= width[1], width  # nothing sideways
        page.wait_for_function(SETTLED, arg=cam, timeout=10000)
        page.screenshot(path=str(SHOTS / "camera-health-camera-phone.png"))
        page.locator("#pose-panel").screenshot(path=str(SHOTS / "camera-health-panel-phone.png"))
        # the API's refusal in the panel: the silent camera has no frame to check
        open_camera(page, ids["silent"])
        page.click("#pose-check")
        page.wait_for_function("() => document.getElementById('pose-error').textContent !== ''")
        refusal = page.inner_text("#pose-error")
        assert refusal.startswith(zh["pose.action_failed"].split("{error}")[0]), refusal
        assert "no still frame" in refusal, refusal  # the server's reason, as text
        page.click("button[data-tab=map]")
        page.click("#side-toggle")
        page.locator(f"{li} .cam-state").wait_for(state="visible")
        # the correction accepted, the camera is trusted again; the silent one says why not
        assert page.inner_text(f"{li} .cam-state") == zh["camhealth.state.green"]
        assert page.inner_text(f"{li} .cam-reasons") == ""
        assert zh["camhealth.reason.never_seen"] in page.inner_text(f"{quiet} .cam-reasons")
        page.screenshot(path=str(SHOTS / "camera-health-map-phone.png"))
        assert errors == [], errors
