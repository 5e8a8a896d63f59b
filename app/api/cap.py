"""CAP 1.2 for emergency systems: the Atom feed of the unresolved incidents' alerts (and
the Cancel of those resolved in the last 24 h), also at the root as `/alerts.cap`, and one
incident's alert (a Cancel once resolved). Readers by header or cookie, or `?key=`."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response

from app.api.deps import DB, SESSION_COOKIE, FeedReader, get_settings
from app.api.params import Id
from app.services import cap, cap_feed

router = APIRouter(tags=["cap"])
root_router = APIRouter(tags=["cap"])  # /alerts.cap, as gateways are told to ask for it

KeyQ = Annotated[
    str | None,
    Query(
        max_length=200,
        description="a read-only API key, for clients that cannot send headers "
        "(PITWATCH_QUERY_KEYS); the feed's links carry it",
    ),
]


def _origin(request: Request, key: str | None) -> cap.Origin:
    """The messages' origin: PITWATCH_PUBLIC_URL (else this request's base), the query
    key when it is what signed the request in, the site's time zone."""
    s = get_settings(request)
    signed_by_key = not (
        request.headers.get("authorization") or request.cookies.get(SESSION_COOKIE)
    )
    base = s.public_url or str(request.base_url)
    return cap_feed.origin(base, key.strip() if key and signed_by_key else None, s.site_timezone)


@router.get(
    "/alerts.cap",
    response_class=Response,
    responses={
        200: {
            "content": {cap_feed.ATOM_TYPE: {}},
            "description": "an Atom feed, one entry per open or acknowledged incident, each "
            "with its CAP 1.2 alert as content, and one per incident resolved in the last "
            "24 h with its Cancel",
        }
    },
)
def alerts_feed(db: DB, _: FeedReader, request: Request, key: KeyQ = None) -> Response:
    """The unresolved incidents as CAP 1.2 alerts in an Atom feed, newest first."""
    body = cap_feed.feed(db, _origin(request, key))
    return Response(body, media_type=cap_feed.ATOM_TYPE)


@root_router.get("/alerts.cap", response_class=Response, include_in_schema=False)
def root_alerts_feed(db: DB, who: FeedReader, request: Request, key: KeyQ = None) -> Response:
    """The same feed at the root (`GET /alerts.cap`), same auth; its links name /api/v1."""
    return alerts_feed(db, who, request, key)


@router.get(
    "/alerts/{incident_id}.cap",
    response_class=Response,
    responses={200: {"content": {cap.CAP_TYPE: {}}, "description": "one CAP 1.2 alert"}},
)
def incident_alert(
    incident_id: Id, db: DB, _: FeedReader, request: Request, key: KeyQ = None
) -> Response:
    """An incident's CAP 1.2 alert as it stands now: Alert, Update, or Cancel once resolved."""
    body = cap_feed.alert(db, incident_id, _origin(request, key))
    return Response(body, media_type=cap.CAP_TYPE)
