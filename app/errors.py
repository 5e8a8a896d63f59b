"""Domain errors raised by services and repositories; the API maps each to an HTTP status."""

from __future__ import annotations

from collections.abc import Sequence


class ServiceError(Exception):
    """Base of use-case errors."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class NotFoundError(ServiceError):
    """The resource does not exist (404)."""


class ConflictError(ServiceError):
    """The change conflicts with stored state (409)."""


class InvalidError(ServiceError):
    """Input is invalid (422); `loc` names the field."""

    def __init__(self, message: str, loc: Sequence[str | int] = ()) -> None:
        super().__init__(message)
        self.loc = list(loc)


class AuthError(ServiceError):
    """Not authenticated (401)."""


class ForbiddenError(ServiceError):
    """Authenticated but not allowed (403)."""


class RateLimitedError(ServiceError):
    """Too many attempts (429)."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class UnavailableError(ServiceError):
    """A dependency such as the database is down for now (503 with Retry-After)."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


def loc_of(field: str | None) -> list[str | int]:
    """Split a dotted/indexed field name like 'a.coordinates[0][3]' into a loc list."""
    if not field:
        return []
    out: list[str | int] = []
    for part in field.replace("]", "").split("."):
        head, *idx = part.split("[")
        if head:
            out.append(head)
        out.extend(int(i) if i.lstrip("-").isdigit() else i for i in idx)
    return out
