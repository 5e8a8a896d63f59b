"""The two-step mine import in the browser (issue 20): a GBK Shapefile zip previewed with its
Chinese names, CRS and guessed columns, imported unchanged; a file without .prj asks for a
CRS beside the CRS field."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest
from pyproj import Geod

from tests.browser.conftest import SHOTS, XSS, sign_in
from tests.conftest import ADMIN
from tests.servers import running_server, server_env
from tests.test_mine_files import GBK_COLS, _block, _ll, _shp_zip

PASSWORD = "a long enough password"
OUT = Path("/tmp/h20")


def _watch(page) -> list[str]:  # type: ignore[no-untyped-def]
    """Console errors, uncaught exceptions and any dialog (an XSS alert) of a page."""
    errors: list[str] = []

    def console(m) -> None:  # type: ignore[no-untyped-def]
        if m.type == "error" and "status of 422" not in m.text:  # the refusals we provoke
            errors.append(m.text)

    page.on("console", console)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("dialog", lambda d: (errors.append(f"dialog {d.message}"), d.dismiss()))
    return errors


def _shot(page, name: str) -> None:  # type: ignore[no-untyped-def]
    """A screenshot in the test artefacts (and /tmp/h20 when it exists)."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / name), full_page=False)
    if OUT.is_dir():
        page.screenshot(path=str(OUT / name), full_page=False)


