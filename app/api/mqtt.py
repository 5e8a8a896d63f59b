"""MQTT publishing status: whether it is on, the broker, the connection, the backlog."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import Field

from app.api.deps import DB, Admin, get_settings
from app.api.schemas import Out
from app.services import mqtt_publish

router = APIRouter(tags=["mqtt"])


class MqttStatus(Out):
    """MQTT as the answering process sees it."""

    enabled: bool = Field(description="PITWATCH_MQTT_URL is set")
    broker: str | None = Field(description="scheme, host and port (never the login)")
    topic_prefix: str
    worker_here: bool = Field(description="this process runs the publisher (serve's worker)")
    standby: bool | None = Field(
        default=None,
        description="true: another process holds the publisher lock (PostgreSQL), this one "
        "only queues; null when no worker runs here",
    )
    connected: bool | None = Field(description="null when the publisher runs elsewhere")
    last_error: str | None = Field(description="why the last connection failed or dropped")
    connects: int
    delivered: int = Field(description="outbox messages this process has published")
    backlog: int = Field(description="messages waiting in the outbox (all processes)")


@router.get("/mqtt/status", response_model=MqttStatus)
def mqtt_status(request: Request, db: DB, _: Admin) -> MqttStatus:
    """Whether MQTT is on, connected, and how much waits to be published (admin)."""
    return MqttStatus(**mqtt_publish.status(db, get_settings(request)))
