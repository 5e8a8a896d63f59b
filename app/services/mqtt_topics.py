"""MQTT topic layout, message bodies and Home Assistant discovery configs (pure).

Modelled on Frigate's (`frigate/available`, `frigate/events`, `frigate/<camera>/...`):

- `<p>/available`: `online` / `offline`, retained (the last will says `offline`)
- `<p>/events`: alarm and incident life-cycle, `{"type": "new"|"update"|"end", "before",
  "after", ...}`, QoS 1, not retained
- `<p>/incidents/<id>`: the latest state of each incident, QoS 1, retained (cleared some
  time after it is resolved)
- `<p>/camera_<id>/detections` (QoS 0), `<p>/camera_<id>/health` (retained),
  `<p>/camera_<id>/violation` (`ON`/`OFF`) and `<p>/camera_<id>/open_incidents`
  (a count), both retained
- `<p>/machines/<site track id>/attributes`: latitude, longitude, gps_accuracy (retained)
- `<discovery>/<component>/<p>/<object>/config`: Home Assistant discovery (retained)
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass
from typing import Any

from app.rules.kinds import EventType

_E = EventType
NEW = {_E.INCIDENT_RAISED.value, _E.ALARM_RAISED.value}
END = {_E.INCIDENT_RESOLVED.value, _E.ALARM_RESOLVED.value}
CAMERA_STATE = {
    _E.CAMERA_OFFLINE.value: "offline",
    _E.CAMERA_DRIFTED.value: "drifted",
    _E.CAMERA_OBSCURED.value: "obscured",
    _E.CAMERA_RECOVERED.value: "ok",
}


@dataclass(frozen=True)
class Message:
    """One MQTT message: topic, body (text; "" clears a retained topic), QoS, retain."""

    topic: str
    body: str
    qos: int = 1
    retain: bool = False
    order_key: str | None = None

    def payload(self) -> dict[str, Any]:
        """The outbox form (the topic goes in the row's target)."""
        return {"body": self.body, "qos": self.qos, "retain": self.retain}


def dumps(obj: Any) -> str:
    """Compact JSON."""
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False, default=str)


def camera_slug(camera_id: int) -> str:
    """A camera's topic level: stable across renames and safe for any name."""
    return f"camera_{int(camera_id)}"


@dataclass(frozen=True)
class Topics:
    """The topics under one prefix."""

    prefix: str = "pitwatch"
    discovery: str = "homeassistant"

    @property
    def available(self) -> str:
        """online / offline (retained; the last will)."""
        return f"{self.prefix}/available"

    @property
    def events(self) -> str:
        """The alarm and incident life-cycle."""
        return f"{self.prefix}/events"

    def incident(self, incident_id: int) -> str:
        """The latest state of one incident (retained)."""
        return f"{self.prefix}/incidents/{int(incident_id)}"

    def camera(self, camera_id: int, leaf: str) -> str:
        """A camera's topic: detections, health, violation, open_incidents."""
        return f"{self.prefix}/{camera_slug(camera_id)}/{leaf}"

    def machine(self, track_id: int) -> str:
        """A machine's attributes (latitude, longitude, gps_accuracy)."""
        return f"{self.prefix}/machines/{int(track_id)}/attributes"

    def config(self, component: str, object_id: str) -> str:
        """A Home Assistant discovery config topic."""
        return f"{self.discovery}/{component}/{self.prefix}/{object_id}/config"


