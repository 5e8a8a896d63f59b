"""The `pitwatch` command: a real server process, user and key creation, deployment files."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import yaml

from tests.conftest import ADMIN_KEY, ROOT, SHARED
from tests.servers import running_server


def _env(db_url: str, tmp_path: Path) -> dict[str, str]:
    """Environment of a PitWatch process on this database."""
    return {
        **os.environ,
        "PITWATCH_DATA_DIR": str(tmp_path / "data"),
        "PITWATCH_DATABASE_URL": db_url,
        "PITWATCH_BOOTSTRAP_ADMIN_KEY": ADMIN_KEY,
    }


def _cli(env: dict[str, str], *args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    """Run `pitwatch ARGS` as a separate process."""
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        env=env,
        cwd=ROOT,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture
def server(db_url: str, tmp_path: Path) -> Iterator[tuple[str, dict[str, str]]]:
    """A real `pitwatch serve` process on a free port."""
    env = _env(db_url, tmp_path)
    with running_server(env) as base:
        yield base, env


def test_serve_migrates_and_cli_creates_user_and_key(server: tuple[str, dict[str, str]]) -> None:
    base, env = server
    r = _cli(
        env,
        "create-user",
        "chen",
        "--role",
        "supervisor",
        "--password-stdin",
        stdin="a good long password\n",
    )
    assert r.returncode == 0, r.stderr
    r = _cli(env, "create-api-key", "detector-1", "--scopes", "ingest,read")
    assert r.returncode == 0, r.stderr
    key = r.stdout.strip()
    assert key.startswith("pwk_") and "not shown again" in r.stderr
    with httpx.Client(base_url=base) as c:
        assert c.get("/api/v1/mines", headers={"Authorization": f"Bearer {key}"}).status_code == 200
        login = c.post(
            "/api/v1/auth/login", json={"username": "chen", "password": "a good long password"}
        )
        assert login.status_code == 200 and login.json()["role"] == "supervisor"
        assert c.get("/api/v1/auth/me").json()["name"] == "chen"
        keys = c.get("/api/v1/api-keys", headers={"Authorization": f"Bearer {ADMIN_KEY}"}).json()
        assert keys["items"][0]["scopes"] == ["ingest", "read"]
        assert key not in str(keys)
        assert c.get("/").status_code in (200, 307)
        assert "PitWatch" in c.get("/static/index.html").text
    bad = _cli(env, "create-api-key", "x", "--scopes", "everything")
    assert bad.returncode == 2 and "scopes" in bad.stderr
    dup = _cli(env, "create-user", "chen", "--role", "viewer", "--password", "another password")
    assert dup.returncode == 2 and "exists" in dup.stderr


def test_compose_file_runs_postgres_and_app() -> None:
    spec = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    db, api = spec["services"]["db"], spec["services"]["api"]
    assert db["image"].startswith("postgres")
    assert "@db:5432/" in api["environment"]["PITWATCH_DATABASE_URL"]
    assert "PITWATCH_BOOTSTRAP_ADMIN_KEY" in api["environment"]
    assert any(v.endswith(":/data") for v in api["volumes"])
    assert api["depends_on"]["db"]["condition"] == "service_healthy"
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "pip install" in dockerfile and 'CMD ["pitwatch", "serve"]' in dockerfile


def test_docker_compose_config_when_docker_exists() -> None:
    docker = shutil.which("docker")
    if not docker or subprocess.run([docker, "compose", "version"], capture_output=True).returncode:
        pytest.skip("no docker client with the compose plugin on this machine")
    r = subprocess.run(
        [docker, "compose", "-f", str(ROOT / "docker-compose.yml"), "config"],
        capture_output=True,
        text=True,
        env={**os.environ, "POSTGRES_PASSWORD": "x"},
    )
    assert r.returncode == 0, r.stderr


def test_cli_calibrate_intrinsics_writes_json_and_report(tmp_path: Path) -> None:
    """`pitwatch calibrate-intrinsics` on real images: a JSON result, a PNG, a progress bar."""
    images = sorted((SHARED / "calibration" / "circles-asym-4x11").glob("left*.jpg"))
    out, rep = tmp_path / "result.json", tmp_path / "report.png"
    args = ["--pattern", "acircles", "--size", "4x11", "--spacing-mm", "20", "--zoom", "2"]
    r = _cli(
        dict(os.environ),
        "calibrate-intrinsics",
        *map(str, images),
        *args,
        "--out",
        str(out),
        "--report",
        str(rep),
    )
    assert r.returncode == 0, r.stderr
    body = json.loads(out.read_text())
    assert len(body["result"]["views"]) == 25 and body["stop"]["zoom"] == 2.0
    assert abs(body["stop"]["fx"] - 527.5) / 527.5 < 0.01
    assert rep.read_bytes()[:4] == b"\x89PNG"
    assert "25/25" in r.stderr and "25 views used" in r.stderr
    bad = _cli(dict(os.environ), "calibrate-intrinsics", str(tmp_path / "nope.jpg"), *args)
    assert bad.returncode == 2 and "no such file" in bad.stderr
