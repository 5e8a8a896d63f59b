"""The XML a PTZ camera answers with (SOAP 1.2; element names from ONVIF's devicemgmt,
media and ptz WSDLs and onvif.xsd), written by hand for the simulated camera."""

from __future__ import annotations

from datetime import datetime
from xml.sax.saxutils import escape

from app.demo.onvif.head import HeadStatus, Ranges

ENV = "http://www.w3.org/2003/05/soap-envelope"
TT = "http://www.onvif.org/ver10/schema"
TDS = "http://www.onvif.org/ver10/device/wsdl"
TRT = "http://www.onvif.org/ver10/media/wsdl"
TPTZ = "http://www.onvif.org/ver20/ptz/wsdl"
TER = "http://www.onvif.org/ver10/error"
NAMESPACES = {"env": ENV, "tt": TT, "tds": TDS, "trt": TRT, "tptz": TPTZ, "ter": TER}

SPACES = "http://www.onvif.org/ver10/tptz"
PT_POSITION = f"{SPACES}/PanTiltSpaces/PositionGenericSpace"
ZOOM_POSITION = f"{SPACES}/ZoomSpaces/PositionGenericSpace"
PT_TRANSLATION = f"{SPACES}/PanTiltSpaces/TranslationGenericSpace"
ZOOM_TRANSLATION = f"{SPACES}/ZoomSpaces/TranslationGenericSpace"
PT_VELOCITY = f"{SPACES}/PanTiltSpaces/VelocityGenericSpace"
ZOOM_VELOCITY = f"{SPACES}/ZoomSpaces/VelocityGenericSpace"
PT_SPEED = f"{SPACES}/PanTiltSpaces/GenericSpeedSpace"
ZOOM_SPEED = f"{SPACES}/ZoomSpaces/ZoomGenericSpeedSpace"

PROFILE = "Profile_1"
PTZ_CONFIG = "PTZConfiguration_1"
NODE = "PTZNode_1"
DEVICE_PATH = "/onvif/device_service"
MEDIA_PATH = "/onvif/media_service"
PTZ_PATH = "/onvif/ptz_service"


def envelope(body: str) -> bytes:
    """A SOAP 1.2 envelope around `body`."""
    ns = " ".join(f'xmlns:{k}="{v}"' for k, v in NAMESPACES.items())
    return (
        f'<?xml version="1.0" encoding="UTF-8"?>\n<env:Envelope {ns}>'
        f"<env:Body>{body}</env:Body></env:Envelope>"
    ).encode()


def fault(code: str, subcodes: tuple[str, ...], reason: str) -> bytes:
    """A SOAP 1.2 Fault, e.g. fault("env:Sender", ("ter:NotAuthorized",), "...")."""
    sub = ""
    for s in reversed(subcodes):
        sub = f"<env:Subcode><env:Value>{s}</env:Value>{sub}</env:Subcode>"
    return envelope(
        f"<env:Fault><env:Code><env:Value>{code}</env:Value>{sub}</env:Code>"
        f'<env:Reason><env:Text xml:lang="en">{escape(reason)}</env:Text></env:Reason>'
        "</env:Fault>"
    )


def _f(x: float) -> str:
    return repr(float(x))


def _range(tag: str, lo: float, hi: float) -> str:
    return f"<tt:{tag}><tt:Min>{_f(lo)}</tt:Min><tt:Max>{_f(hi)}</tt:Max></tt:{tag}>"


def _space2(tag: str, uri: str, x: tuple[float, float], y: tuple[float, float]) -> str:
    ranges = _range("XRange", *x) + _range("YRange", *y)
    return f"<tt:{tag}><tt:URI>{uri}</tt:URI>{ranges}</tt:{tag}>"


def _space1(tag: str, uri: str, x: tuple[float, float]) -> str:
    return f"<tt:{tag}><tt:URI>{uri}</tt:URI>{_range('XRange', *x)}</tt:{tag}>"


def spaces(r: Ranges) -> str:
    """The content of a tt:PTZSpaces (SupportedPTZSpaces, or Spaces of the options)."""
    one = (-1.0, 1.0)
    return (
        _space2("AbsolutePanTiltPositionSpace", PT_POSITION, r.pan, r.tilt)
        + _space1("AbsoluteZoomPositionSpace", ZOOM_POSITION, r.zoom)
        + _space2("RelativePanTiltTranslationSpace", PT_TRANSLATION, one, one)
        + _space1("RelativeZoomTranslationSpace", ZOOM_TRANSLATION, one)
        + _space2("ContinuousPanTiltVelocitySpace", PT_VELOCITY, one, one)
        + _space1("ContinuousZoomVelocitySpace", ZOOM_VELOCITY, one)
        + _space1("PanTiltSpeedSpace", PT_SPEED, (0.0, 1.0))
        + _space1("ZoomSpeedSpace", ZOOM_SPEED, (0.0, 1.0))
    )


