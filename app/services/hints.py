"""The suspected-excavator hint around the alarm rule (issue 21): where a truck stands,
judged as if it were mining equipment (the hint needs it inside a licence); a hinted truck
judged as an excavator where its mine's rule says so; the hint in the detection answer and
a `track.hinted` live event when a track gets it or loses it."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from sqlalchemy.orm import Session

from app.db.detection_models import Track
from app.rules.kinds import EventType, Relation
from app.rules.physics import HINT_CLASSES, SUSPECTED_EXCAVATOR
from app.rules.relations import Verdict
from app.services import events
from app.services.detections import DetRow

# where digging is watched: inside a licence's polygon (whatever its validity and elevation
# limits), across its border, in a restricted zone, or mining with no licence at all
IN_LICENCE = frozenset(
    r.value
    for r in (
        Relation.INSIDE,
        Relation.NEAR_BOUNDARY,
        Relation.EXPIRED_LICENCE,
        Relation.BELOW_FLOOR,
        Relation.ABOVE_CEILING,
        Relation.CROSS_BORDER,
        Relation.ILLEGAL_MINING,
        Relation.RESTRICTED_ZONE,
    )
)
AS_EXCAVATOR = (
    "a truck standing for 10 minutes where it could be digging (suspected_excavator), "
    "judged as an excavator by the mine's rule"
)


def wanted(objs: list[dict[str, Any]], mining: frozenset[str]) -> bool:
    """Whether a batch has objects of a hinted class that are not mining equipment."""
    return any(o["class"] in HINT_CLASSES and o["class"] not in mining for o in objs)


def relabel(
    verdicts: list[Verdict | None],
    probe: list[Verdict | None] | None,
    tracks: list[Track | None],
    opted: frozenset[int],
) -> tuple[list[Verdict | None], list[bool]]:
    """The verdicts the rule judges, and whether each object stands where digging is watched.
    `probe`: the verdicts with the hinted classes counted as mining equipment; a truck
    whose track carries the hint takes its probe verdict when its mine is in `opted`."""
    out = list(verdicts)
    inside = []
    for i, vd in enumerate(verdicts):
        p = probe[i] if probe is not None else None
        where = p if p is not None else vd
        inside.append(where is not None and where.relation in IN_LICENCE)
        tr = tracks[i]
        if (
            p is not None
            and vd is not None
            and vd.relation == Relation.IGNORED
            and tr is not None
            and tr.hint == SUSPECTED_EXCAVATOR
            and p.mine_id in opted
        ):
            out[i] = replace(p, reason=AS_EXCAVATOR)
    return out, inside


def before(tracks: list[Track | None]) -> dict[int, str | None]:
    """Each track's hint before the batch."""
    return {id(tr): tr.hint for tr in tracks if tr is not None}


def annotate(tracks: list[Track | None], dets: list[DetRow]) -> None:
    """Put each track's hint in its detection's measured physics (stored and answered)."""
    for tr, det in zip(tracks, dets, strict=True):
        if det.physics is not None:
            det.physics["hint"] = tr.hint if tr is not None else None


def announce(
    session: Session, hinted: dict[int, str | None], tracks: list[Track | None], dets: list[DetRow]
) -> None:
    """A `track.hinted` event for each track whose hint has just changed: got one, or lost
    it (`hint` null: the truck moved off) — after the rows are stored: the event names its
    detection."""
    told: set[int] = set()
    for tr, det in zip(tracks, dets, strict=True):
        if tr is None or id(tr) not in hinted or hinted[id(tr)] == tr.hint or id(tr) in told:
            continue
        told.add(id(tr))
        events.publish(
            session,
            EventType.TRACK_HINTED.value,
            {
                "track_id": tr.id,
                "site_track_id": tr.site_track_id,
                "camera_id": tr.camera_id,
                "class": tr.cls,
                "hint": tr.hint,
                "hint_since": tr.hint_since.isoformat() if tr.hint_since else None,
                "latitude": det.latitude,
                "longitude": det.longitude,
                "detection_id": det.id,
            },
        )