def test_gbk_shapefile_is_previewed_then_imported(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    cols = {k: [*v, v[0]] for k, v in GBK_COLS.items()}
    cols["矿山名称"][2] = XSS + "矿"  # a name that would be markup if drawn as HTML
    cols["许可证号"][2] = "C4200002011013120110003"
    shp = tmp_path / "采矿权范围.zip"
    shp.write_bytes(_shp_zip(tmp_path / "shp", [_block(), _block(1000), _block(2000)], cols, "GBK"))
    env = server_env(f"sqlite:///{tmp_path / 'imp.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "gis", "role": "admin", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        ctx = browser.new_context(viewport={"width": 1920, "height": 1080}, locale="zh-CN")
        page = ctx.new_page()
        errors = _watch(page)
        sign_in(page, base, "gis", PASSWORD)
        page.click("button[data-tab=admin]")
        assert page.inner_text("#import-preview") == "预览"
        page.set_input_files("#import-form input[name=file]", str(shp))
        page.click("#import-preview")
        page.locator("#import-preview-out table.import-features").wait_for(timeout=20000)
        out = page.locator("#import-preview-out")
        fact = lambda k: out.locator(f"dd[data-fact={k}]").inner_text()  # noqa: E731
        assert fact("format") == "shapefile" and fact("encoding") == "GBK"
        assert fact("crs") == "EPSG:4547" and fact("features").startswith("3 个要素 → 3 个矿山")
        rows = out.locator("table.import-features tbody tr")
        assert rows.count() == 3
        first = [rows.nth(0).locator("td").nth(i).inner_text() for i in range(8)]
        assert first[:4] == [
            "大冶铁矿",
            "C4200002011013120110001",
            "2020-01-01 – 2030-12-31",
            "180.0 – 320.0",
        ]
        geod = abs(Geod(ellps="WGS84").geometry_area_perimeter(_ll(_block()))[0])
        assert first[4] == f"{geod / 1e6:.4f}"  # ~0.24 km², by pyproj directly
        lon0, lat0, lon1, lat1 = _ll(_block()).bounds
        assert first[5] == f"{lon0:.5f}, {lat0:.5f}, {lon1:.5f}, {lat1:.5f}"
        assert first[7] == "新建"
        assert rows.nth(1).locator("td").first.inner_text() == "铜绿山铜矿"
        assert rows.nth(1).locator("td").nth(3).inner_text() == "-50.0 – 150.0"
        assert rows.nth(2).locator("td").first.inner_text() == XSS + "矿"  # as text
        assert page.locator("#import-preview-out img").count() == 0
        # the guessed mapping, preset and marked; every column of the file offered
        want = {
            "name": "矿山名称",
            "licence_no": "许可证号",
            "valid_from": "有效期起",
            "valid_to": "有效期止",
            "elevation_range": "开采标高",
        }
        for field, column in want.items():
            sel = out.locator(f"select[data-field={field}]")
            assert sel.input_value() == column, field
            assert out.locator(f"tr[data-field={field}] .guessed").inner_text() == "自动识别"
        options = out.locator("select[data-field=name] option").all_inner_texts()
        assert options == ["— 不读取 —", *GBK_COLS]
        assert out.locator("select[data-field=part]").input_value() == ""
        assert out.locator("tr[data-field=part] .guessed").count() == 0
        assert c.get("/api/v1/mines", headers=ADMIN).json()["items"] == []  # nothing stored
        _shot(page, "import-preview-zh-CN.png")

        # changing a column previews again: 开采标高 as the block number is not a number,
        # so the preview is refused beside that select; back to none, previewed again
        page.select_option("select[data-field=part]", "开采标高")
        page.locator("#import-form .error[data-loc*=part]").wait_for(timeout=20000)
        assert "stale" in out.get_attribute("class")
        page.select_option("select[data-field=part]", "")
        page.locator("#import-form .error").wait_for(state="detached", timeout=20000)
        assert "stale" not in out.get_attribute("class")
        assert out.locator("select[data-field=part]").input_value() == ""

        # import unchanged
        page.click("#import-go")
        page.locator("#import-result", has_text="新建 3 个").wait_for(timeout=20000)
        assert page.locator("#import-form .error").count() == 0
        mines = {m["licence_no"]: m for m in c.get("/api/v1/mines", headers=ADMIN).json()["items"]}
        m0 = mines["C4200002011013120110001"]
        assert m0["name"] == "大冶铁矿" and m0["crs"] == "EPSG:4547"
        assert (m0["min_elevation_m"], m0["max_elevation_m"]) == (180.0, 320.0)
        assert m0["area_m2"] == pytest.approx(geod, rel=1e-6)
        assert mines["C4200002011013120110003"]["name"] == XSS + "矿"
        page.locator("#admin-mine-list li", has_text="大冶铁矿").wait_for(timeout=5000)
        assert not errors, errors
        ctx.close()


def test_a_shapefile_without_prj_asks_for_the_crs(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    one = {k: v[:1] for k, v in GBK_COLS.items()}
    shp = tmp_path / "noprj.zip"
    shp.write_bytes(_shp_zip(tmp_path / "shp", [_block()], one, "GBK", ("shp", "shx", "dbf")))
    env = server_env(f"sqlite:///{tmp_path / 'imp.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "gis", "role": "admin", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        ctx = browser.new_context(viewport={"width": 1920, "height": 1080}, locale="en-US")
        page = ctx.new_page()
        errors = _watch(page)
        sign_in(page, base, "gis", PASSWORD)
        page.click("button[data-tab=admin]")
        page.set_input_files("#import-form input[name=file]", str(shp))
        page.click("#import-preview")
        err = page.locator("#import-form label:has(input[name=crs]) + .error")
        err.wait_for(timeout=20000)
        assert "crs" in err.get_attribute("data-loc")
        # no .cpg: the encoding is detected (GB18030, GBK's superset); GBK chosen by hand
        page.select_option("#import-form select[name=encoding]", "GBK")
        err.wait_for(timeout=20000)  # still no CRS
        page.fill("#import-form input[name=crs]", "EPSG:4547")
        page.locator("#import-form input[name=crs]").dispatch_event("change")
        out = page.locator("#import-preview-out")
        out.locator("table.import-features").wait_for(timeout=20000)
        assert page.locator("#import-form .error").count() == 0
        assert out.locator("dd[data-fact=encoding]").inner_text() == "GBK"
        assert out.locator("dd[data-fact=crs]").inner_text() == "EPSG:4547"
        assert out.locator("table.import-features tbody td").first.inner_text() == "大冶铁矿"
        _shot(page, "import-preview-crs-en.png")
        page.click("#import-go")
        page.locator("#import-result", has_text="1 created").wait_for(timeout=20000)
        (m,) = c.get("/api/v1/mines", headers=ADMIN).json()["items"]
        assert m["name"] == "大冶铁矿" and m["crs"] == "EPSG:4547"
        assert not errors, errors
        ctx.close()
