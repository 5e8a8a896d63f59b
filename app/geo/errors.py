"""The error type of the geo package."""

from __future__ import annotations


class GeoError(ValueError):
    """Input that geometry cannot use; `field` names where the problem is."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
