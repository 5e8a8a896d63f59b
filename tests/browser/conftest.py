"""Browser fixtures: the system Chromium driven by Playwright, and signing in."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator

import pytest

from tests.conftest import ADMIN, IN_CI, ROOT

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


def watch_errors(page, min_status: int | None = None) -> list[str]:  # type: ignore[no-untyped-def]
    """The page's uncaught errors and console errors as they come (and, with `min_status`,
    every answer of that status or more with its method and URL: the console's "Failed to
    load resource" names none), for a test to assert there are none."""
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    if min_status is not None:
        page.on(
            "response",
            lambda r: (
                r.status >= min_status and errors.append(f"{r.status} {r.request.method} {r.url}")
            ),
        )
    return errors


def add_user(client, name: str, role: str, password: str) -> None:  # type: ignore[no-untyped-def]
    """A dashboard user, made through the API with the bootstrap admin key."""
    r = client.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": name, "role": role, "password": password},
    )
    assert r.status_code == 201, r.text
