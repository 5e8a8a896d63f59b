"""The demo's tower heads: each simulated camera's PTZ head is served over ONVIF on
loopback (app/demo/onvif), the simulator moves it to its presets with AbsoluteMove and reads its
position and MoveStatus with GetStatus before every frame, through the same client as
`pitwatch detect --onvif` (the optional `onvif` extra; without it the head is read
directly and the demo says so)."""

from __future__ import annotations

import secrets
from dataclasses import dataclass, field
from typing import Any

from app.demo.onvif.head import SimulatedHead
from app.demo.onvif.server import OnvifServer
from app.demo.scenario import CameraSpec, Preset
from app.geo.ptz_mapping import PtzMapping

# the demo calibrations' mapping: the ONVIF generic spaces, pan -180..180°, tilt -90..0°,
# zoom 1..30× (stored with each demo camera's calibration version)
MAPPING = PtzMapping()
USER = "demo"
SPEED = (1.0, 1.0, 1.0)  # the whole -1..1 range in two seconds


@dataclass
class Tower:
    """One simulated head, its ONVIF endpoint and the client reading it."""

    spec: CameraSpec
    head: SimulatedHead
    server: OnvifServer
    client: Any | None  # app.detect.onvif_ptz.OnvifPtz, or None without the extra
    target: Preset | None = field(default=None)

    def point(self, p: Preset) -> None:
        """Send the head to a preset (once per preset change)."""
        if self.target == p:
            return
        self.target = p
        raw = MAPPING.to_raw(p.pan, p.tilt, p.zoom)
        if self.client is not None:
            self.client.absolute_move(*raw)
        else:
            self.head.absolute_move(*raw)

    def read(self) -> dict[str, Any]:
        """The head's reported PTZ as the frame's ptz: ONVIF values and whether it moves."""
        if self.client is not None:
            st = self.client.status()
            return {
                "pan": st.pan,
                "tilt": st.tilt,
                "zoom": st.zoom,
                "space": "onvif",
                "moving": st.moving,
            }
        h = self.head.status()
        return {"pan": h.pan, "tilt": h.tilt, "zoom": h.zoom, "space": "onvif", "moving": h.moving}

    def close(self) -> None:
        """Stop the client and the endpoint."""
        if self.client is not None:
            self.client.close()
        self.server.stop()


def start_towers(specs: tuple[CameraSpec, ...], log: Any = print) -> list[Tower]:
    """An ONVIF endpoint per camera (random password), each at its first preset."""
    towers = []
    client_cls = _client()
    if client_cls is None:
        log(
            "  (onvif-zeep-async is not installed: the heads are read directly; "
            "pip install -e '.[onvif]' reads them over ONVIF)"
        )
    for spec in specs:
        p = spec.presets[0]
        head = SimulatedHead(*MAPPING.to_raw(p.pan, p.tilt, p.zoom), speed=SPEED)
        password = secrets.token_urlsafe(12)
        server = OnvifServer(head, USER, password).start()
        client = client_cls.connect(server.url, USER, password) if client_cls else None
        towers.append(Tower(spec, head, server, client, p))
    return towers


def _client() -> Any | None:
    """The ONVIF client class, when its library is installed."""
    from app.detect.onvif_ptz import OnvifError, OnvifPtz, import_onvif

    try:
        import_onvif()  # without letting the library configure the root logger
    except OnvifError:
        return None
    return OnvifPtz
