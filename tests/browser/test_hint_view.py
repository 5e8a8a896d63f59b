"""The suspected-excavator hint on the map (issue 21), in real Chromium at 1920×1080 and
390×844, zh-CN in Asia/Shanghai: a truck standing at one spot inside the licence for
more than 10 minutes (real batches through POST /detections) gets the hint while the page
is open; its site track's marker is ringed in amber at once (the `track.hinted` live
event), the legend explains the ring, and the popup gives the hint, since when, and the
ground speed the server's motion filter measured (the popup stays open and is refreshed
across live redraws); when the truck drives off, the ring goes, live."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path
from zoneinfo import ZoneInfo

import httpx
import pytest

from tests.browser.conftest import SHOTS, add_user, sign_in, watch_errors
from tests.conftest import ADMIN, ROOT
from tests.ingest_helpers import PTZ, Site, batch, box, make_site
from tests.servers import running_server, server_env
from tests.test_tracks_api import _frame

ZH = json.loads((ROOT / "static/i18n/zh-CN.json").read_text("utf-8"))
ZONE = "Asia/Shanghai"
USER, PASSWORD = "zhao", "a long enough password"
STEP_S = 30  # a batch every 30 s of capture time
BEFORE = 12  # batches before the page opens: 5.5 minutes of standing, no hint yet
AFTER = 14  # batches while it is open: past the 10 minutes that give the hint


def _fixed(x: float) -> str:
    """A number as JavaScript's toFixed(1) prints it (halves up, as the server's 2-decimal
    values are exact in decimal)."""
    return str(Decimal(str(x)).quantize(Decimal("0.1"), ROUND_HALF_UP))


def _truck(s: Site) -> dict:  # type: ignore[type-arg]
    """The truck standing at the `inside` spot of the licence."""
    return {"class": "truck", "bbox": box(s.px["inside"]), "track_id": "digger"}


def _open_popup(page, st: int):  # type: ignore[no-untyped-def]
    """Click the site track's marker; its popup once shown."""
    page.locator(f"path.site-track-marker[data-site-track='{st}']").dispatch_event("click")
    pop = page.locator(f".site-track-popup[data-site-track='{st}']")
    pop.wait_for(state="visible", timeout=10000)
    return pop


def _stand(c: httpx.Client, s: Site, start: datetime, ks: range) -> list[dict]:  # type: ignore[type-arg]
    """The truck at the `inside` spot, one batch every STEP_S; its detections."""
    out = []
    for k in ks:
        body = batch(s, [_truck(s)], start + timedelta(seconds=STEP_S * k))
        r = c.post("/api/v1/detections", headers=ADMIN, json=body)
        assert r.status_code == 201, r.text
        out.append(r.json()["detections"][0])
    return out


@pytest.mark.parametrize("size", [(1920, 1080), (390, 844)], ids=["desktop", "phone"])
def test_a_hinted_truck_is_ringed_live_and_its_popup_says_why(  # type: ignore[no-untyped-def]
    browser, tmp_path: Path, size: tuple[int, int]
) -> None:
    """No ring before the hint; the ring and the popup's hint after it, live."""
    from playwright.sync_api import expect

    env = server_env(f"sqlite:///{tmp_path / 'hint.db'}", tmp_path, PITWATCH_SITE_TIMEZONE=ZONE)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        s = make_site(c)
        add_user(c, USER, "supervisor", PASSWORD)
        start = datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=20)
        _frame(c, s.camera_id, PTZ, start, 1920, 1080, seed=3)  # the camera has a picture
        first = _stand(c, s, start, range(BEFORE))
        assert all(d["physics"]["hint"] is None for d in first), [d["physics"] for d in first]
        st = first[-1]["site_track_id"]
        assert st is not None and all(d["site_track_id"] == st for d in first)

        ctx = browser.new_context(
            viewport={"width": size[0], "height": size[1]}, locale="zh-CN", timezone_id=ZONE
        )
        page = ctx.new_page()
        errors = watch_errors(page, min_status=400)
        sign_in(page, base, USER, PASSWORD)
        marker = f"path.site-track-marker[data-site-track='{st}']"
        ring = f"path.site-track-hinted[data-site-track='{st}']"
        page.wait_for_selector(marker, timeout=15000)
        assert page.locator(ring).count() == 0  # not hinted yet
        legend = page.locator("#map-legend [data-site-hint]")
        assert (
            legend.count() == 1
            and (legend.text_content() or "").strip() == ZH["sitetrack.legend_hinted"]
        )

        later = _stand(c, s, start, range(BEFORE, BEFORE + AFTER))
        hinted = [d for d in later if d["physics"]["hint"] == "suspected_excavator"]
        assert hinted and all(d["alarm_id"] is None for d in later), [d["physics"] for d in later]
        page.wait_for_selector(ring, timeout=15000)  # live: no reload
        assert page.get_attribute(ring, "data-hint") == "suspected_excavator"
        amber = page.evaluate(
            "getComputedStyle(document.documentElement).getPropertyValue('--amber')"
        ).strip()
        assert page.get_attribute(ring, "stroke") == amber

        # the popup: the hint in words and since when (site time); no speed from sparse
        # sightings (30 s apart: the motion filter starts again after 10 s)
        track = c.get(f"/api/v1/tracks/{st}", headers=ADMIN).json()
        assert track["hint"] == "suspected_excavator" and track["speed_updates"] < 4, track
        pop = _open_popup(page, st)
        text = pop.locator("[data-fact='hint']").inner_text()
        assert ZH["sitetrack.hint_suspected_excavator"] in text, text
        since = datetime.fromisoformat(track["hint_since"]).astimezone(ZoneInfo(ZONE))
        assert since.strftime("%H:%M:%S") in text, (text, since)
        assert pop.locator("[data-fact='speed']").count() == 0
        # dense sightings (2 s apart), the popup open
        last = start + timedelta(seconds=STEP_S * (BEFORE + AFTER))
        for k in range(6):
            body = batch(s, [_truck(s)], last + timedelta(seconds=2 * k))
            assert c.post("/api/v1/detections", headers=ADMIN, json=body).status_code == 201
        # the six new positions arrive live: the open popup stays open across the marker's
        # redraws and, refreshed, gives the measured speed
        page.wait_for_selector(
            f"{marker}[data-points='{BEFORE + AFTER + 6}']", state="attached", timeout=15000
        )
        track = c.get(f"/api/v1/tracks/{st}", headers=ADMIN).json()
        assert track["speed_updates"] >= 4 and track["speed_mps"] < 1.0, track
        assert pop.count() == 1
        want = f"{_fixed(track['speed_mps'])} ± {_fixed(track['speed_sigma_mps'])} 米/秒"
        expect(pop.locator("[data-fact='speed']")).to_contain_text(want, timeout=10000)
        # the truck drives off (40 px, some 40 m): the hint is cleared, the ring goes, live
        u, v = s.px["inside"]
        off = {"class": "truck", "bbox": box((u + 40, v)), "track_id": "digger"}
        body = batch(s, [off], last + timedelta(seconds=30))
        r = c.post("/api/v1/detections", headers=ADMIN, json=body)
        assert r.status_code == 201 and r.json()["detections"][0]["physics"]["hint"] is None
        page.wait_for_selector(ring, state="detached", timeout=15000)
        expect(pop.locator("[data-fact='hint']")).to_have_count(0, timeout=10000)
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / f"hint-{size[0]}x{size[1]}.png"))
        assert not errors, errors
        ctx.close()
