"""Licence validity: both end days included, an open end unbounded."""

from __future__ import annotations

from datetime import date

import pytest

from app.rules.licences import valid_on

D = date(2024, 6, 1)


@pytest.mark.parametrize(
    ("valid_from", "valid_to", "day", "expected"),
    [
        (None, None, D, True),
        (D, D, D, True),  # a one-day licence holds on that day
        (D, None, date(2024, 5, 31), False),
        (None, D, date(2024, 6, 2), False),
        (date(2020, 1, 1), date(2030, 1, 1), D, True),
        (date(2020, 1, 1), date(2023, 12, 31), D, False),
    ],
)
def test_valid_on(
    valid_from: date | None, valid_to: date | None, day: date, expected: bool
) -> None:
    """The licence is valid from its first to its last day, inclusive."""
    assert valid_on(valid_from, valid_to, day) is expected