def life_cycle(
    t: Topics, event_type: str, body: dict[str, Any], before: dict[str, Any] | None
) -> list[Message]:
    """The messages of one outbox event (incident, alarm or camera health)."""
    data = body.get("data") or {}
    kind = "update"
    if event_type in NEW:
        kind = "new"
    elif event_type in END:
        kind = "end"
    if event_type.startswith("incident."):
        inc = data.get("incident") or {}
        after = {**inc, "mine": data.get("mine"), "cameras": data.get("cameras", [])}
        key = f"incident:{inc.get('id')}"
        ev = {
            "id": uuid.uuid4().hex,
            "type": kind,
            "event": event_type,
            "object": "incident",
            "timestamp": body.get("timestamp"),
            "before": after if kind == "new" else before,  # Frigate: on "new" before = after
            "after": after,
            "cause": data.get("cause"),
        }
        return [
            Message(t.events, dumps(ev), 1, False, key),
            Message(t.incident(int(inc["id"])), dumps(after), 1, True, key),
        ]
    if event_type.startswith("alarm."):
        a = data.get("alarm") or {}
        after = {**a, "mine": data.get("mine"), "camera": data.get("camera")}
        ev = {
            "id": uuid.uuid4().hex,
            "type": kind,
            "event": event_type,
            "object": "alarm",
            "timestamp": body.get("timestamp"),
            "before": after if kind == "new" else None,
            "after": after,
        }
        return [Message(t.events, dumps(ev), 1, False, f"alarm:{a.get('id')}")]
    if event_type in CAMERA_STATE:
        cam = data.get("camera") or {}
        health = {
            "state": CAMERA_STATE[event_type],
            "event": event_type,
            "timestamp": body.get("timestamp"),
            **data,
        }
        key = f"camera:{cam.get('id')}"
        return [Message(t.camera(int(cam["id"]), "health"), dumps(health), 1, True, key)]
    return []


def clear_incident(t: Topics, incident_id: int) -> Message:
    """The empty retained message that removes a resolved incident's state."""
    return Message(t.incident(incident_id), "", 1, True, f"incident:{incident_id}")


def device(t: Topics, ident: str, name: str, model: str) -> dict[str, Any]:
    """A Home Assistant device block."""
    return {
        "identifiers": [f"{t.prefix}_{ident}"],
        "name": name,
        "manufacturer": "PitWatch",
        "model": model,
    }


def _base(t: Topics, uid: str, name: str, dev: dict[str, Any]) -> dict[str, Any]:
    return {
        "name": name,
        "unique_id": f"{t.prefix}_{uid}",
        "availability_topic": t.available,
        "payload_available": "online",
        "payload_not_available": "offline",
        "device": dev,
    }


def camera_configs(t: Topics, camera_id: int, name: str) -> dict[str, dict[str, Any]]:
    """Discovery configs of one camera: violation, open incidents, problem (health)."""
    slug = camera_slug(camera_id)
    dev = device(t, slug, f"PitWatch {name}", "tower camera")
    return {
        t.config("binary_sensor", f"{slug}_violation"): {
            **_base(t, f"{slug}_violation", "Violation", dev),
            "state_topic": t.camera(camera_id, "violation"),
            "payload_on": "ON",
            "payload_off": "OFF",
            "device_class": "problem",
            "icon": "mdi:excavator",
        },
        t.config("sensor", f"{slug}_open_incidents"): {
            **_base(t, f"{slug}_open_incidents", "Open incidents", dev),
            "state_topic": t.camera(camera_id, "open_incidents"),
            "state_class": "measurement",
            "icon": "mdi:alert-circle-outline",
        },
        t.config("binary_sensor", f"{slug}_health"): {
            **_base(t, f"{slug}_health", "Camera problem", dev),
            "state_topic": t.camera(camera_id, "health"),
            "value_template": "{{ 'OFF' if value_json.state == 'ok' else 'ON' }}",
            "json_attributes_topic": t.camera(camera_id, "health"),
            "device_class": "problem",
            "entity_category": "diagnostic",
        },
    }


def machine_config(t: Topics, track_id: int, cls: str) -> tuple[str, dict[str, Any]]:
    """Discovery config of a tracked machine: a device_tracker fed by its attributes."""
    uid = f"machine_{int(track_id)}"
    dev = device(t, uid, f"PitWatch {cls} {int(track_id)}", cls)
    cfg = {
        **_base(t, uid, f"{cls} {int(track_id)}", dev),
        "json_attributes_topic": t.machine(track_id),
        "source_type": "gps",
        "icon": "mdi:excavator",
    }
    return t.config("device_tracker", uid), cfg


def machine_attributes(
    track_id: int, cls: str, lat: float, lon: float, radius_m: float | None, seen: str
) -> dict[str, Any]:
    """What HA's MQTT device_tracker reads: latitude, longitude, gps_accuracy (m)."""
    out: dict[str, Any] = {
        "latitude": lat,
        "longitude": lon,
        "site_track_id": track_id,
        "class": cls,
        "last_seen_at": seen,
    }
    if radius_m is not None:
        out["gps_accuracy"] = round(radius_m, 1)
    return out
