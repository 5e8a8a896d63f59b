"""Property-based fuzzing of the whole API from its OpenAPI schema: never a 500."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from app.config import Settings
from app.db.migrate import upgrade
from app.main import create_app
from tests.conftest import ADMIN, ADMIN_KEY, DEMS

_DIR = Path(os.environ.get("PITWATCH_FUZZ_DIR", "/tmp/pitwatch-fuzz")) / str(os.getpid())
_DIR.mkdir(parents=True, exist_ok=True)
_URL = f"sqlite:///{_DIR / 'fuzz.db'}"
upgrade(_URL)
APP = create_app(Settings(data_dir=_DIR, database_url=_URL, bootstrap_admin_key=ADMIN_KEY))
# the event stream and the live video never end by design, and the command long-poll holds
# up to 30 s (longer than the fuzzer's read timeout); their auth is checked in test_auth and
# their content in test_events, test_live and test_look_there
schema = (
    schemathesis.openapi.from_asgi("/openapi.json", APP)
    .exclude(path="/api/v1/events")
    .exclude(path_regex=r"/live\.mjpeg$")
    .exclude(path_regex=r"/commands/next$")
)
MAX_EXAMPLES = int(os.environ.get("PITWATCH_FUZZ_EXAMPLES", "25"))


@pytest.fixture(scope="module", autouse=True)
def _seed() -> None:
    """Give the fuzzer real rows to hit (ids 1 exist) besides missing ones."""
    from fastapi.testclient import TestClient

    with TestClient(APP) as c, open(DEMS / "small_30m_utm17s.tif", "rb") as f:
        c.post("/api/v1/dems", headers=ADMIN, data={"name": "d"}, files={"file": ("d.tif", f)})
        sq = [[-78.30, -9.64], [-78.295, -9.64], [-78.295, -9.635], [-78.30, -9.64]]
        c.post(
            "/api/v1/mines",
            headers=ADMIN,
            json={
                "name": "m",
                "licence_no": "F1",
                "licensed_area": {"type": "Polygon", "coordinates": [sq]},
            },
        )
        c.post(
            "/api/v1/cameras",
            headers=ADMIN,
            json={
                "name": "c",
                "latitude": -9.6365,
                "longitude": -78.2995,
                "mast_height_m": 20,
                "image_width": 640,
                "image_height": 480,
                "dem_id": 1,
                "mine_ids": [1],
            },
        )
        c.post(
            "/api/v1/cameras/1/calibrations",
            headers=ADMIN,
            json={
                "intrinsics": {
                    "model": "linear_zoom",
                    "fx1": 600,
                    "fy1": 600,
                    "cx": 319.5,
                    "cy": 239.5,
                },
                "mount": {"tilt_offset_deg": -10},
            },
        )


@schema.parametrize()
@settings(
    max_examples=MAX_EXAMPLES,
    deadline=None,
    derandomize=True,
    suppress_health_check=list(HealthCheck),
)
def test_no_server_errors(case: schemathesis.Case) -> None:
    if case.path == "/api/v1/auth/login":
        case.headers = {}
    else:
        case.headers = {**(case.headers or {}), **ADMIN}
    case.call_and_validate(checks=[not_a_server_error])
