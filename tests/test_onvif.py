"""The ONVIF PTZ client (onvif-zeep-async) against the simulated camera on loopback, and the
camera's WS-Security checked with hand-built requests (digests computed here with hashlib)."""

from __future__ import annotations

import base64
import hashlib
import os
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta

import httpx
import pytest

from app.demo.onvif import OnvifServer, Ranges, SimulatedHead
from app.detect.onvif_ptz import OnvifError, OnvifPtz

USER, PASSWORD = "operator", "s3cret-pw"
ENV = "http://www.w3.org/2003/05/soap-envelope"
TT = "http://www.onvif.org/ver10/schema"
WSSE = "http://docs.oasis-open.org/wss/2004/01/oasis-200401-wss-wssecurity-secext-1.0.xsd"
WSU = "http://docs.oasis-open.org/wss/2004/01/oasis-200401-wss-wssecurity-utility-1.0.xsd"
PROFILE = "http://docs.oasis-open.org/wss/2004/01/oasis-200401-wss-username-token-profile-1.0"
GET_STATUS = (
    '<tptz:GetStatus xmlns:tptz="http://www.onvif.org/ver20/ptz/wsdl">'
    "<tptz:ProfileToken>Profile_1</tptz:ProfileToken></tptz:GetStatus>"
)


@contextmanager
def camera(head: SimulatedHead, **kw: object) -> Iterator[tuple[OnvifServer, OnvifPtz]]:
    """A running simulated camera and a client connected to it."""
    with OnvifServer(head, USER, PASSWORD, **kw) as srv:  # type: ignore[arg-type]
        cam = OnvifPtz.connect(srv.url, USER, PASSWORD)
        try:
            yield srv, cam
        finally:
            cam.close()


