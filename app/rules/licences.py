"""When a mining licence is valid (DESIGN.md §6: a licence valid on the detection date)."""

from __future__ import annotations

from datetime import date


def valid_on(valid_from: date | None, valid_to: date | None, day: date) -> bool:
    """Whether a licence running from `valid_from` to `valid_to` (both days included, an
    open end unbounded) is valid on `day`."""
    return (valid_from is None or valid_from <= day) and (valid_to is None or day <= valid_to)
