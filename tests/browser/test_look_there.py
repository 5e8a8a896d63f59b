""" "Look there" end to end in `pitwatch demo`, in real Chromium (zh-CN, Asia/Shanghai): a
click next to a licence corner snaps to it; the popup lists the cameras that can see it;
pressing Tower A's button queues the move, the demo's tower takes it over its command
channel and turns (its ONVIF head reports the new reading); at the PTZ of the next
settled frame the renderer's forward camera model (the demo's truth: it draws the frames)
puts the corner within 10 px of the picture's centre. That checks the server's inverse
(app/geo/aim.py) and the whole chain — the PTZ mapping to ONVIF values, the head, its
reading back in the frame — against the forward model; it shares that forward model with
the server, so a wrong camera model would not show here (tests/test_look_there.py checks
the aim against a geodesic computation instead)."""

from __future__ import annotations

import math
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.demo.render import view, world_for
from app.demo.scenario import CAMERAS, Preset
from app.geo.georef import project
from tests.browser.conftest import SHOTS, sign_in
from tests.servers import demo_process, free_port

CENTRE = ((CAMERAS[0].width - 1) / 2, (CAMERAS[0].height - 1) / 2)
FETCH = "async (p) => (await fetch('/api/v1' + p, { credentials: 'same-origin' })).json()"


def _wait(page: Any, js: str, arg: Any = None, timeout_s: float = 60.0) -> Any:
    """Poll a page fetch until it returns something truthy."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = page.evaluate(js, arg)
        if got:
            return got
        time.sleep(0.5)
    raise AssertionError(f"timed out: {js[:80]}")


def test_click_a_licence_corner_and_the_camera_turns_to_it(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    port = free_port()
    proc = demo_process(tmp_path / "demo", port, "--interval", "1", "--duration", "240")
    try:
        assert proc.stdout is not None
        out = ""
        while "Ctrl-C stops everything" not in out:
            line = proc.stdout.readline()
            assert line, out
            out += line
        password = re.search(r"or admin / (\S+)\)", out).group(1)  # type: ignore[union-attr]
        base = f"http://127.0.0.1:{port}"
        world = world_for()
        ctx = browser.new_context(
            viewport={"width": 1920, "height": 1080}, locale="zh-CN", timezone_id="Asia/Shanghai"
        )
        page = ctx.new_page()
        sign_in(page, base, "admin", password)
        cams = page.evaluate(FETCH, "/cameras")["items"]
        tower_a = next(c for c in cams if c["name"] == CAMERAS[0].name)
        # a licence corner Tower A can see
        mines = page.evaluate(FETCH, "/mines")["items"]
        corner = None
        for m in mines:
            for lon, lat in m["licensed_area"]["coordinates"][0][:-1]:
                q = f"/cameras/look?longitude={lon}&latitude={lat}&field_width_m=60"
                opts = page.evaluate(FETCH, q)["options"]
                if any(o["camera_id"] == tower_a["id"] and o["can_see"] for o in opts):
                    corner = (lon, lat)
                    break
            if corner:
                break
        assert corner, "no licence corner is visible from Tower A"
        # wait for the first frames so the pick has pictures, then click 5 px off the corner
        _wait(page, "() => document.querySelectorAll('#camera-list li[data-health=online]').length")
        xy = page.evaluate(
            """async ([lat, lon]) => {
                const m = (await import('/static/js/map.js')).getMap();
                m.setView([lat, lon], 16, { animate: false });
                const p = m.latLngToContainerPoint([lat, lon]);
                return [p.x, p.y];
            }""",
            [corner[1], corner[0]],
        )
        box = page.locator("#map").bounding_box()
        page.mouse.click(box["x"] + xy[0] + 4, box["y"] + xy[1] - 3)
        page.wait_for_selector("#pick-popup .pick-corner", timeout=20000)
        page.locator(".look-width").select_option("60")
        go = page.locator(f".look-go[data-camera-id='{tower_a['id']}']")
        go.wait_for(timeout=20000)
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / "look-there-popup.png"))
        go.click()
        page.wait_for_selector(".look-status[data-state=done]", state="attached", timeout=60000)
        assert "已转到位" in page.inner_text("#cam-pick")
        cmd = page.evaluate(FETCH, f"/cameras/{tower_a['id']}/commands?limit=5")["items"][0]
        assert cmd["kind"] == "goto" and cmd["status"] == "done", cmd
        assert cmd["target"]["kind"] == "licence_corner"
        assert math.isclose(cmd["target"]["longitude"], corner[0], abs_tol=1e-9)  # snapped

        def settled() -> Any:
            f = page.evaluate(FETCH, f"/cameras/{tower_a['id']}/frames/latest")
            p = f.get("ptz") or {}
            ok = not f.get("moving") and all(
                abs(p.get(k, 1e9) - cmd["ptz"][k]) < 1e-3 * max(1.0, abs(cmd["ptz"][k]))
                for k in ("tilt", "zoom")
            )
            dpan = abs((p.get("pan", 1e9) - cmd["ptz"]["pan"] + 180) % 360 - 180)
            return f if ok and dpan < 1e-3 else None

        frame = None
        end = time.monotonic() + 90
        while frame is None and time.monotonic() < end:
            frame = settled()
            time.sleep(0.5)
        assert frame is not None, "Tower A never sent a settled frame at the commanded PTZ"
        # the demo's true camera at the frame's reading sees the corner at the centre
        p = frame["ptz"]
        v = view(world, CAMERAS[0], Preset(p["pan"], p["tilt"], p["zoom"]))
        pr = project(v.site, v.model, np.array([corner[0]]), np.array([corner[1]]))
        assert pr.in_frame[0] and pr.visible[0]
        off = math.hypot(pr.uv[0, 0] - CENTRE[0], pr.uv[0, 1] - CENTRE[1])
        print(f"look there: the corner is {off:.2f} px from the centre")
        assert off < 10.0, (off, pr.uv[0])
        # and the camera view shows that camera's new picture
        page.wait_for_function(
            "(id) => document.getElementById('cam-canvas')?.dataset.cameraId === id",
            arg=str(tower_a["id"]),
            timeout=20000,
        )
        # the patrol under the picture: the scripted stop; "add current view" takes the
        # commanded PTZ of the newest frame; saved, the server has both stops
        page.wait_for_selector(f"#patrol-panel[data-camera='{tower_a['id']}'] tbody tr")
        assert page.locator("#patrol-panel tbody tr").count() == 1
        page.click("#patrol-add")
        page.wait_for_function(
            "() => document.querySelectorAll('#patrol-panel tbody tr').length === 2"
        )
        page.click("#patrol-save")
        page.wait_for_selector("#patrol-status[data-state=saved]")
        got = page.evaluate(FETCH, f"/cameras/{tower_a['id']}/patrol")["presets"]
        assert len(got) == 2 and abs(got[1]["tilt"] - cmd["ptz"]["tilt"]) < 1e-3, got
        page.screenshot(path=str(SHOTS / "look-there-camera.png"))
        ctx.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
