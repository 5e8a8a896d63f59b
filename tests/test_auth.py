"""Authentication and authorisation on every endpoint: keys, sessions, CSRF, rate limit."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from tests.conftest import ADMIN, make_settings

SQ = [[114.3, 25.8], [114.31, 25.8], [114.31, 25.81], [114.3, 25.81], [114.3, 25.8]]
MINE = {"name": "m", "licence_no": "L1", "licensed_area": {"type": "Polygon", "coordinates": [SQ]}}


def _key(client: TestClient, scopes: list[str]) -> str:
    """Create an API key with these scopes and return it."""
    r = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "k", "scopes": scopes})
    assert r.status_code == 201, r.text
    return r.json()["key"]


def _routes(client: TestClient) -> list[tuple[str, str]]:
    """Every (method, path) of the API with ids filled in."""
    spec = client.get("/openapi.json").json()
    out = []
    for path, ops in spec["paths"].items():
        for method in ops:
            out.append(
                (
                    method.upper(),
                    path.replace("{", "")
                    .replace("}", "")
                    .replace("dem_id", "1")
                    .replace("mine_id", "1")
                    .replace("camera_id", "1")
                    .replace("zone_id", "1")
                    .replace("user_id", "1")
                    .replace("key_id", "1")
                    .replace("webhook_id", "1")
                    .replace("message_id", "1")
                    .replace("alarm_id", "1")
                    .replace("track_id", "1")
                    .replace("version", "1")
                    .replace("frame_id", "0" * 32),
                )
            )
    return out


PUBLIC = {
    ("POST", "/api/v1/auth/login"),
    ("GET", "/api/v1/health"),
    ("GET", "/api/v1/health/ready"),
    # the link in each mail: its token is the capability (tests/test_mail.py)
    ("GET", "/api/v1/unsubscribe"),
    ("POST", "/api/v1/unsubscribe"),
}


def test_every_endpoint_needs_auth(client: TestClient) -> None:
    routes = _routes(client)
    assert len(routes) > 25
    for method, path in routes:
        if (method, path) in PUBLIC:
            continue
        r = client.request(method, path)
        assert r.status_code == 401, (method, path, r.status_code)
        r = client.request(method, path, headers={"Authorization": "Bearer not-a-key"})
        assert r.status_code == 401, (method, path, r.status_code)


INGEST = {
    ("POST", "/api/v1/detections"),
    ("POST", "/api/v1/cameras/1/frames"),
    # the detector side's command channel ("look there", patrols)
    ("GET", "/api/v1/cameras/1/commands/next"),
    ("GET", "/api/v1/cameras/1/commands/patrol"),
    ("POST", "/api/v1/cameras/1/commands/command_id/result"),
}


def test_scopes_are_enforced_on_every_endpoint(client: TestClient) -> None:
    """ingest keys only ingest; read keys read; operate keys also handle alarms."""
    ingest = {"Authorization": f"Bearer {_key(client, ['ingest'])}"}
    read = {"Authorization": f"Bearer {_key(client, ['read'])}"}
    operate = {"Authorization": f"Bearer {_key(client, ['read', 'operate'])}"}
    for method, path in _routes(client):
        if (method, path) in PUBLIC or path == "/api/v1/auth/me" or path == "/api/v1/auth/logout":
            continue
        r = client.request(method, path, headers=ingest)
        assert (r.status_code == 403) == ((method, path) not in INGEST), (
            method,
            path,
            r.status_code,
        )
        if path == "/api/v1/events":
            continue  # an allowed request would stream forever; its 401/403 are checked above
        r = client.request(method, path, headers=read)
        reads = (method == "GET" and (method, path) not in INGEST) or path.endswith(
            ("/locate", "/project", "/datums/check")
        )
        wants_more = not reads or path.startswith(
            (
                "/api/v1/users",
                "/api/v1/api-keys",
                "/api/v1/audit",
                "/api/v1/webhooks",
                "/api/v1/mqtt",
            )
        )
        assert (r.status_code == 403) == wants_more, (method, path, r.status_code)
        workflow = (
            "/acknowledge",
            "/resolve",
            "/undo-resolve",
            "/incidents/bulk",
            "/pose-health/check",
            "/cameras/look",
            "/cameras/1/patrol",
            "/templates",  # the equipment-template library (issue 21): supervisors curate it
            "/templates/template_id",
        )
        is_workflow = path.endswith(workflow)
        r = client.request(method, path, headers=operate)
        assert (r.status_code == 403) == (wants_more and not is_workflow), (method, path)


def test_api_key_is_shown_once_hashed_and_revocable(client: TestClient) -> None:
    r = client.post(
        "/api/v1/api-keys", headers=ADMIN, json={"name": "detector", "scopes": ["read"]}
    )
    key, kid = r.json()["key"], r.json()["id"]
    assert key.startswith("pwk_") and len(key) > 40
    listed = client.get("/api/v1/api-keys", headers=ADMIN).json()["items"]
    assert listed[0]["prefix"] == key[:12] and "key" not in listed[0]
    assert key not in str(listed)
    h = {"Authorization": f"Bearer {key}"}
    assert client.get("/api/v1/mines", headers=h).status_code == 200
    assert client.get("/api/v1/api-keys", headers=ADMIN).json()["items"][0]["last_used_at"]
    assert client.delete(f"/api/v1/api-keys/{kid}", headers=ADMIN).status_code == 200
    assert client.get("/api/v1/mines", headers=h).status_code == 401
    bad = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "x", "scopes": ["root"]})
    assert bad.status_code == 422


def _login(client: TestClient, user: str, password: str) -> dict:
    """Sign in; returns the JSON answer."""
    r = client.post("/api/v1/auth/login", json={"username": user, "password": password})
    assert r.status_code == 200, r.text
    return r.json()


def test_session_cookie_csrf_and_roles(client: TestClient) -> None:
    for name, role in (("ada", "admin"), ("vic", "viewer"), ("sue", "supervisor")):
        r = client.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": name, "role": role, "password": "correct horse"},
        )
        assert r.status_code == 201 and "password" not in str(r.json())
    assert (
        client.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "ada", "role": "admin", "password": "correct horse"},
        ).status_code
        == 409
    )
    r = client.post("/api/v1/auth/login", json={"username": "ada", "password": "correct horse"})
    cookie = r.headers["set-cookie"]
    assert "pitwatch_session=" in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie
    csrf = r.json()["csrf_token"]
    assert client.get("/api/v1/auth/me").json()["role"] == "admin"
    assert client.post("/api/v1/mines", json=MINE).status_code == 403  # no CSRF header
    assert (
        client.post("/api/v1/mines", json=MINE, headers={"X-CSRF-Token": "nope"}).status_code == 403
    )
    r = client.post("/api/v1/mines", json=MINE, headers={"X-CSRF-Token": csrf})
    assert r.status_code == 201
    entry = client.get("/api/v1/audit").json()["items"][0]
    assert entry["actor"] == "user:ada" and entry["action"] == "mine.create"
    assert client.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    assert client.get("/api/v1/mines").status_code == 401

    v = _login(client, "vic", "correct horse")
    assert client.get("/api/v1/mines").status_code == 200
    assert (
        client.post(
            "/api/v1/mines",
            json={**MINE, "licence_no": "L2"},
            headers={"X-CSRF-Token": v["csrf_token"]},
        ).status_code
        == 403
    )
    assert client.get("/api/v1/users").status_code == 403
    # an admin demoting or disabling a user ends their sessions
    vic_id = next(
        u["id"]
        for u in client.get("/api/v1/users", headers=ADMIN).json()["items"]
        if u["username"] == "vic"
    )
    client.put(f"/api/v1/users/{vic_id}", headers=ADMIN, json={"is_active": False})
    assert client.get("/api/v1/mines").status_code == 401
    r = client.post("/api/v1/auth/login", json={"username": "vic", "password": "correct horse"})
    assert r.status_code == 401


def test_login_is_rate_limited(db_url: str, tmp_path: Path) -> None:
    app = create_app(make_settings(db_url, tmp_path, login_max_failures=3, login_window_s=600))
    with TestClient(app) as c:
        c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "eve", "role": "viewer", "password": "long enough"},
        )
        for _ in range(3):
            r = c.post("/api/v1/auth/login", json={"username": "eve", "password": "guess123"})
            assert r.status_code == 401
        r = c.post("/api/v1/auth/login", json={"username": "eve", "password": "long enough"})
        assert r.status_code == 429
        assert 1 <= int(r.headers["retry-after"]) <= 600
        r = c.post("/api/v1/auth/login", json={"username": "nobody", "password": "x" * 9})
        assert r.status_code == 401  # other usernames are not locked out by eve's failures


@pytest.mark.parametrize("password", ["short", ""])
def test_weak_passwords_refused(client: TestClient, password: str) -> None:
    r = client.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": "bob", "role": "viewer", "password": password},
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "password"]
