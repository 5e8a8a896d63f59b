"""The operations of the simulated ONVIF camera: request element -> answer body, or a
SOAP fault (names and fault subcodes as in ONVIF's PTZ and core specifications)."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from typing import TYPE_CHECKING

from app.demo.onvif import answers as ans

if TYPE_CHECKING:
    from app.demo.onvif.server import OnvifServer

_DURATION = re.compile(r"^P(?:(\d+)D)?(?:T(?:(\d+)H)?(?:(\d+)M)?(?:(\d+(?:\.\d+)?)S)?)?$")


class SoapFaultError(Exception):
    """A SOAP fault to answer with (HTTP 400 for env:Sender, 500 otherwise)."""

    def __init__(self, code: str, subcodes: tuple[str, ...], reason: str) -> None:
        super().__init__(reason)
        self.code, self.subcodes, self.reason = code, subcodes, reason

    def http_status(self) -> int:
        """The HTTP status of the fault (SOAP 1.2 HTTP binding)."""
        return 400 if self.code in ("env:Sender", "env:VersionMismatch") else 500


def sender(subcode: str, reason: str) -> SoapFaultError:
    """An env:Sender fault with one subcode."""
    return SoapFaultError("env:Sender", (subcode,), reason)


def _bad(*subcodes: str, reason: str) -> SoapFaultError:
    return SoapFaultError("env:Sender", ("ter:InvalidArgVal", *subcodes), reason)


def local_name(el: ET.Element) -> str:
    """An element's tag without its namespace."""
    return el.tag.rsplit("}", 1)[-1]


def _child(el: ET.Element | None, name: str) -> ET.Element | None:
    """The first child called `name` (any namespace)."""
    if el is None:
        return None
    return next((c for c in el if local_name(c) == name), None)


def _text(el: ET.Element | None, name: str) -> str | None:
    c = _child(el, name)
    return None if c is None else (c.text or "").strip()


def _num(el: ET.Element | None, attr: str) -> float | None:
    if el is None or el.get(attr) is None:
        return None
    try:
        return float(el.get(attr, ""))
    except ValueError as exc:
        raise _bad(reason=f"{attr} is not a number") from exc


def _duration(text: str | None) -> float | None:
    if text is None:
        return None
    m = _DURATION.match(text)
    if not m:
        raise _bad("ter:TimeoutNotSupported", reason=f"unreadable duration {text!r}")
    d, h, mi, s = (float(g) if g else 0.0 for g in m.groups())
    return ((d * 24 + h) * 60 + mi) * 60 + s


Handler = Callable[["OnvifServer", ET.Element, str], str]


def _profile(op: ET.Element) -> None:
    if _text(op, "ProfileToken") != ans.PROFILE:
        raise _bad("ter:NoProfile", reason="no such profile")


def _space(el: ET.Element | None, *allowed: str) -> None:
    if el is not None and el.get("space") not in (None, *allowed):
        raise _bad("ter:SpaceNotSupported", reason=f"space {el.get('space')} is not supported")


def _get_status(s: OnvifServer, op: ET.Element, base: str) -> str:
    _profile(op)
    return ans.status(s.head.status(), s.now())


def _absolute_move(s: OnvifServer, op: ET.Element, base: str) -> str:
    _profile(op)
    pos = _child(op, "Position")
    pt, z = _child(pos, "PanTilt"), _child(pos, "Zoom")
    _space(pt, ans.PT_POSITION)
    _space(z, ans.ZOOM_POSITION)
    speed = _child(op, "Speed")
    spt, sz = _child(speed, "PanTilt"), _child(speed, "Zoom")
    try:
        s.head.absolute_move(
            _num(pt, "x"),
            _num(pt, "y"),
            _num(z, "x"),
            speed=(_num(spt, "x"), _num(spt, "y"), _num(sz, "x")),
        )
    except ValueError as exc:
        raise _bad("ter:InvalidPosition", reason=str(exc)) from exc
    return "<tptz:AbsoluteMoveResponse/>"


