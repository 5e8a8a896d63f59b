"""The API docs page in the browser with every other host unreachable: Swagger UI still
renders the operations (its assets are vendored, not loaded from a CDN)."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit

from tests.browser.conftest import SHOTS
from tests.servers import running_server, server_env


def test_docs_render_offline(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Requests to any host but the server are aborted; /docs still lists the operations
    and asked for nothing outside."""
    env = server_env(f"sqlite:///{tmp_path / 'docs.db'}", tmp_path)
    with running_server(env) as base:
        own = urlsplit(base).netloc
        outside: list[str] = []

        def gate(route) -> None:  # type: ignore[no-untyped-def]
            """Let the server's own requests through; abort and note any other."""
            url = route.request.url
            if urlsplit(url).netloc == own:
                route.continue_()
            else:
                outside.append(url)
                route.abort()

        page = browser.new_page(viewport={"width": 1920, "height": 1080})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.route("**/*", gate)
        page.goto(f"{base}/docs")
        page.locator(".opblock").first.wait_for(timeout=15000)
        # a spec this large is rendered near the viewport only: scroll through it, collecting
        # the operations' paths on the way
        seen: set[str] = set()
        for _ in range(200):
            seen.update(page.locator(".opblock-summary-path").all_inner_texts())
            if page.evaluate("innerHeight + scrollY >= document.body.scrollHeight - 2"):
                break
            page.mouse.wheel(0, 900)
            page.wait_for_timeout(50)
        assert len(seen) > 60, sorted(seen)
        assert {"/api/v1/alarms", "/ogc/collections", "/api/v1/alerts.cap"} <= seen, sorted(seen)
        page.evaluate("scrollTo(0, 0)")
        assert "PitWatch" in page.locator(".info .title").inner_text()
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / "docs-offline-1920.png"))
        assert outside == [] and errors == [], (outside, errors)
