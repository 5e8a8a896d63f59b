"""The rules' vocabulary, declared once: relations, alarm kinds, statuses, dispositions,
episode end reasons and event types (DESIGN.md §6 and §9).

The API's Literal types, the database's stored strings and the browser's labels all come
from here (the dashboard reads `vocabulary()` from GET /api/v1/vocabulary).
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any, Literal

from app.rules.physics import SUSPECTED_EXCAVATOR, Plausibility


class Relation(StrEnum):
    """How a detection relates to the licences and zones (DESIGN.md §6)."""

    INSIDE = "inside"
    NEAR_BOUNDARY = "near_boundary"
    EXPIRED_LICENCE = "expired_licence"
    CROSS_BORDER = "cross_border"
    ILLEGAL_MINING = "illegal_mining"
    RESTRICTED_ZONE = "restricted_zone"
    BELOW_FLOOR = "below_floor"  # inside the licence, below its floor elevation
    ABOVE_CEILING = "above_ceiling"  # inside the licence, above its ceiling elevation
    UNCERTAIN = "uncertain"
    IGNORED = "ignored"
    UNLOCATED = "unlocated"


class DetectionStatus(StrEnum):
    """Whether a detection's ground point was found (see its `reason` when not)."""

    LOCATED = "located"
    UNLOCATED = "unlocated"


class AlarmKind(StrEnum):
    """The relations that raise an alarm (a subset of Relation, same spelling)."""

    CROSS_BORDER = "cross_border"
    ILLEGAL_MINING = "illegal_mining"
    EXPIRED_LICENCE = "expired_licence"
    RESTRICTED_ZONE = "restricted_zone"
    NEAR_BOUNDARY = "near_boundary"
    BELOW_FLOOR = "below_floor"
    ABOVE_CEILING = "above_ceiling"
    # raised by the camera checks, not by a detection: the camera's positions can't be trusted
    CAMERA_FAULT = "camera_fault"


class AlarmStatus(StrEnum):
    """Where an alarm is in its life: open → acknowledged → resolved."""

    OPEN = "open"
    ACKNOWLEDGED = "acknowledged"
    RESOLVED = "resolved"


class Disposition(StrEnum):
    """How a resolved alarm was judged."""

    CONFIRMED = "confirmed"
    FALSE_POSITIVE = "false_positive"


class EndReason(StrEnum):
    """Why an alarm episode ended (besides a different alarming relation, named by kind)."""

    UNSEEN = "unseen"
    BACK_INSIDE = "back_inside"
    RECOVERED = "recovered"  # a camera_fault: the camera's checks are fine again
    MERGED = "merged"  # its track joined a machine another camera's alarm already covers


class Level(StrEnum):
    """How serious an incident is: near_boundary alone is a warning, the rest violations."""

    WARNING = "warning"
    VIOLATION = "violation"


class EventType(StrEnum):
    """Live events (GET /events) and webhook event types."""

    ALARM_RAISED = "alarm.raised"
    ALARM_UPDATED = "alarm.updated"
    ALARM_ACKNOWLEDGED = "alarm.acknowledged"
    ALARM_RESOLVED = "alarm.resolved"
    INCIDENT_RAISED = "incident.raised"
    INCIDENT_ESCALATED = "incident.escalated"
    INCIDENT_UPDATED = "incident.updated"
    INCIDENT_ENDED = "incident.ended"
    INCIDENT_ACKNOWLEDGED = "incident.acknowledged"
    INCIDENT_RESOLVED = "incident.resolved"
    DETECTION_LOCATED = "detection.located"
    CAMERA_FRAME = "camera.frame"
    CAMERA_OFFLINE = "camera.offline"
    CAMERA_DRIFTED = "camera.drifted"
    CAMERA_OBSCURED = "camera.obscured"
    CAMERA_RECOVERED = "camera.recovered"
    CAMERA_CHECKED = "camera.checked"
    TRACK_UPDATED = "track.updated"
    TRACK_HINTED = "track.hinted"  # a track got (or lost: hint null) a re-labelling hint


