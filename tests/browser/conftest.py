"""Browser fixtures: the system Chromium driven by Playwright, and signing in."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator

import pytest

from tests.conftest import IN_CI, ROOT

SHOTS = ROOT / "test-artifacts" / "screenshots"
CHROMIUM = (
    os.environ.get("PITWATCH_CHROMIUM")
    or shutil.which("chromium")
    or shutil.which("chromium-browser")
)
XSS = "<img src=x onerror=alert(1)>"


@pytest.fixture
def browser() -> Iterator[object]:
    """The system Chromium, headless."""
    if not CHROMIUM:
        if IN_CI:
            pytest.fail("CI=true but no chromium on this machine")
        pytest.skip("no chromium: apt-get install -y chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM,
            headless=True,
            args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"],
        )
        yield b
        b.close()


def sign_in(page, base: str, user: str, password: str) -> None:  # type: ignore[no-untyped-def]
    """Open the page and sign in."""
    page.goto(f"{base}/")
    page.fill("input[name=username]", user)
    page.fill("input[name=password]", password)
    page.click("button[type=submit]")
    page.wait_for_selector("body[data-ready='1']", timeout=15000)


def watch_errors(page, responses: bool = False) -> list[str]:  # type: ignore[no-untyped-def]
    """The page's uncaught errors and console errors as they come (and, with `responses`,
    every answer of 400 or more with its URL), for a test to assert there are none."""
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    if responses:
        page.on("response", lambda r: r.status >= 400 and errors.append(f"{r.status} {r.url}"))
    return errors
