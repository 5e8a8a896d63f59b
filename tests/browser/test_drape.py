"""The frame on the map in real Chromium: the layer switch, the draped picture in its pane
under the licences, the opacity slider remembered, a new frame draped live, a slewing
head's frame never draped, whole zoom levels asked for."""

from __future__ import annotations

import re
from datetime import timedelta
from pathlib import Path

import httpx

from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN
from tests.ingest_helpers import jpeg, make_site, post_frame, t0
from tests.servers import running_server, server_env
from tests.test_spatial_api import PTZ

USER, PASSWORD = "root", "a long enough password"
IMG = ".leaflet-drape-pane img.drape-image"


def test_drape_layer_opacity_and_live_frame(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    env = server_env(f"sqlite:///{tmp_path / 'drape.db'}", tmp_path)
    SHOTS.mkdir(parents=True, exist_ok=True)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        site = make_site(c)
        fid = post_frame(c, site, t0())
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": USER, "role": "admin", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        page = browser.new_page(viewport={"width": 1366, "height": 768})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        asked: list[str] = []
        page.on("request", lambda q: asked.append(q.url) if "/ortho.png" in q.url else None)
        sign_in(page, base, USER, PASSWORD)
        assert page.locator(IMG).count() == 0  # off by default
        page.hover(".leaflet-control-layers")
        page.get_by_label("Camera pictures on the terrain").check()
        img = page.locator(f"{IMG}[data-frame='{fid}']")
        img.wait_for(state="attached", timeout=30000)
        page.wait_for_function(
            f'() => {{ const i = document.querySelector("{IMG}"); '
            "return i && i.complete && i.naturalWidth > 0 && i.src.startsWith('blob:'); }"
        )
        # under the overlay pane where the licences and detections are, over the base map
        z = page.evaluate(
            "() => ['drape', 'overlay', 'tile'].map(p => "
            "Number(getComputedStyle(document.querySelector(`.leaflet-${p}-pane`)).zIndex))"
        )
        assert z[2] < z[0] < z[1], z
        assert page.locator(".leaflet-overlay-pane path").count() >= 2  # the licences, above
        # the opacity slider: applied at once and remembered
        slider = page.locator("#drape-opacity")
        assert slider.is_visible()
        slider.fill("30")
        assert float(img.evaluate("i => i.style.opacity")) == 0.3
        page.screenshot(path=str(SHOTS / "map-drape.png"))
        # a new still frame arrives on the live stream: its picture replaces the old one
        fid2 = post_frame(c, site, t0() + timedelta(seconds=10))
        page.locator(f"{IMG}[data-frame='{fid2}']").wait_for(state="attached", timeout=30000)
        assert page.locator(IMG).count() == 1
        # a newer frame taken while the head slewed is not draped, nor after a reload
        r = c.post(
            f"/api/v1/cameras/{site.camera_id}/frames",
            headers=ADMIN,
            data={
                "captured_at": (t0() + timedelta(seconds=20)).isoformat(),
                "moving": "true",
                **{k: str(v) for k, v in PTZ.items()},
            },
            files={"file": ("f.jpg", jpeg(), "image/jpeg")},
        )
        assert r.status_code == 201 and r.json()["moving"] is True, r.text
        # a reload keeps the layer on and the opacity
        page.reload()
        page.wait_for_selector("body[data-ready='1']", timeout=15000)
        page.locator(f"{IMG}[data-frame='{fid2}']").wait_for(state="attached", timeout=30000)
        assert page.locator("#drape-opacity").input_value() == "30"
        assert float(page.locator(IMG).evaluate("i => i.style.opacity")) == 0.3
        assert page.locator(IMG).count() == 1
        assert asked and all(re.search(r"\?zoom=\d+$", u) for u in asked), asked
        page.hover(".leaflet-control-layers")
        page.get_by_label("Camera pictures on the terrain").uncheck()
        assert page.locator(IMG).count() == 0 and page.locator("#drape-opacity").count() == 0
        assert errors == [], errors