# the relations of a detection that raise an alarm (camera_fault comes from the camera checks)
ALARMING: frozenset[str] = frozenset(m.value for m in AlarmKind if m != AlarmKind.CAMERA_FAULT)
_E = EventType
# what a webhook endpoint may subscribe to (live-only events are not delivered)
WEBHOOK_EVENTS: tuple[str, ...] = tuple(
    e.value
    for e in (
        _E.ALARM_RAISED,
        _E.ALARM_UPDATED,
        _E.ALARM_ACKNOWLEDGED,
        _E.ALARM_RESOLVED,
        _E.INCIDENT_RAISED,
        _E.INCIDENT_ESCALATED,
        _E.INCIDENT_UPDATED,
        _E.INCIDENT_ENDED,
        _E.INCIDENT_ACKNOWLEDGED,
        _E.INCIDENT_RESOLVED,
        _E.CAMERA_OFFLINE,
        _E.CAMERA_DRIFTED,
        _E.CAMERA_OBSCURED,
        _E.CAMERA_RECOVERED,
    )
)
# what a live stream (GET /events) carries (the workflow steps go as alarm.updated and
# incident.updated; incident.raised and incident.escalated are what alert a supervisor)
LIVE_EVENTS: tuple[str, ...] = tuple(
    e.value
    for e in (
        _E.ALARM_RAISED,
        _E.ALARM_UPDATED,
        _E.INCIDENT_RAISED,
        _E.INCIDENT_ESCALATED,
        _E.INCIDENT_UPDATED,
        _E.INCIDENT_ENDED,
        _E.DETECTION_LOCATED,
        _E.CAMERA_FRAME,
        _E.CAMERA_CHECKED,
        _E.TRACK_UPDATED,
        _E.TRACK_HINTED,
    )
)

# Literal types for the API's schemas (spelled out for type checkers; tests/rules/test_kinds.py
# checks each equals its enum)
RelationName = Literal[
    "inside",
    "near_boundary",
    "expired_licence",
    "cross_border",
    "illegal_mining",
    "restricted_zone",
    "below_floor",
    "above_ceiling",
    "uncertain",
    "ignored",
    "unlocated",
]
DetectionStatusName = Literal["located", "unlocated"]
AlarmKindName = Literal[
    "cross_border",
    "illegal_mining",
    "expired_licence",
    "restricted_zone",
    "near_boundary",
    "below_floor",
    "above_ceiling",
    "camera_fault",
]
AlarmStatusName = Literal["open", "acknowledged", "resolved"]
DispositionName = Literal["confirmed", "false_positive"]
LevelName = Literal["warning", "violation"]
WebhookEventName = Literal[
    "alarm.raised",
    "alarm.updated",
    "alarm.acknowledged",
    "alarm.resolved",
    "incident.raised",
    "incident.escalated",
    "incident.updated",
    "incident.ended",
    "incident.acknowledged",
    "incident.resolved",
    "camera.offline",
    "camera.drifted",
    "camera.obscured",
    "camera.recovered",
]

LABELS: dict[str, str] = {
    Relation.INSIDE: "inside licence",
    Relation.NEAR_BOUNDARY: "near boundary",
    Relation.EXPIRED_LICENCE: "expired licence",
    Relation.CROSS_BORDER: "cross-border",
    Relation.ILLEGAL_MINING: "illegal mining",
    Relation.RESTRICTED_ZONE: "restricted zone",
    Relation.BELOW_FLOOR: "below the licence floor",
    Relation.ABOVE_CEILING: "above the licence ceiling",
    Relation.UNCERTAIN: "uncertain",
    Relation.IGNORED: "ignored",
    Relation.UNLOCATED: "unlocated",
    AlarmKind.CAMERA_FAULT: "camera fault",
    AlarmStatus.OPEN: "open",
    AlarmStatus.ACKNOWLEDGED: "acknowledged",
    AlarmStatus.RESOLVED: "resolved",
    Disposition.CONFIRMED: "confirmed",
    Disposition.FALSE_POSITIVE: "false positive",
    EndReason.UNSEEN: "not seen any more",
    EndReason.BACK_INSIDE: "back inside",
    EndReason.RECOVERED: "camera recovered",
    EndReason.MERGED: "merged into the alarm of the same machine seen by another camera",
    Level.WARNING: "warning",
    Level.VIOLATION: "violation",
    Plausibility.PLAUSIBLE: "plausible",
    Plausibility.TOO_SMALL: "too small for its class",
    Plausibility.TOO_LARGE: "too large for its class",
    Plausibility.TOO_FAST: "too fast for its class",
    Plausibility.AIRBORNE: "airborne (sky behind the box)",
    SUSPECTED_EXCAVATOR: "suspected excavator",
}


def vocabulary() -> dict[str, Any]:
    """Every term with its label, for clients (the dashboard builds its legends from it)."""

    def terms(e: type[StrEnum]) -> list[dict[str, str]]:
        return [{"value": m.value, "label": LABELS.get(m.value, m.value)} for m in e]

    return {
        "relations": terms(Relation),
        "alarm_kinds": terms(AlarmKind),
        "alarm_statuses": terms(AlarmStatus),
        "dispositions": terms(Disposition),
        "end_reasons": terms(EndReason),
        "incident_levels": terms(Level),
        "plausibility": terms(Plausibility),
        "hints": [{"value": SUSPECTED_EXCAVATOR, "label": LABELS[SUSPECTED_EXCAVATOR]}],
        "event_types": [m.value for m in EventType],
        "webhook_events": list(WEBHOOK_EVENTS),
        "live_events": list(LIVE_EVENTS),
    }
