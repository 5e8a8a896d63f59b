"""The rules' vocabulary with labels, for clients that draw legends and filters."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import Field

from app.api.deps import Reader
from app.api.schemas import Out
from app.rules.kinds import vocabulary

router = APIRouter(tags=["vocabulary"])


class Term(Out):
    """One value with its human label."""

    value: str
    label: str


class Vocabulary(Out):
    """Every relation, alarm kind, status, disposition, end reason and event type."""

    relations: list[Term]
    alarm_kinds: list[Term] = Field(description="the relations that raise an alarm")
    alarm_statuses: list[Term]
    dispositions: list[Term]
    end_reasons: list[Term] = Field(
        description="why an episode ended, besides the kind of the alarming relation that followed"
    )
    incident_levels: list[Term] = Field(description="warning (near the boundary) or violation")
    plausibility: list[Term] = Field(
        description="the physics verdicts of a detection (only plausible ones raise alarms)"
    )
    hints: list[Term] = Field(description="re-labelling hints of a track, for the supervisor")
    event_types: list[str] = Field(description="live events (GET /events) and webhook events")
    webhook_events: list[str] = Field(description="what a webhook endpoint may subscribe to")
    live_events: list[str] = Field(description="what a live stream (GET /events) carries")


@router.get("/vocabulary", response_model=Vocabulary)
def get_vocabulary(_: Reader) -> dict[str, Any]:
    """The terms of relations, alarms and events with their labels (declared once)."""
    return vocabulary()
