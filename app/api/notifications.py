"""E-mail notification settings (one's own, or any user's for admins) and the unsubscribe
link every mail carries (no sign-in: the token is the capability)."""

from __future__ import annotations

import html
from datetime import datetime
from typing import Annotated, Any, Literal
from urllib.parse import quote

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import HTMLResponse
from pydantic import Field

from app.api.deps import DB, Admin, Reader, get_settings
from app.api.params import Id
from app.api.schemas import In, Out
from app.errors import ForbiddenError, NotFoundError
from app.services import notify_prefs
from app.services.auth import Principal

router = APIRouter(tags=["notifications"])
NotifyMode = Literal["off", "immediate", "digest"]


class NotificationsIn(In):
    """Changes to a user's mail settings (only the fields sent change)."""

    email: str | None = Field(
        default=None,
        max_length=254,
        description="the address (ASCII before the '@'; an international domain is kept in "
        "punycode); null clears it (and mail)",
    )
    notify_mode: NotifyMode | None = Field(
        default=None, description="off, immediate (each new incident) or digest"
    )
    digest_minutes: int | None = Field(
        default=None, ge=5, le=1440, description="a digest at most this often"
    )


class NotificationsOut(Out):
    """A user's mail settings."""

    user_id: int
    username: str
    email: str | None
    notify_mode: NotifyMode
    digest_minutes: int
    digest_sent_at: datetime | None = Field(description="the end of the last digest's period")
    mail_configured: bool = Field(description="whether this server sends mail at all")


def _out(request: Request, prefs: dict[str, Any]) -> dict[str, Any]:
    return {**prefs, "mail_configured": bool(get_settings(request).smtp_host)}


def _own_id(who: Principal, write: bool = False) -> int:
    """The signed-in user's id (an API key has no mailbox: 404 to read, 403 to change)."""
    if who.user_id is None:
        msg = "this caller is an API key, not a user: admins use /users/{id}/notifications"
        raise ForbiddenError(msg) if write else NotFoundError(msg)
    return who.user_id


@router.get("/me/notifications", response_model=NotificationsOut)
def my_notifications(request: Request, db: DB, who: Reader) -> dict[str, Any]:
    """The signed-in user's mail settings."""
    return _out(request, notify_prefs.get_prefs(db, _own_id(who)))


def _own_writer(who: Reader) -> Principal:
    """A signed-in user changing their own settings (checked before the body is)."""
    _own_id(who, write=True)
    return who


@router.put("/me/notifications", response_model=NotificationsOut)
def set_my_notifications(
    request: Request,
    body: NotificationsIn,
    db: DB,
    who: Annotated[Principal, Depends(_own_writer)],
) -> dict[str, Any]:
    """Change the signed-in user's mail settings (a new address gets a new unsubscribe link)."""
    prefs = notify_prefs.update_prefs(
        db, _own_id(who, write=True), who.actor, body.model_dump(exclude_unset=True)
    )
    db.commit()
    return _out(request, prefs)


@router.get("/users/{user_id}/notifications", response_model=NotificationsOut)
def user_notifications(request: Request, user_id: Id, db: DB, _: Admin) -> dict[str, Any]:
    """A user's mail settings (admin)."""
    return _out(request, notify_prefs.get_prefs(db, user_id))


@router.put("/users/{user_id}/notifications", response_model=NotificationsOut)
def set_user_notifications(
    request: Request, user_id: Id, body: NotificationsIn, db: DB, who: Admin
) -> dict[str, Any]:
    """Change a user's mail settings (admin)."""
    prefs = notify_prefs.update_prefs(db, user_id, who.actor, body.model_dump(exclude_unset=True))
    db.commit()
    return _out(request, prefs)


def _page(title: str, text: str, status: int, confirm_token: str | None = None) -> HTMLResponse:
    """A small page, everything in it escaped; with `confirm_token`, a button that POSTs."""
    e = html.escape
    form = (
        f'<form method="post" action="?token={e(quote(confirm_token))}">'
        '<button type="submit">退订 / Unsubscribe</button></form>'
        if confirm_token
        else ""
    )
    body = (
        '<!DOCTYPE html><html><head><meta charset="utf-8">'
        f'<meta name="viewport" content="width=device-width"><title>{e(title)}</title></head>'
        f'<body style="font-family:sans-serif"><h1>{e(title)}</h1><p>{e(text)}</p>{form}'
        "</body></html>"
    )
    return HTMLResponse(body, status_code=status, headers={"Cache-Control": "no-store"})


_PAGE = {
    200: {"content": {"text/html": {}}, "description": "mail is off for this address"},
    404: {"content": {"text/html": {}}, "description": "no such unsubscribe link"},
}
Token = Query(min_length=1, max_length=100, description="the token from the mail's link")


def _unknown() -> HTMLResponse:
    """The page of a token that is not (or no longer) anyone's."""
    return _page(
        "链接无效 / Unknown link",
        "这个退订链接无效或已过期。This unsubscribe link is not valid (any more).",
        404,
    )


def _unsubscribe(db: DB, token: str) -> HTMLResponse:
    """Turn the mail off and say so."""
    user = notify_prefs.unsubscribe(db, token)
    if user is None:
        return _unknown()
    db.commit()
    return _page(
        "已退订 / Unsubscribed",
        f"{user.username}：不再发送 PitWatch 邮件通知。"
        f"{user.username} will get no more PitWatch mail; sign in to turn it on again.",
        200,
    )


@router.get("/unsubscribe", response_class=HTMLResponse, responses=_PAGE)  # type: ignore[arg-type]
def unsubscribe_link(db: DB, token: str = Token) -> HTMLResponse:
    """The page of a mail's unsubscribe link: a button that turns the mail off (a GET changes
    nothing, so mail scanners that open links do not unsubscribe anyone)."""
    user = notify_prefs.user_of_token(db, token)
    if user is None:
        return _unknown()
    return _page(
        "退订 PitWatch 邮件 / Unsubscribe from PitWatch mail",
        f"{user.username}：点击下面的按钮，不再接收 PitWatch 邮件通知。"
        f"{user.username}: press the button to get no more PitWatch mail.",
        200,
        confirm_token=token,
    )


@router.post("/unsubscribe", response_class=HTMLResponse, responses=_PAGE)  # type: ignore[arg-type]
def unsubscribe_one_click(db: DB, token: str = Token) -> HTMLResponse:
    """Turn the mail off: the page's button, and RFC 8058 one-click (List-Unsubscribe-Post)."""
    return _unsubscribe(db, token)
