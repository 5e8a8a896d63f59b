"""The API docs page works with no internet: Swagger UI comes from static/vendor."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.db.migrate import upgrade
from app.main import create_app
from tests.conftest import make_settings


@pytest.fixture
def sqlite_client(tmp_path: Path) -> Iterator[TestClient]:
    """An app on a migrated SQLite file (the docs page does not depend on the backend)."""
    url = f"sqlite:///{tmp_path / 'pitwatch.db'}"
    upgrade(url)
    with TestClient(create_app(make_settings(url, tmp_path))) as c:
        yield c


def test_docs_page_loads_nothing_from_outside_the_server(sqlite_client: TestClient) -> None:
    """/docs names no http(s) URL; every script, stylesheet, icon and the OpenAPI document
    it refers to is served by the app itself."""
    r = sqlite_client.get("/docs")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    assert re.findall(r"(?:https?:)?//[\w.-]+", html) == []
    refs = re.findall(r'(?:src|href)="([^"]+)"', html) + re.findall(r"url: '([^']+)'", html)
    assert {
        "/static/vendor/swagger-ui/swagger-ui-bundle.js",
        "/static/vendor/swagger-ui/swagger-ui.css",
        "/openapi.json",
    } <= set(refs)
    for ref in refs:
        assert ref.startswith("/") and not ref.startswith("//"), ref
        got = sqlite_client.get(ref)
        assert got.status_code == 200 and got.content, ref
    assert sqlite_client.get("/redoc").status_code == 404  # ReDoc is not vendored
    vendor = Path(__file__).resolve().parents[1] / "static" / "vendor" / "swagger-ui"
    assert (vendor / "LICENSE").is_file() and (vendor / "README.md").is_file()
