"""Sign-in, sign-out and who-am-I."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request, Response
from pydantic import Field

from app.api.deps import (
    CSRF_COOKIE,
    DB,
    SESSION_COOKIE,
    Reader,
    client_ip,
    get_principal,
    get_settings,
)
from app.api.schemas import In, Out
from app.errors import AuthError
from app.services import auth as auth_service
from app.services.auth import Principal
from app.services.login_limits import (
    LoginPolicy,
    prune_login_limits,
    release_login,
    reserve_login,
)

router = APIRouter(prefix="/auth", tags=["auth"])


class LoginIn(In):
    """Username and password."""

    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=1024)


class MeOut(Out):
    """The signed-in principal."""

    name: str
    kind: str
    scopes: list[str]
    role: str | None = None
    csrf_token: str | None = None


@router.post("/login", response_model=MeOut)
def login(body: LoginIn, request: Request, response: Response, db: DB) -> MeOut:
    """Check the password and start a session (HttpOnly cookie plus a CSRF token).

    429 with Retry-After when this user and address, the user or the address failed too often.
    """
    settings = get_settings(request)
    ip = client_ip(request)
    policy = LoginPolicy.from_settings(settings)
    reserve_login(db, body.username, ip, policy)  # counted (and committed) before the check
    user = auth_service.authenticate(db, body.username, body.password, ip)
    if user is None:
        db.commit()  # keep the record of the checked attempt
        raise AuthError("wrong username or password")
    release_login(db, body.username, ip)
    token, csrf = auth_service.start_session(db, user, settings.session_ttl_s)
    db.commit()
    prune_login_limits(db, policy)
    db.commit()
    common = {
        "max_age": settings.session_ttl_s,
        "secure": settings.cookie_secure,
        "samesite": "strict",
        "path": "/",
    }
    response.set_cookie(SESSION_COOKIE, token, httponly=True, **common)  # type: ignore[arg-type]
    response.set_cookie(CSRF_COOKIE, csrf, httponly=False, **common)  # type: ignore[arg-type]
    scopes = sorted(auth_service.ROLE_SCOPES[user.role])
    return MeOut(name=user.username, kind="user", scopes=scopes, role=user.role, csrf_token=csrf)


@router.post("/logout", status_code=204)
def logout(
    request: Request, response: Response, db: DB, _: Annotated[Principal, Depends(get_principal)]
) -> Response:
    """End the session of this cookie."""
    token = request.cookies.get(SESSION_COOKIE)
    if token:
        auth_service.end_session(db, token)
        db.commit()
    response = Response(status_code=204)
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    return response


@router.get("/me", response_model=MeOut)
def me(principal: Annotated[Principal, Depends(get_principal)]) -> MeOut:
    """Who is calling, with what scopes."""
    return MeOut(
        name=principal.name,
        kind=principal.kind,
        scopes=sorted(principal.scopes),
        role=principal.role,
        csrf_token=principal.csrf_token,
    )


class TileLayer(Out):
    """A base map tile layer."""

    name: str
    url: str = Field(description="an XYZ template, e.g. https://…/{z}/{x}/{y}.png")
    attribution: str


class UiConfig(Out):
    """What the dashboard needs to know besides the API."""

    tile_layers: list[TileLayer] = Field(description="besides the offline hillshade")
    resolve_undo_s: float = Field(description="seconds in which a resolution can be undone")
    time_zone: str | None = Field(
        default=None,
        description="IANA zone times are shown in (PITWATCH_SITE_TIMEZONE); null: the browser's",
    )


@router.get("/ui-config", response_model=UiConfig)
def ui_config(request: Request, _: Reader) -> dict[str, Any]:
    """What the dashboard needs: tile layers (besides the hillshade), the undo window, the zone."""
    settings = get_settings(request)
    return {
        "tile_layers": settings.tile_layer_list(),
        "resolve_undo_s": settings.resolve_undo_s,
        "time_zone": settings.site_timezone,
    }
