"""Ingest: detection batches, and the stored detections."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, get_args

from fastapi import APIRouter, Depends, Header, Query
from fastapi.responses import JSONResponse
from pydantic import Field

from app.api.deps import DB, Ingestor, Reader, get_settings
from app.api.params import CLASS_PATTERN, Bound, DbId, IdQ, IngestPtz, Instant, Paging
from app.api.physics_schemas import (
    PLAUSIBILITY_DOC,
    PhysicsOut,
    PlausibilityFilter,
    PlausibilityName,
)
from app.api.schemas import (
    DetectionOut,
    DetectionStatus,
    In,
    ListOf,
    Out,
    PositionSource,
    SinglePosition,
    Uncertainty,
    deprecated_alias,
)
from app.config import Settings
from app.rules.kinds import RelationName
from app.rules.physics import IMPLAUSIBLE
from app.services.detections import list_detections
from app.services.idempotency import body_hash, idempotency_scope, replay
from app.services.ingest import IngestConfig, ingest
from app.services.retry import with_retries

router = APIRouter(tags=["ingest"])
Px = Annotated[float, Field(ge=-1e5, le=1e5)]


class ObjectIn(In):
    """One detected object."""

    cls: str = Field(alias="class", pattern=CLASS_PATTERN, description="e.g. excavator")
    confidence: float | None = Field(default=None, ge=0, le=1)
    bbox: Annotated[list[Px], Field(min_length=4, max_length=4, description="[x1, y1, x2, y2]")]
    ground_point: Annotated[list[Px], Field(min_length=2, max_length=2)] | None = None
    track_id: str | None = Field(default=None, min_length=1, max_length=100)


class BatchIn(In):
    """Objects seen by one camera at one PTZ state and capture time."""

    camera_id: DbId
    captured_at: Instant
    ptz: IngestPtz
    frame_id: str | None = Field(default=None, pattern=r"^[0-9a-f]{32}$")
    objects: list[ObjectIn] = Field(min_length=1, max_length=500)


class FusionInfo(Out):
    """How a fused position was made."""

    camera_ids: list[int] = Field(description="the cameras whose rays met")
    detection_ids: list[int] = Field(description="the other cameras' detections used")
    intersection_angle_deg: float = Field(description="the widest angle between the rays")
    sigma_z_m: float = Field(description="1-sigma of the fused height")


class DetectionResult(Out):
    """What became of one object of a batch (DESIGN.md §9)."""

    id: int
    index: int = Field(description="the object's position in the batch's `objects`")
    cls: str = Field(alias="class")
    status: DetectionStatus
    reason: str | None = Field(description="why it is unlocated, or how its relation was decided")
    latitude: float | None
    longitude: float | None
    height_m: float | None
    range_m: float | None = Field(description="slant range from the camera")
    relation: RelationName
    mine_id: int | None
    zone_id: int | None
    boundary_distance_m: float | None = Field(
        description="signed distance to the deciding licence edge, positive outside"
    )
    distance_to_boundary_m: float | None = deprecated_alias("boundary_distance_m")
    uncertainty: Uncertainty | None
    p_outside: float | None = Field(description="probability of being outside the licence")
    track_id: int | None
    site_track_id: int | None = Field(
        default=None, description="the machine across cameras (GET /tracks/{id})"
    )
    position_source: PositionSource | None = Field(
        default=None,
        description="fused: latitude/longitude/height_m intersect several cameras' rays; "
        "single: this camera's ray on the terrain",
    )
    single_position: SinglePosition | None = Field(
        default=None, description="when fused: this camera's own terrain hit"
    )
    fusion: FusionInfo | None = Field(default=None, description="when fused: how")
    alarm_id: int | None
    plausibility: PlausibilityName | None = Field(default=None, description=PLAUSIBILITY_DOC)
    physics: PhysicsOut | None = Field(
        default=None, description="the measured size and speed behind the verdict"
    )


class BatchOut(Out):
    """The answer to a detection batch, one result per object in order."""

    camera_id: int
    captured_at: datetime = Field(description="as sent (its time zone kept)")
    detections: list[DetectionResult]


def _verdicts(wanted: list[str] | None) -> frozenset[str] | None:
    """The verdicts a plausibility filter asks for (`implausible`: every one but plausible)."""
    if not wanted:
        return None
    out: set[str] = set()
    for w in wanted:
        out |= set(get_args(PlausibilityName)) - {"plausible"} if w == IMPLAUSIBLE else {w}
    return frozenset(out)


def ingest_config(settings: Annotated[Settings, Depends(get_settings)]) -> IngestConfig:
    """Rule settings of this app."""
    return IngestConfig.from_settings(settings)


@router.post("/detections", status_code=201, response_model=BatchOut, response_model_by_alias=True)
def post_detections(
    body: BatchIn,
    db: DB,
    who: Ingestor,
    cfg: Annotated[IngestConfig, Depends(ingest_config)],
    idempotency_key: Annotated[str | None, Header(min_length=1, max_length=200)] = None,
) -> JSONResponse:
    """Locate, classify, track and store a batch (all or nothing)."""
    data = body.model_dump(by_alias=True)
    for k, default in (("space", "native"), ("moving", False)):
        if data["ptz"][k] == default:  # so a key first used before these fields hashes alike
            del data["ptz"][k]
    sha = body_hash(data) if idempotency_key is not None else ""
    scope = idempotency_scope(who)

    def attempt() -> dict[str, Any]:
        if idempotency_key is not None:
            first = replay(db, scope, idempotency_key, sha)
            if first is not None:
                return first
        return ingest(db, scope, data, idempotency_key, cfg)

    # plain JSON types, sent as built: FastAPI does not re-validate a Response, so
    # BatchOut only documents the answer (tests hold real answers to it)
    return JSONResponse(with_retries(db, attempt), status_code=201)


@router.get("/detections", response_model=ListOf[DetectionOut], response_model_by_alias=True)
def get_detections(
    db: DB,
    _: Reader,
    page: Paging,
    camera_id: IdQ = None,
    relation: Annotated[RelationName | None, Query()] = None,
    since: Annotated[Bound | None, Query(description="captured at or after")] = None,
    plausibility: Annotated[
        list[PlausibilityFilter] | None,
        Query(
            description="only these physics verdicts (repeat the parameter for several); "
            "`implausible`: any verdict but plausible; `unjudged`: without a verdict "
            "(not on the DEM or on no-data cells, or stored before the physics)"
        ),
    ] = None,
) -> dict[str, Any]:
    """Stored detections, newest first (for the map's recent positions), each with its
    physics verdict and the measured size and speed behind it."""
    verdicts = _verdicts(plausibility)
    rows, nxt = list_detections(db, camera_id, relation, since, page.cursor, page.limit, verdicts)
    return {"items": rows, "next_cursor": nxt}