def _until_idle(cam: OnvifPtz, limit_s: float = 5.0) -> float:
    """Poll GetStatus until IDLE; returns when (monotonic)."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if not cam.status().moving:
            return time.monotonic()
        time.sleep(0.02)
    raise AssertionError("the head never stopped")


def _token(created: str, nonce: bytes, password: str = PASSWORD, user: str = USER) -> str:
    digest = base64.b64encode(
        hashlib.sha1(nonce + created.encode() + password.encode()).digest()
    ).decode()
    return (
        f'<wsse:Security xmlns:wsse="{WSSE}" xmlns:wsu="{WSU}"><wsse:UsernameToken>'
        f"<wsse:Username>{user}</wsse:Username>"
        f'<wsse:Password Type="{PROFILE}#PasswordDigest">{digest}</wsse:Password>'
        f"<wsse:Nonce>{base64.b64encode(nonce).decode()}</wsse:Nonce>"
        f"<wsu:Created>{created}</wsu:Created></wsse:UsernameToken></wsse:Security>"
    )


def _soap(body: str, header: str = "") -> bytes:
    return (
        f'<s:Envelope xmlns:s="{ENV}"><s:Header>{header}</s:Header>'
        f"<s:Body>{body}</s:Body></s:Envelope>"
    ).encode()


def _now(offset_s: float = 0.0) -> str:
    return (datetime.now(UTC) + timedelta(seconds=offset_s)).strftime("%Y-%m-%dT%H:%M:%SZ")


def _post(srv: OnvifServer, data: bytes) -> httpx.Response:
    return httpx.post(
        f"{srv.url}/onvif/ptz_service",
        content=data,
        headers={"Content-Type": "application/soap+xml; charset=utf-8"},
        timeout=5,
    )


def _subcode(r: httpx.Response) -> str | None:
    return ET.fromstring(r.content).findtext(f".//{{{ENV}}}Subcode/{{{ENV}}}Value")


def test_head_slews_at_its_speed() -> None:
    """Default speed: 90° of pan (0.5 units at 180°/unit) in 3 s, linear in between."""
    t = [100.0]
    head = SimulatedHead(pan=-0.25, clock=lambda: t[0])
    head.absolute_move(0.25, None)
    assert head.status(100.0) == (-0.25, 0.0, 0.0, True)
    mid = head.status(101.5)
    assert mid.moving and mid.pan == pytest.approx(0.0, abs=1e-12)
    assert head.status(102.99).moving and not head.status(103.0).moving
    assert head.status(103.0).pan == 0.25 and head.status(200.0).pan == 0.25


def test_status_reports_the_position_and_idle() -> None:
    with camera(SimulatedHead(0.25, -0.4, 0.3)) as (_, cam):
        st = cam.status()
    assert (st.pan, st.tilt, st.zoom, st.moving) == (0.25, -0.4, 0.3, False)
    assert st.utc_time is not None and abs(st.utc_time - datetime.now(UTC)) < timedelta(seconds=5)


def test_absolute_move_is_moving_then_idle_at_the_target() -> None:
    head = SimulatedHead(0.25, -0.4, 0.3, speed=(0.5, 0.5, 0.5))
    with camera(head) as (_, cam):
        t0 = time.monotonic()
        cam.absolute_move(0.55, -0.2, 0.4)
        st = cam.status()
        t1 = time.monotonic()
        assert st.moving and 0.25 < st.pan < 0.55 and -0.4 < st.tilt < -0.2
        # 0.5 units/s: the pan has moved 0.5 × the time since the move, at most
        assert st.pan - 0.25 <= 0.5 * (t1 - t0) + 1e-9
        idle_at = _until_idle(cam)
        end = cam.status()
    # 0.3 units of pan at 0.5 units/s take 0.6 s
    assert idle_at - t0 >= 0.6 - 0.05
    assert (end.pan, end.tilt, end.zoom, end.moving) == (0.55, -0.2, 0.4, False)


def test_continuous_move_runs_until_stop_and_until_its_timeout() -> None:
    head = SimulatedHead(0.0, 0.0, 0.0, speed=(0.5, 0.5, 0.5))
    with camera(head) as (_, cam):
        t0 = time.monotonic()
        cam.continuous_move(0.5, 0.0, 0.0)  # 0.25 units/s
        time.sleep(0.4)
        assert cam.status().moving
        cam.stop()
        t1 = time.monotonic()
        st = cam.status()
        assert not st.moving and 0.25 * 0.4 - 0.01 <= st.pan <= 0.25 * (t1 - t0) + 0.01
        time.sleep(0.2)
        assert cam.status().pan == st.pan  # stopped means stopped
        cam.continuous_move(-1.0, 0.0, 0.0, timeout_s=0.3)  # 0.5 units/s for 0.3 s
        _until_idle(cam)
        assert cam.status().pan == pytest.approx(st.pan - 0.15, abs=1e-9)


def test_wrong_password_is_an_authorisation_error() -> None:
    with OnvifServer(SimulatedHead(), USER, PASSWORD) as srv:
        with pytest.raises(OnvifError, match="not authorised"):
            OnvifPtz.connect(srv.url, USER, "wrong")
        with pytest.raises(OnvifError, match="not authorised"):
            OnvifPtz.connect(srv.url, "nobody", PASSWORD)


def test_unreachable_camera_is_a_clear_error() -> None:
    with OnvifServer(SimulatedHead(), USER, PASSWORD) as srv:
        url = srv.url
    with pytest.raises(OnvifError, match="cannot reach"):
        OnvifPtz.connect(url, USER, PASSWORD, timeout_s=2)


def test_password_digest_checked_by_an_independent_computation() -> None:
    with OnvifServer(SimulatedHead(0.1, 0.2, 0.5), USER, PASSWORD) as srv:
        ok = _post(srv, _soap(GET_STATUS, _token(_now(), os.urandom(16))))
        assert ok.status_code == 200, ok.text
        pt = ET.fromstring(ok.content).find(f".//{{{TT}}}Position/{{{TT}}}PanTilt")
        assert pt is not None and (float(pt.get("x", "")), float(pt.get("y", ""))) == (0.1, 0.2)
        wrong = _post(srv, _soap(GET_STATUS, _token(_now(), os.urandom(16), "Secret-pw")))
        assert wrong.status_code == 400 and _subcode(wrong) == "ter:NotAuthorized"
        assert "Fault" in wrong.text and "env:Sender" in wrong.text
        missing = _post(srv, _soap(GET_STATUS))
        assert missing.status_code == 400 and _subcode(missing) == "ter:NotAuthorized"
        text = (
            f'<wsse:Security xmlns:wsse="{WSSE}"><wsse:UsernameToken>'
            f"<wsse:Username>{USER}</wsse:Username><wsse:Password "
            f'Type="{PROFILE}#PasswordText">{PASSWORD}</wsse:Password>'
            "</wsse:UsernameToken></wsse:Security>"
        )
        assert _post(srv, _soap(GET_STATUS, text)).status_code == 200
        date = '<GetSystemDateAndTime xmlns="http://www.onvif.org/ver10/device/wsdl"/>'
        assert _post(srv, _soap(date)).status_code == 200  # the one call without credentials


def test_replays_are_refused() -> None:
    with OnvifServer(SimulatedHead(), USER, PASSWORD) as srv:
        old = _post(srv, _soap(GET_STATUS, _token(_now(-600), os.urandom(16))))
        assert old.status_code == 400 and _subcode(old) == "ter:NotAuthorized"
        assert "off the device clock" in old.text
        ahead = _post(srv, _soap(GET_STATUS, _token(_now(+600), os.urandom(16))))
        assert ahead.status_code == 400
        assert _post(srv, _soap(GET_STATUS, _token(_now(-240), os.urandom(16)))).status_code == 200
        same = _soap(GET_STATUS, _token(_now(), os.urandom(16)))
        assert _post(srv, same).status_code == 200
        again = _post(srv, same)  # the same nonce a second time
        assert again.status_code == 400 and "nonce" in again.text


def test_camera_clock_off_by_an_hour_still_authenticates_the_client() -> None:
    """The client reads the camera's clock first (GetSystemDateAndTime) and dates its tokens
    by it; a token dated by the real clock is then an hour off and refused."""
    with camera(SimulatedHead(0.3), clock_offset_s=3600) as (srv, cam):
        assert cam.status().pan == 0.3
        r = _post(srv, _soap(GET_STATUS, _token(_now(), os.urandom(16))))
        assert r.status_code == 400 and _subcode(r) == "ter:NotAuthorized"
        assert _post(srv, _soap(GET_STATUS, _token(_now(3600), os.urandom(16)))).status_code == 200


def test_dtds_big_bodies_and_unknown_operations_are_refused() -> None:
    with OnvifServer(SimulatedHead(), USER, PASSWORD) as srv:
        bomb = (
            b'<?xml version="1.0"?><!DOCTYPE s [<!ENTITY a "aaaaaaaaaa">'
            b'<!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">]>' + _soap("<x>&b;</x>")
        )
        r = _post(srv, bomb)
        assert r.status_code == 400 and _subcode(r) == "ter:WellFormed"
        assert "aaaaaaaaaa" not in r.text
        # the same in UTF-16: a byte search would not see it, the parser does
        wide = bomb.replace(b'version="1.0"', b'version="1.0" encoding="UTF-16"').decode()
        r = _post(srv, wide.encode("utf-16"))
        assert r.status_code == 400 and "DTD" in r.text, r.text
        big = _soap(GET_STATUS + " " * (64 * 1024), _token(_now(), os.urandom(16)))
        assert _post(srv, big).status_code == 413
        reboot = '<SystemReboot xmlns="http://www.onvif.org/ver10/device/wsdl"/>'
        r = _post(srv, _soap(reboot, _token(_now(), os.urandom(16))))
        assert r.status_code == 500 and _subcode(r) == "ter:ActionNotSupported"
        assert _post(srv, b"<not xml").status_code == 400


def test_reversed_tilt_reports_and_accepts_the_negated_tilt() -> None:
    head = SimulatedHead(0.1, 0.3, 0.0, speed=(2.0, 2.0, 2.0), reversed_tilt=True)
    with camera(head) as (_, cam):
        assert cam.status().tilt == -0.3 and head.physical().tilt == 0.3
        cam.absolute_move(0.1, 0.2, 0.0)
        _until_idle(cam)
        assert cam.status().tilt == 0.2
        assert head.physical().tilt == -0.2


def test_declared_spaces_are_the_configured_ranges() -> None:
    ranges = Ranges(pan=(-1.0, 1.0), tilt=(-0.5, 1.0), zoom=(0.0, 1.0))
    with camera(SimulatedHead(ranges=ranges), ranges=ranges) as (_, cam):
        sp = cam.spaces()
        with pytest.raises(OnvifError, match="outside"):
            cam.absolute_move(0.0, -0.75, 0.0)  # below the declared tilt range
    assert (sp.pan_range, sp.tilt_range, sp.zoom_range) == ((-1, 1), (-0.5, 1), (0, 1))
    assert sp.pan_tilt_space.endswith("/PanTiltSpaces/PositionGenericSpace")
    assert sp.zoom_space.endswith("/ZoomSpaces/PositionGenericSpace")


def test_detect_cli_takes_the_onvif_password_only_from_the_environment(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from app.cli import main

    monkeypatch.setenv("PITWATCH_API_KEY", "k")
    monkeypatch.delenv("CAM_PW", raising=False)
    argv = ["detect", "x.mp4", "--camera-id", "1", "--onvif", "http://127.0.0.1:9"]
    assert main([*argv, "--onvif-password-env", "CAM_PW"]) == 2
    assert "$CAM_PW" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # there is no option to give it on the command line
        main([*argv, "--onvif-password", "pw"])
    monkeypatch.setenv("CAM_PW", "pw")
    assert main([*argv, "--onvif-password-env", "CAM_PW", "--ptz", "1,2,3"]) == 2
    assert "--ptz" in capsys.readouterr().err
