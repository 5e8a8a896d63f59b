"""Body-size limits, malformed input and pagination cursors."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from fastapi.testclient import TestClient

from app.main import create_app
from tests.conftest import ADMIN, make_settings


def test_json_body_limit(db_url: str, tmp_path: Path) -> None:
    app = create_app(make_settings(db_url, tmp_path, max_json_bytes=2048))
    ring = [[114.3 + i * 1e-5, 25.8] for i in range(400)]
    with TestClient(app) as c:
        r = c.post(
            "/api/v1/mines",
            headers=ADMIN,
            json={
                "name": "big",
                "licence_no": "B",
                "licensed_area": {"type": "Polygon", "coordinates": [ring]},
            },
        )
        assert r.status_code == 413 and "2048" in r.json()["detail"]

        def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it streams
            yield b'{"name": "big", "licence_no": "B", "licensed_area": '
            for _ in range(200):
                yield b"[114.3, 25.8], " * 10

        r = c.post(
            "/api/v1/mines", headers={**ADMIN, "Content-Type": "application/json"}, content=chunks()
        )
        assert r.status_code == 413
        assert c.get("/api/v1/mines", headers=ADMIN).json()["items"] == []


def test_nan_and_garbage_are_422_not_500(client: TestClient) -> None:
    r = client.post(
        "/api/v1/mines",
        headers={**ADMIN, "Content-Type": "application/json"},
        content=b'{"name": "n", "licence_no": "N", "warning_band_m": NaN, '
        b'"licensed_area": {"type": "Polygon", "coordinates": [[[1,2]]]}}',
    )
    assert r.status_code == 422
    assert ["body", "warning_band_m"] in [e["loc"] for e in r.json()["detail"]]
    r = client.post(
        "/api/v1/mines", headers={**ADMIN, "Content-Type": "application/json"}, content=b"{not json"
    )
    assert r.status_code == 422
    r = client.post("/api/v1/cameras", headers=ADMIN, json={"name": "c", "latitude": 91})
    assert r.status_code == 422
    assert ["body", "latitude"] in [e["loc"] for e in r.json()["detail"]]


def test_bad_cursor_and_limit(client: TestClient) -> None:
    r = client.get("/api/v1/mines?cursor=%%%garbage", headers=ADMIN)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "cursor"]
    r = client.get("/api/v1/mines?limit=100000", headers=ADMIN)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "limit"]
    assert client.get("/api/v1/mines/0", headers=ADMIN).status_code == 422
    assert client.get("/api/v1/mines/12345", headers=ADMIN).status_code == 404
