"""The detector side of "look there" against a real server and a simulated ONVIF head: a
move clicked on the server reaches the head as AbsoluteMove through the calibration's PTZ
mapping, the result comes back with the head's reading after it stopped; the patrol runs,
is held by the move and resumes after `resume_after_s`; a patrol edit reaches the running
detector without moving the head mid-dwell."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.demo.onvif import OnvifServer, SimulatedHead
from app.detect.control import Channel, Controller, Patrol
from app.detect.onvif_ptz import OnvifError, OnvifPtz, import_onvif
from app.detect.run import OnvifHead
from tests.conftest import ADMIN
from tests.ingest_helpers import SPOTS, make_site
from tests.servers import running_server, server_env


def _until(what: Any, timeout_s: float = 20.0) -> Any:
    """Poll until `what()` is truthy."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = what()
        if got:
            return got
        time.sleep(0.1)
    raise AssertionError("timed out")


def test_patrol_stops_and_holds() -> None:
    """The patrol's clock: stops in order with their dwell, held by a move, wrapping."""
    p = Patrol()
    stops = [{"name": n, "dwell_s": d} for n, d in (("a", 10), ("b", 5))]
    p.load({"presets": stops, "enabled": True, "resume_after_s": 60}, now=100.0)
    assert p.due(100.0)["name"] == "a" and p.due(105.0) is None
    assert p.due(110.0)["name"] == "b" and p.due(115.0)["name"] == "a"
    p.hold_until = p.next_at = 200.0
    assert p.due(199.0) is None and p.wait(150.0) == 50.0
    assert p.due(200.0)["name"] == "b"
    p.load({"presets": stops, "enabled": False}, now=0.0)
    assert p.due(1e9) is None


def test_look_there_moves_the_onvif_head(tmp_path: Path) -> None:
    try:
        import_onvif()
    except OnvifError:
        pytest.skip("the onvif extra is not installed: pip install -e '.[onvif]'")
    head = SimulatedHead(0.0, 0.5, 0.0, speed=(4.0, 4.0, 4.0))
    env = server_env(f"sqlite:///{tmp_path / 'c.db'}", tmp_path)
    with (
        running_server(env) as base,
        httpx.Client(base_url=base, timeout=60, headers=ADMIN) as c,
        OnvifServer(head, "admin", "pw") as srv,
    ):
        site = make_site(c)  # type: ignore[arg-type]
        cid = site.camera_id
        key = c.post("/api/v1/api-keys", json={"name": "d", "scopes": ["ingest"]}).json()["key"]
        patrol = {
            "presets": [
                {"name": "a", "pan": 270.0, "tilt": -8.0, "zoom": 1.0, "dwell_s": 30},
                {"name": "b", "pan": 260.0, "tilt": -6.0, "zoom": 2.0, "dwell_s": 30},
            ],
            "resume_after_s": 2,
        }
        assert c.put(f"/api/v1/cameras/{cid}/patrol", json=patrol).status_code == 200
        cam = OnvifPtz.connect(srv.url, "admin", "pw")
        ctl = Controller(Channel(base, key, cid), OnvifHead(cam), log=print)
        ctl.start()
        try:
            # the patrol's first stop: pan 270° is -0.5, tilt -8° is 1 - 8/45 on the default
            _until(lambda: abs(head.status().pan + 0.5) < 1e-6 and not head.status().moving)
            assert head.status().tilt == pytest.approx(1 - 2 * 8 / 90)
            lon, lat = SPOTS["far"]
            r = c.post(
                "/api/v1/cameras/look",
                json={"camera_id": cid, "longitude": lon, "latitude": lat, "field_width_m": 60},
            )
            assert r.status_code == 202, r.text
            cmd = r.json()["command"]

            def done() -> dict[str, Any] | None:
                items = c.get(f"/api/v1/cameras/{cid}/commands").json()["items"]
                mine = [i for i in items if i["id"] == cmd["id"] and i["status"] == "done"]
                return mine[0] if mine else None

            try:
                got = _until(done)
            except AssertionError:
                raise AssertionError(c.get(f"/api/v1/cameras/{cid}/commands").json()) from None
            # the result is the head's reading once it stopped: the command's ONVIF values
            assert got["result"]["space"] == "onvif" and got["result"]["moving"] is False
            st = head.status()
            for axis in ("pan", "tilt", "zoom"):
                assert getattr(st, axis) == pytest.approx(cmd["raw"][axis], abs=1e-6), axis
                assert got["result"][axis] == pytest.approx(cmd["raw"][axis], abs=1e-6), axis
            assert ctl.moved.is_set()  # the detect loop posts the next settled frame
            # after resume_after_s (2 s) the patrol goes on: to stop b (pan 260° = -100°)
            _until(lambda: abs(head.status().pan - (-100 / 180)) < 1e-6, timeout_s=15)
            # an edit reaches the running detector; the head stays at its stop (mid-dwell)
            time.sleep(2.1)  # one patrol change per 2 s per camera
            edit = {
                **patrol,
                "presets": [{**p, "name": p["name"] + "2"} for p in patrol["presets"]],
            }
            assert c.put(f"/api/v1/cameras/{cid}/patrol", json=edit).status_code == 200
            _until(lambda: ctl.patrol.presets and ctl.patrol.presets[0]["name"] == "a2")
            assert abs(head.status().pan - (-100 / 180)) < 1e-6
        finally:
            ctl.stop()
            cam.close()
