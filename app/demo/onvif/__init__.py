"""A simulated ONVIF PTZ camera for tests and the demo.

`SimulatedHead(pan, tilt, zoom, speed=..., ranges=..., reversed_tilt=False)` is the head
(normalised pan/tilt -1..1, zoom 0..1; moves take time); `OnvifServer(head, user, password)`
serves it over SOAP on http://127.0.0.1:PORT (`.start()`/`.stop()` or `with`; `.url`).
"""

from app.demo.onvif.head import GENERIC, HeadStatus, Ranges, SimulatedHead
from app.demo.onvif.server import OnvifServer

__all__ = ["GENERIC", "HeadStatus", "OnvifServer", "Ranges", "SimulatedHead"]
