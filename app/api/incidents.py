"""Incidents: list, detail, workflow (acknowledge, resolve, undo) and bulk actions."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request
from pydantic import Field, model_validator

from app.api.deps import DB, Operator, Reader, get_settings
from app.api.params import ID_MAX, AckIn, Bound, Id, IdQ, Note, Paging, ResolveIn, UndoIn
from app.api.schemas import AlarmAuditOut, AlarmOut, In, Out
from app.rules.kinds import AlarmKindName, AlarmStatusName, DispositionName, LevelName
from app.services import incident_workflow as workflow

router = APIRouter(tags=["incidents"])


class IncidentOut(Out):
    """Alarm episodes of one machine or mine, handled once (DESIGN.md §9)."""

    id: int
    status: AlarmStatusName
    level: LevelName = Field(description="warning: near the boundary only; violation: the rest")
    needs_action: bool = Field(description="an open violation: waits for a supervisor")
    kind: AlarmKindName = Field(description="the most serious kind of its episodes")
    kinds: list[AlarmKindName]
    mine_id: int | None
    zone_id: int | None
    camera_ids: list[int]
    track_ids: list[int]
    opened_at: datetime
    last_seen_at: datetime
    ended_at: datetime | None
    ongoing: bool = Field(description="an episode of it still lasts")
    episode_count: int
    detection_count: int
    time_outside_s: float = Field(description="seconds of its violation episodes, summed")
    max_distance_outside_m: float | None
    latitude: float
    longitude: float
    acknowledged_by: str | None
    acknowledged_at: datetime | None
    resolved_by: str | None
    resolved_at: datetime | None
    disposition: DispositionName | None
    note: str


class IncidentList(Out):
    """One page of incidents."""

    items: list[IncidentOut]
    next_cursor: str | None


class IncidentDetail(Out):
    """An incident with its alarm episodes and its audit trail."""

    incident: IncidentOut
    alarms: list[AlarmOut]
    audit: list[AlarmAuditOut]


class BulkIn(In):
    """One action on several incidents."""

    ids: list[Annotated[int, Field(ge=1, le=ID_MAX)]] = Field(min_length=1, max_length=500)
    action: Literal["acknowledge", "resolve"]
    disposition: DispositionName | None = Field(default=None, description="for resolve")
    note: Note = Field(default="", max_length=4000)

    @model_validator(mode="after")
    def _disposition_for_resolve(self) -> BulkIn:
        if self.action == "resolve" and self.disposition is None:
            raise ValueError("disposition: required to resolve")
        return self


class BulkError(Out):
    """An incident the action could not change, and why."""

    id: int
    status: int = Field(description="the HTTP status it would have had alone")
    detail: str


class BulkOut(Out):
    """What a bulk action changed, and what it could not."""

    items: list[IncidentOut]
    errors: list[BulkError]


def incident_filter(
    status: Annotated[AlarmStatusName | None, Query()] = None,
    level: Annotated[LevelName | None, Query()] = None,
    mine_id: IdQ = None,
    ongoing: Annotated[bool | None, Query()] = None,
    needs_action: Annotated[bool | None, Query()] = None,
    since: Annotated[Bound | None, Query(description="last seen at or after")] = None,
    until: Annotated[Bound | None, Query(description="opened before")] = None,
) -> workflow.IncidentFilter:
    """The list filters."""
    return workflow.IncidentFilter(status, level, mine_id, ongoing, needs_action, since, until)


Filter = Annotated[workflow.IncidentFilter, Depends(incident_filter)]


@router.get("/incidents", response_model=IncidentList)
def list_incidents(db: DB, _: Reader, f: Filter, page: Paging) -> dict[str, Any]:
    """Incidents, newest first, filtered."""
    items, nxt = workflow.list_incidents(db, f, page.cursor, page.limit)
    return {"items": items, "next_cursor": nxt}


@router.get("/incidents/{incident_id}", response_model=IncidentDetail)
def get_incident(incident_id: Id, db: DB, _: Reader) -> dict[str, Any]:
    """An incident with its alarm episodes and audit trail."""
    return workflow.detail(db, incident_id)


@router.post("/incidents/bulk", response_model=BulkOut)
def bulk(body: BulkIn, db: DB, who: Operator) -> dict[str, Any]:
    """Acknowledge or resolve several incidents with one note; each stands alone."""
    done, errors = workflow.bulk(db, body.ids, body.action, who.actor, body.disposition, body.note)
    db.commit()
    return {"items": [workflow.incident_event(i) for i in done], "errors": errors}


@router.post("/incidents/{incident_id}/acknowledge", response_model=IncidentOut)
def acknowledge(incident_id: Id, body: AckIn, db: DB, who: Operator) -> dict[str, Any]:
    """Mark an open incident (and its open alarms) as being handled."""
    inc = workflow.acknowledge(db, incident_id, who.actor, body.note)
    db.commit()
    return workflow.incident_event(inc)


@router.post("/incidents/{incident_id}/resolve", response_model=IncidentOut)
def resolve(incident_id: Id, body: ResolveIn, db: DB, who: Operator) -> dict[str, Any]:
    """Close an incident (and its alarms) as confirmed or a false positive."""
    inc = workflow.resolve(db, incident_id, who.actor, body.disposition, body.note)
    db.commit()
    return workflow.incident_event(inc)


@router.post("/incidents/{incident_id}/undo-resolve", response_model=IncidentOut)
def undo_resolve(
    incident_id: Id, db: DB, who: Operator, request: Request, body: UndoIn | None = None
) -> dict[str, Any]:
    """Put back an incident the caller resolved less than PITWATCH_RESOLVE_UNDO_S ago, with
    the alarms that resolution resolved; 403 for another user's, 409 after the window."""
    window = get_settings(request).resolve_undo_s
    inc = workflow.undo_resolve(db, incident_id, who.actor, window, body.note if body else "")
    db.commit()
    return workflow.incident_event(inc)