def _date_time(tag: str, t: datetime) -> str:
    return (
        f"<tt:{tag}><tt:Time><tt:Hour>{t.hour}</tt:Hour><tt:Minute>{t.minute}</tt:Minute>"
        f"<tt:Second>{t.second}</tt:Second></tt:Time><tt:Date><tt:Year>{t.year}</tt:Year>"
        f"<tt:Month>{t.month}</tt:Month><tt:Day>{t.day}</tt:Day></tt:Date></tt:{tag}>"
    )


def system_date_and_time(now: datetime) -> str:
    """tds:GetSystemDateAndTimeResponse (UTC, no daylight saving)."""
    return (
        "<tds:GetSystemDateAndTimeResponse><tds:SystemDateAndTime>"
        "<tt:DateTimeType>Manual</tt:DateTimeType><tt:DaylightSavings>false</tt:DaylightSavings>"
        "<tt:TimeZone><tt:TZ>UTC0</tt:TZ></tt:TimeZone>"
        f"{_date_time('UTCDateTime', now)}{_date_time('LocalDateTime', now)}"
        "</tds:SystemDateAndTime></tds:GetSystemDateAndTimeResponse>"
    )


def services(base: str) -> str:
    """tds:GetServicesResponse: device, media and PTZ services."""
    rows = [(TDS, DEVICE_PATH, 2, 40), (TRT, MEDIA_PATH, 2, 40), (TPTZ, PTZ_PATH, 2, 40)]
    return (
        "<tds:GetServicesResponse>"
        + "".join(
            f"<tds:Service><tds:Namespace>{ns}</tds:Namespace><tds:XAddr>{base}{path}"
            f"</tds:XAddr><tds:Version><tt:Major>{major}</tt:Major><tt:Minor>{minor}"
            "</tt:Minor></tds:Version></tds:Service>"
            for ns, path, major, minor in rows
        )
        + "</tds:GetServicesResponse>"
    )


def capabilities(base: str) -> str:
    """tds:GetCapabilitiesResponse: Device, Media and PTZ with their XAddrs."""
    return (
        "<tds:GetCapabilitiesResponse><tds:Capabilities>"
        f"<tt:Device><tt:XAddr>{base}{DEVICE_PATH}</tt:XAddr></tt:Device>"
        f"<tt:Media><tt:XAddr>{base}{MEDIA_PATH}</tt:XAddr><tt:StreamingCapabilities>"
        "<tt:RTPMulticast>false</tt:RTPMulticast><tt:RTP_TCP>true</tt:RTP_TCP>"
        "<tt:RTP_RTSP_TCP>true</tt:RTP_RTSP_TCP></tt:StreamingCapabilities></tt:Media>"
        f"<tt:PTZ><tt:XAddr>{base}{PTZ_PATH}</tt:XAddr></tt:PTZ>"
        "</tds:Capabilities></tds:GetCapabilitiesResponse>"
    )


def device_information(serial: str) -> str:
    """tds:GetDeviceInformationResponse of the simulated camera."""
    return (
        "<tds:GetDeviceInformationResponse><tds:Manufacturer>PitWatch</tds:Manufacturer>"
        "<tds:Model>Simulated PTZ</tds:Model><tds:FirmwareVersion>1.0</tds:FirmwareVersion>"
        f"<tds:SerialNumber>{escape(serial)}</tds:SerialNumber>"
        "<tds:HardwareId>sim-ptz</tds:HardwareId></tds:GetDeviceInformationResponse>"
    )


