"""The mine entry's Volumes button in real Chromium: the figures shown, as text, and the
difference map laid on the map at its bounds."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import httpx
from pyproj import Transformer
from sqlalchemy import create_engine, text

from tests.browser.conftest import SHOTS, XSS, sign_in
from tests.conftest import ADMIN
from tests.geo.volume_scene import LICENCE_UTM, UTM, X0, Y0, areal_scale, dug, terrain, utm_tiff
from tests.servers import running_server, server_env

USER, PASSWORD = "root", "a long enough password"


def test_volumes_button_shows_cut_and_overlay(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    db = f"sqlite:///{tmp_path / 'vol.db'}"
    env = server_env(db, tmp_path)
    SHOTS.mkdir(parents=True, exist_ok=True)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        ids = []
        for name, data in (
            ("base", utm_tiff(terrain, 5.0)),
            ("march", utm_tiff(dug, 5.0, 700.0, X0 + 200, Y0 - 200)),
        ):
            r = c.post(
                "/api/v1/dems", headers=ADMIN, data={"name": name}, files={"file": ("d.tif", data)}
            )
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
        eng = create_engine(db)
        with eng.begin() as conn:
            conn.execute(
                text("UPDATE dems SET base_dem_id = :b, surveyed_at = :t WHERE id = :i"),
                {"b": ids[0], "t": datetime(2026, 3, 1, tzinfo=UTC), "i": ids[1]},
            )
        eng.dispose()
        t = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True)
        ring = [list(t.transform(x, y)) for x, y in LICENCE_UTM.exterior.coords]
        mine = {"name": XSS, "licence_no": "V-9", "cross_border_radius_m": 200,
                "licensed_area": {"type": "Polygon", "coordinates": [ring]}}  # fmt: skip
        r = c.post("/api/v1/mines", headers=ADMIN, json=mine)
        assert r.status_code == 201, r.text
        mine_id = r.json()["id"]
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": USER, "role": "admin", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, USER, PASSWORD)
        page.click(f"[data-volumes-button='{mine_id}']")
        box = page.locator(f"[data-volumes='{mine_id}']")
        box.locator("strong").first.wait_for(timeout=20000)
        shown = box.inner_text()
        half = round(20 * 60 * 5 / areal_scale())  # 5994 m³ each side of the licence edge
        assert f"{half}" in shown or f"{half - 1}" in shown or f"{half + 1}" in shown, shown
        assert "march" in shown and "base" in shown  # the DEM names (no markup tried in
        # them: Leaflet's layer switcher shows each DEM's hillshade entry as HTML)
        assert page.locator("img[src=x]").count() == 0  # the mine's name stays text
        page.check(f"[data-volumes-overlay='{mine_id}']")
        page.wait_for_function(
            "() => { const i = document.querySelector('img.volumes-image');"
            " return i && i.complete && i.naturalWidth > 0; }"
        )
        page.screenshot(path=str(SHOTS / "volumes-overlay.png"))
        page.uncheck(f"[data-volumes-overlay='{mine_id}']")
        assert page.locator("img.volumes-image").count() == 0
        assert errors == []
