"""Errors on the admin cards do not go stale: a refusal on the Users card stays until the
next successful action (which reloads every card), and buttons in the cards say why they
failed."""

from __future__ import annotations

from pathlib import Path

import httpx

from tests.browser.conftest import SHOTS, sign_in
from tests.conftest import ADMIN
from tests.servers import running_server, server_env

PASSWORD = "a long enough password"


def test_users_card_error_is_cleared_by_the_next_success(browser, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """A duplicate user is refused on the Users card; creating a key then clears it (the
    lists reload); a refused key revocation shows on the keys card only, and goes when
    the revocation succeeds."""
    env = server_env(f"sqlite:///{tmp_path / 'users.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=60) as c:
        r = c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "root", "role": "admin", "password": PASSWORD},
        )
        assert r.status_code == 201, r.text
        page = browser.new_page(viewport={"width": 1920, "height": 1080})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        sign_in(page, base, "root", PASSWORD)
        page.click("button[data-tab=admin]")
        users = page.locator("#user-form")
        users_error = page.locator("#user-form .error")

        def create_user(name: str, password: str = PASSWORD) -> None:
            """Fill and send the Users card."""
            users.locator("input[name=username]").fill(name)
            users.locator("input[name=password]").fill(password)
            users.locator("button").click()

        create_user("ann")
        page.locator("#user-list li", has_text="ann (viewer)").wait_for(timeout=5000)
        create_user("ann")
        users_error.wait_for(timeout=5000)
        assert "exists" in users_error.inner_text()

        # a success elsewhere reloads the cards: the old refusal goes with it
        page.fill("#key-form input[name=name]", "detector-1")
        page.click("#key-form button")
        page.locator("#key-list li", has_text="detector-1").wait_for(timeout=5000)
        users_error.wait_for(state="detached", timeout=5000)

        # a refused revocation: said on the keys card, not the users card
        create_user("bea", "short")
        users_error.wait_for(timeout=5000)
        assert "password" in users_error.inner_text()
        page.route(
            "**/api/v1/api-keys/*",
            lambda route: (
                route.fulfill(
                    status=503, content_type="application/json", body='{"detail": "try later"}'
                )
                if route.request.method == "DELETE"
                else route.continue_()
            ),
        )
        revoke = page.locator("#key-list li", has_text="detector-1").get_by_text("Revoke")
        revoke.click()
        page.locator("#key-form .error", has_text="try later").wait_for(timeout=5000)
        assert "password" in users_error.inner_text()  # that one is not cleared by a failure
        page.screenshot(path=str(SHOTS / "admin-card-errors.png"))
        page.unroute("**/api/v1/api-keys/*")
        revoke.click()
        page.locator("#key-list li", has_text="detector-1 ").filter(has_text="revoked").wait_for(
            timeout=5000
        )
        assert page.locator("#key-form .error").count() == 0
        assert users_error.count() == 0
        assert errors == []