def ptz_configuration(tag: str, r: Ranges) -> str:
    """A tt:PTZConfiguration under the element `tag` (e.g. tptz:PTZConfiguration)."""
    return (
        f'<{tag} token="{PTZ_CONFIG}"><tt:Name>PTZ</tt:Name><tt:UseCount>1</tt:UseCount>'
        f"<tt:NodeToken>{NODE}</tt:NodeToken>"
        f"<tt:DefaultAbsolutePantTiltPositionSpace>{PT_POSITION}"
        "</tt:DefaultAbsolutePantTiltPositionSpace>"
        f"<tt:DefaultAbsoluteZoomPositionSpace>{ZOOM_POSITION}</tt:DefaultAbsoluteZoomPositionSpace>"
        f"<tt:DefaultRelativePanTiltTranslationSpace>{PT_TRANSLATION}"
        "</tt:DefaultRelativePanTiltTranslationSpace>"
        f"<tt:DefaultRelativeZoomTranslationSpace>{ZOOM_TRANSLATION}"
        "</tt:DefaultRelativeZoomTranslationSpace>"
        f"<tt:DefaultContinuousPanTiltVelocitySpace>{PT_VELOCITY}"
        "</tt:DefaultContinuousPanTiltVelocitySpace>"
        f"<tt:DefaultContinuousZoomVelocitySpace>{ZOOM_VELOCITY}"
        "</tt:DefaultContinuousZoomVelocitySpace>"
        f'<tt:DefaultPTZSpeed><tt:PanTilt x="1.0" y="1.0" space="{PT_SPEED}"/>'
        f'<tt:Zoom x="1.0" space="{ZOOM_SPEED}"/></tt:DefaultPTZSpeed>'
        "<tt:DefaultPTZTimeout>PT5S</tt:DefaultPTZTimeout>"
        f"<tt:PanTiltLimits><tt:Range><tt:URI>{PT_POSITION}</tt:URI>{_range('XRange', *r.pan)}"
        f"{_range('YRange', *r.tilt)}</tt:Range></tt:PanTiltLimits>"
        f"<tt:ZoomLimits><tt:Range><tt:URI>{ZOOM_POSITION}</tt:URI>{_range('XRange', *r.zoom)}"
        f"</tt:Range></tt:ZoomLimits></{tag}>"
    )


def profiles(r: Ranges) -> str:
    """trt:GetProfilesResponse: one fixed profile with a video source and the PTZ."""
    return (
        f'<trt:GetProfilesResponse><trt:Profiles token="{PROFILE}" fixed="true">'
        "<tt:Name>MainStream</tt:Name>"
        '<tt:VideoSourceConfiguration token="VideoSourceConfig_1"><tt:Name>VideoSource</tt:Name>'
        "<tt:UseCount>1</tt:UseCount><tt:SourceToken>VideoSource_1</tt:SourceToken>"
        '<tt:Bounds x="0" y="0" width="1920" height="1080"/></tt:VideoSourceConfiguration>'
        f"{ptz_configuration('tt:PTZConfiguration', r)}"
        "</trt:Profiles></trt:GetProfilesResponse>"
    )


def node(tag: str, r: Ranges) -> str:
    """A tt:PTZNode under the element `tag`."""
    return (
        f'<{tag} token="{NODE}" FixedHomePosition="false"><tt:Name>PTZ head</tt:Name>'
        f"<tt:SupportedPTZSpaces>{spaces(r)}</tt:SupportedPTZSpaces>"
        "<tt:MaximumNumberOfPresets>0</tt:MaximumNumberOfPresets>"
        f"<tt:HomeSupported>false</tt:HomeSupported></{tag}>"
    )


def configuration_options(r: Ranges) -> str:
    """tptz:GetConfigurationOptionsResponse."""
    return (
        "<tptz:GetConfigurationOptionsResponse><tptz:PTZConfigurationOptions>"
        f"<tt:Spaces>{spaces(r)}</tt:Spaces>"
        "<tt:PTZTimeout><tt:Min>PT1S</tt:Min><tt:Max>PT60S</tt:Max></tt:PTZTimeout>"
        "</tptz:PTZConfigurationOptions></tptz:GetConfigurationOptionsResponse>"
    )


def status(s: HeadStatus, utc: datetime) -> str:
    """tptz:GetStatusResponse: position in the generic spaces, move status, UTC time."""
    move = "MOVING" if s.moving else "IDLE"
    return (
        "<tptz:GetStatusResponse><tptz:PTZStatus><tt:Position>"
        f'<tt:PanTilt x="{_f(s.pan)}" y="{_f(s.tilt)}" space="{PT_POSITION}"/>'
        f'<tt:Zoom x="{_f(s.zoom)}" space="{ZOOM_POSITION}"/></tt:Position>'
        f"<tt:MoveStatus><tt:PanTilt>{move}</tt:PanTilt><tt:Zoom>{move}</tt:Zoom></tt:MoveStatus>"
        f"<tt:UtcTime>{utc.strftime('%Y-%m-%dT%H:%M:%S.%f')[:-3]}Z</tt:UtcTime>"
        "</tptz:PTZStatus></tptz:GetStatusResponse>"
    )