def _continuous_move(s: OnvifServer, op: ET.Element, base: str) -> str:
    _profile(op)
    vel = _child(op, "Velocity")
    pt, z = _child(vel, "PanTilt"), _child(vel, "Zoom")
    _space(pt, ans.PT_VELOCITY)
    _space(z, ans.ZOOM_VELOCITY)
    try:
        s.head.continuous_move(
            None if pt is None else _num(pt, "x") or 0.0,
            None if pt is None else _num(pt, "y") or 0.0,
            None if z is None else _num(z, "x") or 0.0,
            timeout_s=_duration(_text(op, "Timeout")),
        )
    except ValueError as exc:
        raise _bad("ter:InvalidSpeed", reason=str(exc)) from exc
    return "<tptz:ContinuousMoveResponse/>"


def _stop(s: OnvifServer, op: ET.Element, base: str) -> str:
    _profile(op)
    pt, z = _text(op, "PanTilt"), _text(op, "Zoom")
    s.head.stop(pan_tilt=pt in (None, "true", "1"), zoom=z in (None, "true", "1"))
    return "<tptz:StopResponse/>"


def _configuration(s: OnvifServer, op: ET.Element, base: str) -> str:
    if _text(op, "PTZConfigurationToken") != ans.PTZ_CONFIG:
        raise _bad("ter:NoConfig", reason="no such PTZ configuration")
    body = ans.ptz_configuration("tptz:PTZConfiguration", s.ranges)
    return f"<tptz:GetConfigurationResponse>{body}</tptz:GetConfigurationResponse>"


def _options(s: OnvifServer, op: ET.Element, base: str) -> str:
    if _text(op, "ConfigurationToken") != ans.PTZ_CONFIG:
        raise _bad("ter:NoConfig", reason="no such PTZ configuration")
    return ans.configuration_options(s.ranges)


def _get_node(s: OnvifServer, op: ET.Element, base: str) -> str:
    if _text(op, "NodeToken") != ans.NODE:
        raise _bad("ter:NoEntity", reason="no such PTZ node")
    return f"<tptz:GetNodeResponse>{ans.node('tptz:PTZNode', s.ranges)}</tptz:GetNodeResponse>"


OPERATIONS: dict[tuple[str, str], Handler] = {
    (ans.TDS, "GetSystemDateAndTime"): lambda s, op, b: ans.system_date_and_time(s.now()),
    (ans.TDS, "GetServices"): lambda s, op, b: ans.services(b),
    (ans.TDS, "GetCapabilities"): lambda s, op, b: ans.capabilities(b),
    (ans.TDS, "GetDeviceInformation"): lambda s, op, b: ans.device_information(f"SIM-{s.port}"),
    (ans.TRT, "GetProfiles"): lambda s, op, b: ans.profiles(s.ranges),
    (ans.TPTZ, "GetNodes"): lambda s, op, b: (
        f"<tptz:GetNodesResponse>{ans.node('tptz:PTZNode', s.ranges)}</tptz:GetNodesResponse>"
    ),
    (ans.TPTZ, "GetNode"): _get_node,
    (ans.TPTZ, "GetConfigurations"): lambda s, op, b: (
        "<tptz:GetConfigurationsResponse>"
        f"{ans.ptz_configuration('tptz:PTZConfiguration', s.ranges)}"
        "</tptz:GetConfigurationsResponse>"
    ),
    (ans.TPTZ, "GetConfiguration"): _configuration,
    (ans.TPTZ, "GetConfigurationOptions"): _options,
    (ans.TPTZ, "GetStatus"): _get_status,
    (ans.TPTZ, "AbsoluteMove"): _absolute_move,
    (ans.TPTZ, "ContinuousMove"): _continuous_move,
    (ans.TPTZ, "Stop"): _stop,
}
NO_AUTH = {(ans.TDS, "GetSystemDateAndTime")}
