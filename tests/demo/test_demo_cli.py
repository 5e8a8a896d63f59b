"""`pitwatch demo` end to end: the site is built through the API, both cameras post
frames and detections, the scripted crossing opens an alarm; a second run reuses the
site and Ctrl-C stops it cleanly; --reset starts over."""

from __future__ import annotations

import json
import re
import signal
import sqlite3
import time
from pathlib import Path

from tests.servers import demo_process, free_port


def _query(db: Path, sql: str) -> list[tuple]:  # type: ignore[type-arg]
    with sqlite3.connect(db) as c:
        return c.execute(sql).fetchall()


def test_demo_runs_the_site_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    data = tmp_path / "demo"
    port = free_port()
    p = demo_process(data, port, "--duration", "30", "--speed", "4", "--interval", "1")
    out, _ = p.communicate(timeout=180)
    assert p.returncode == 0, out
    assert f"open http://127.0.0.1:{port}/" in out
    password = re.search(r"sign in as supervisor / (\S+)", out).group(1)  # type: ignore[union-attr]
    db = data / "pitwatch-demo.db"
    assert _query(db, "select count(*) from mines") == [(3,)]
    per_cam = dict(_query(db, "select camera_id, count(*) from frames group by camera_id"))
    assert len(per_cam) == 2 and min(per_cam.values()) >= 15, per_cam
    kinds = {k for (k,) in _query(db, "select kind from alarms")}
    assert "cross_border" in kinds, kinds
    rel = dict(_query(db, "select relation, count(*) from detections group by relation"))
    assert rel.get("inside", 0) > 0 and rel.get("cross_border", 0) > 0, rel
    # the towers' PTZ was read over ONVIF: raw values in the frames, mapped to the presets
    assert "tower heads (ONVIF PTZ): http://127.0.0.1:" in out
    raws = [json.loads(r) for (r,) in _query(db, "select ptz_raw from frames")]
    assert raws and all(r["space"] == "onvif" and -1 <= r["pan"] <= 1 for r in raws), raws[:3]
    moving = dict(_query(db, "select moving, count(*) from frames group by moving"))
    assert moving.get(1, 0) > 0 and moving.get(0, 0) > 0, moving  # Tower B slews
    # the first still frame of each preset became its reference view
    refs = dict(_query(db, "select camera_id, count(*) from reference_views group by camera_id"))
    assert len(refs) == 2, refs
    # a second run reuses the site and the sign-in; Ctrl-C stops everything
    p = demo_process(data, port)
    lines = []
    deadline = time.monotonic() + 120
    assert p.stdout is not None
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        lines.append(line)
        if "Ctrl-C stops everything" in line:
            break
    time.sleep(3)
    p.send_signal(signal.SIGINT)
    rest, _ = p.communicate(timeout=30)
    out2 = "".join(lines) + rest
    assert p.returncode == 0, out2
    assert f"supervisor / {password}" in out2 and "stopping" in out2
    assert _query(db, "select count(*) from mines") == [(3,)]
    assert _query(db, "select count(*) from cameras") == [(2,)]
    # the first run's keys were revoked when the second started
    revoked = _query(db, "select count(*) from api_keys where revoked_at is not null")
    assert revoked == [(2,)]

    # --reset starts over: new sign-in, an empty alarm list
    p = demo_process(data, port, "--reset", "--duration", "1")
    out3, _ = p.communicate(timeout=180)
    assert p.returncode == 0, out3
    assert f"supervisor / {password}" not in out3
    assert _query(db, "select count(*) from alarms") == [(0,)]


def test_demo_says_when_its_port_is_taken(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        p = demo_process(tmp_path / "demo", s.getsockname()[1], "--duration", "1")
        out, _ = p.communicate(timeout=120)
    assert p.returncode == 2 and "is the port in use?" in out, out


def test_the_demo_catches_its_towers_drifting(tmp_path: Path) -> None:
    """`--drift` knocks the heads off after a few seconds; the demo's own camera checker
    (every 3 s here) measures it, sends camera.drifted and opens a camera_fault alarm."""
    data = tmp_path / "demo"
    p = demo_process(
        data,
        free_port(),
        *("--duration", "45", "--speed", "4", "--interval", "1"),
        *("--drift", "0.3,-0.2,0.1", "--drift-after", "8", "--check-every", "3"),
    )
    out, _ = p.communicate(timeout=240)
    assert p.returncode == 0, out
    db = data / "pitwatch-demo.db"
    tower_a = _query(db, "select id from cameras order by id")[0][0]
    checks = _query(
        db,
        "select pan_error_deg, tilt_error_deg, roll_error_deg from camera_checks "
        f"where camera_id = {tower_a} and pose_method = 'registration' and pose_ok "
        "order by checked_at",
    )
    assert len(checks) >= 3, checks
    last = checks[-1]
    assert abs(last[0] - 0.3) < 0.03 and abs(last[1] + 0.2) < 0.03, checks
    (err,) = _query(db, f"select pose_error_deg from cameras where id = {tower_a}")[0]
    assert err is not None and err > 0.25
    kinds = {k for (k,) in _query(db, f"select kind from alarms where camera_id = {tower_a}")}
    assert "camera_fault" in kinds
    # camera.drifted went out as a webhook message too (no endpoint: audit trail instead)
    trail = [a for (a,) in _query(db, "select action from audit_log")]
    assert "camera.drifted" in trail, trail[-5:]
