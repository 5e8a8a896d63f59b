"""The map in real Chromium at desktop and phone size: scale bar, mine labels, clickable
alarm markers and cameras (marker and side list), alarm clustering, camera health colours."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.browser.conftest import SHOTS, XSS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import PTZ, fast_alarms, jpeg, make_site, raise_alarm
from tests.servers import running_server, server_env

USER, PASSWORD = "root", "a long enough password"
PILE = 6  # alarms at one spot: one cluster
SIZES = {"desktop": (1920, 1080), "phone": (390, 844)}

# the camera-view test's "settled" check: the picture of camera `id` is drawn
SETTLED = """(id) => document.getElementById('cam-canvas').dataset.cameraId === id
    && !document.getElementById('cam-view').classList.contains('cam-switching')"""


def scene(c: httpx.Client) -> dict[str, Any]:
    """A site with a pile of alarms at one spot, one lone alarm elsewhere, a camera with a
    fresh frame and one that never sent a frame; the ids."""
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    fast_alarms(c, s.expired_id)
    r = c.post(
        f"/api/v1/cameras/{s.camera_id}/frames",
        headers=ADMIN,
        data={
            "captured_at": datetime.now(UTC).isoformat(),
            **{k: str(v) for k, v in PTZ.items()},
        },
        files={"file": ("f.jpg", jpeg(), "image/jpeg")},
    )
    assert r.status_code == 201, r.text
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
    pile = {raise_alarm(c, s, f"pile-{k}")["alarm_id"] for k in range(PILE)}
    assert len(pile) == PILE and None not in pile, pile  # one alarm per machine
    lone = raise_alarm(c, s, "lone", spot="expired")["alarm_id"]
    assert lone is not None
    r = c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": USER, "role": "admin", "password": PASSWORD},
    )
    assert r.status_code == 201, r.text
    return {"camera": s.camera_id, "silent": silent, "lone": lone, "pile": pile}


def on_map(page) -> None:  # type: ignore[no-untyped-def]
    """Back to the map tab."""
    page.click("button[data-tab=map]")
    page.locator("#tab-map").wait_for(state="visible")


def open_side(page) -> None:  # type: ignore[no-untyped-def]
    """The mines and cameras list: beside the map, or (phone) in the drawer opened by its button."""
    toggle = page.locator("#side-toggle")
    if toggle.is_visible() and toggle.get_attribute("aria-expanded") != "true":
        toggle.click()
    page.locator("#side").wait_for(state="visible")


@pytest.mark.parametrize("size", list(SIZES))
def test_map_labels_scale_clusters_clicks_and_camera_health(  # type: ignore[no-untyped-def]
    browser, tmp_path: Path, size: str
) -> None:
    """Scale bar and mine names on the map; the pile of alarms is one counted cluster; the
    lone alarm opens its detail; the camera marker and list entry open the camera view;
    the camera with a fresh frame is online, the one without frames offline."""
    env = server_env(f"sqlite:///{tmp_path / 'map.db'}", tmp_path)
    SHOTS.mkdir(parents=True, exist_ok=True)
    w, h = SIZES[size]
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        ids = scene(c)
        cam, silent = str(ids["camera"]), str(ids["silent"])
        page = browser.new_page(viewport={"width": w, "height": h})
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
        failed: list[str] = []  # HTTP errors (the console's own line for them is not kept)
        page.on("response", lambda r: failed.append(r.url) if r.status >= 400 else None)
        sign_in(page, base, USER, PASSWORD)
        page.wait_for_function(
            "[...document.querySelectorAll('.leaflet-image-layer')].every(i => i.complete)"
        )
        # the scale bar, metric
        scale = page.locator(".leaflet-control-scale-line")
        assert scale.count() == 1 and scale.is_visible()
        assert scale.inner_text().strip().endswith(("m", "km")), scale.inner_text()
        # each mine's name on its licence, as text (the XSS name stays text)
        labels = page.locator(".leaflet-tooltip.mine-label")
        assert labels.count() == 2, labels.all_inner_texts()
        names = " | ".join(labels.all_text_contents())
        assert "Old pit" in names and XSS in names, names
        crowded = page.locator(".mine-label.mine-label-crowded [data-mine]")
        hidden = [e.get_attribute("data-mine") for e in crowded.all()]
        assert len(hidden) < 2  # overlapping labels: one is shown, the other waits for a zoom
        if size == "desktop":
            assert hidden == [] and all(e.is_visible() for e in labels.all())
        assert page.locator("img[src=x]").count() == 0
        # the pile of alarms is one cluster counting them; the lone alarm is its own marker
        cluster = page.locator(f".alarm-cluster [data-count='{PILE}']")
        cluster.wait_for(timeout=5000)
        assert cluster.count() == 1 and cluster.inner_text().strip() == str(PILE)
        assert page.locator(".alarm-marker").count() == 1
        assert page.inner_text("#open-count") == str(PILE + 1)
        # camera health: fresh frame -> online, never a frame -> offline, in the palette's colours
        page.wait_for_function(
            "(id) => document.querySelector(`#camera-list li[data-camera='${id}']`)"
            "?.dataset.health === 'online'",
            arg=cam,
        )
        health = page.evaluate("""() => {
            const css = getComputedStyle(document.documentElement);
            const out = { colours: {}, markers: {}, list: {} };
            for (const h of ['online', 'stale', 'offline']) {
                out.colours[h] = css.getPropertyValue('--cam-' + h).trim();
            }
            for (const p of document.querySelectorAll('path.camera-marker')) {
                out.markers[p.dataset.health] = p.getAttribute('fill');
            }
            for (const li of document.querySelectorAll('#camera-list li[data-camera]')) {
                out.list[li.dataset.camera] = li.dataset.health;
            }
            out.legend = [...document.querySelectorAll('#map-legend [data-health]')]
                .map((e) => e.dataset.health);
            return out;
        }""")
        assert health["list"] == {cam: "online", silent: "offline"}, health
        assert health["markers"] == {
            "online": health["colours"]["online"],
            "offline": health["colours"]["offline"],
        }, health
        assert len(set(health["colours"].values())) == 3, health  # three distinct colours
        assert health["legend"] == ["online", "stale", "offline"], health
        page.screenshot(path=str(SHOTS / f"map-{size}.png"))

        # a click on the camera's marker opens the camera view of that camera
        marker = page.locator("path.camera-marker[data-health=online]")
        box = marker.bounding_box()
        assert box is not None
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.locator("#tab-camera").wait_for(state="visible", timeout=5000)
        assert page.input_value("#cam-select") == cam
        page.wait_for_function(SETTLED, arg=cam, timeout=10000)
        page.screenshot(path=str(SHOTS / f"map-camera-click-{size}.png"))
        # and so does a click on a camera in the side panel's list
        on_map(page)
        open_side(page)
        page.locator(f"#camera-list li[data-camera='{silent}']").click()
        page.locator("#tab-camera").wait_for(state="visible", timeout=5000)
        assert page.input_value("#cam-select") == silent
        on_map(page)
        open_side(page)
        page.locator(f"#camera-list li[data-camera='{cam}']").click()
        page.wait_for_function(SETTLED, arg=cam, timeout=10000)
        assert page.input_value("#cam-select") == cam

        # a click on the lone alarm's marker opens that alarm's detail
        on_map(page)
        page.locator(f".alarm-marker[data-alarm='{ids['lone']}']").click()
        page.locator("#tab-detail").wait_for(state="visible", timeout=5000)
        title = f"Alarm {ids['lone']}:"
        page.wait_for_function(
            "(t) => document.getElementById('detail-title').textContent.startsWith(t)", arg=title
        )
        # a click on the cluster zooms in, the next spreads its alarms out; each opens its detail
        on_map(page)
        for _ in range(3):
            if page.locator(".alarm-marker").count() >= PILE:
                break
            page.locator(".alarm-cluster").click()
            page.wait_for_timeout(800)  # the zoom and spread animations
        assert page.locator(".alarm-marker").count() >= PILE
        one = sorted(ids["pile"])[0]
        page.screenshot(path=str(SHOTS / f"map-cluster-spread-{size}.png"))
        page.locator(f".alarm-marker[data-alarm='{one}']").click()
        page.locator("#tab-detail").wait_for(state="visible", timeout=5000)
        page.wait_for_function(
            "(t) => document.getElementById('detail-title').textContent.startsWith(t)",
            arg=f"Alarm {one}:",
        )
        # a label hidden because it overlapped another shows once its mine is zoomed to
        on_map(page)
        for mine in hidden:
            open_side(page)
            page.locator(f"#mine-list li[data-mine='{mine}']").click()
            page.wait_for_timeout(600)  # the zoom animation
            label = page.locator(f".mine-label [data-mine='{mine}']")
            assert label.is_visible(), mine
        page.screenshot(path=str(SHOTS / f"map-mine-zoom-{size}.png"))
        assert errors == [], errors
        # the only failed request: the camera view asking for the silent camera's frame
        assert {u.split("/api/v1")[1] for u in failed} <= {f"/cameras/{silent}/frames/latest"}
