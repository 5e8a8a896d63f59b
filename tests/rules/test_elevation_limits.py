"""Licence elevation limits (issue 19): reading licence text, ranges per part, and the
below_floor / above_ceiling relations with the vertical sigma (a metric toy world)."""

from __future__ import annotations

from datetime import date

import numpy as np
import pytest

from app.geo.pnpoly import Rings
from app.rules import elevations
from app.rules.incidents import family, level_of
from app.rules.kinds import ALARMING, AlarmKind, Level, Relation
from app.rules.relations import Area, classify

MINING = frozenset({"excavator"})
DAY = date(2026, 6, 1)


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("+320m至+180m", (180.0, 320.0)),
        ("+320～+180米", (180.0, 320.0)),
        ("320-180", (180.0, 320.0)),
        ("标高 +320 m 至 +180 m", (180.0, 320.0)),
        ("开采标高：+320m～+180m", (180.0, 320.0)),
        ("＋３２０米至＋１８０米", (180.0, 320.0)),  # full-width digits and signs
        ("+180m到+320m", (180.0, 320.0)),  # either order: the lower is the floor
        ("-50m至-120m", (-120.0, -50.0)),  # below sea level
        ("+20--35", (-35.0, 20.0)),
        ("1200.5 to 1100", (1100.0, 1200.5)),
        ("自+320m至+180m标高", (180.0, 320.0)),
    ],
)
def test_licence_range_text(text: str, want: tuple[float, float]) -> None:
    assert elevations.parse_range(text) == want


@pytest.mark.parametrize("text", ["", "+320m", "320至320", "abc至def", "320-180-100"])
def test_not_a_range(text: str) -> None:
    with pytest.raises(ValueError):
        elevations.parse_range(text)


def test_datum_note_only_for_1985() -> None:
    assert elevations.datum_note("1985国家高程基准") == elevations.DATUM_NOTE_1985
    assert elevations.datum_note("1985 National Height Datum") == elevations.DATUM_NOTE_1985
    assert "NOT converted" in elevations.DATUM_NOTE_1985
    assert elevations.datum_note("EGM2008") is None and elevations.datum_note(None) is None


def test_part_ranges_fall_back_per_bound() -> None:
    got = elevations.part_ranges(
        100.0, 300.0, [None, {"min_elevation_m": 150.0, "max_elevation_m": None}], 2
    )
    assert got == [(100.0, 300.0), (150.0, 300.0)]
    assert elevations.part_ranges(None, None, None, 3) == [(None, None)] * 3


def test_new_kinds_alarm_and_are_violations_of_their_own() -> None:
    for k in ("below_floor", "above_ceiling"):
        assert k in ALARMING and Relation(k) and AlarmKind(k)
        assert family(k) == k and level_of(k) == Level.VIOLATION


def _sq(x0: float, size: float) -> list[np.ndarray]:
    return [np.array([(x0, 0), (x0 + size, 0), (x0 + size, size), (x0, size)], float)]


def _lic(ranges: list[tuple[float | None, float | None]], **kw) -> Area:  # type: ignore[no-untyped-def]
    """Two 1000 m blocks (a MultiPolygon) at x 0 and x 2000, each with its range."""
    blocks = [_sq(0, 1000), _sq(2000, 1000)]
    allr = Rings.of([r for b in blocks for r in b])
    parts = tuple((Rings.of(b), rng) for b, rng in zip(blocks, ranges, strict=True))
    return Area(1, allr, allr, warning_band_m=50, part_ranges=parts, **kw)


def _run(xy, h, sz, lic, classes=None):  # type: ignore[no-untyped-def]
    p = np.array(xy, float)
    cov = np.tile(np.eye(2), (len(p), 1, 1))
    return classify(
        p[:, 0],
        p[:, 1],
        p[:, 0],
        p[:, 1],
        cov,
        classes or ["excavator"] * len(p),
        DAY,
        [lic],
        [],
        MINING,
        height=np.array(h, float),
        sigma_z=np.array(sz, float),
    )


def test_below_floor_and_above_ceiling_with_sigma() -> None:
    lic = _lic([(180.0, 320.0), (180.0, 320.0)])
    v = _run(
        [(500, 500)] * 6 + [(500, 980), (1500, 500), (500, 500)],
        [170.0, 176.0, 174.9, 330.0, 324.0, np.nan, 100.0, 100.0, 100.0],
        [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, np.nan],
        lic,
    )
    rel = [x.relation for x in v]
    assert rel == [
        "below_floor",  # 10 m below, sigma 5
        "inside",  # 4 m below: within sigma, not
        "below_floor",  # 5.1 m below
        "above_ceiling",
        "inside",
        "inside",  # height unknown: the horizontal relation
        "below_floor",  # near the boundary but below the floor: the violation wins
        "cross_border",  # outside the licence: the horizontal relation
        "below_floor",  # sigma unknown counts as 0
    ]
    assert v[0].mine_id == 1 and v[0].elevation_excess_m == pytest.approx(10.0)
    assert v[0].distance_m == pytest.approx(-500.0)  # stays the horizontal distance
    assert v[3].elevation_excess_m == pytest.approx(10.0)
    assert "10.0 m below the licence floor +180 m" in (v[0].reason or "")
    assert v[1].elevation_excess_m is None


def test_each_part_its_own_floor() -> None:
    lic = _lic([(180.0, None), (100.0, None)])
    v = _run([(500, 500), (2500, 500)], [150.0, 150.0], [2.0, 2.0], lic)
    assert [x.relation for x in v] == ["below_floor", "inside"]


def test_expired_licence_and_ignored_classes_stay() -> None:
    lic = _lic([(180.0, 320.0)] * 2, valid_to=date(2025, 1, 1))
    assert _run([(500, 500)], [100.0], [1.0], lic)[0].relation == "expired_licence"
    lic = _lic([(180.0, 320.0)] * 2)
    assert _run([(500, 500)], [100.0], [1.0], lic, ["truck"])[0].relation == "ignored"


def test_no_height_given_is_the_old_rule() -> None:
    lic = _lic([(180.0, 320.0)] * 2)
    p = np.array([[500.0, 500.0]])
    v = classify(
        p[:, 0], p[:, 1], p[:, 0], p[:, 1], np.eye(2)[None], ["excavator"], DAY, [lic], [], MINING
    )
    assert v[0].relation == "inside"


@pytest.mark.parametrize("text", ["-50-120", "-50 - 120", "-50m-120m", "－50－120"])
def test_a_hyphen_after_a_negative_number_is_ambiguous(text: str) -> None:
    with pytest.raises(ValueError, match="至, ~ or 'to'"):
        elevations.parse_range(text)


@pytest.mark.parametrize(
    ("text", "want"),
    [("-50--120", (-120.0, -50.0)), ("-50-+120", (-50.0, 120.0)), ("-50至120", (-50.0, 120.0))],
)
def test_negative_ranges_said_plainly(text: str, want: tuple[float, float]) -> None:
    assert elevations.parse_range(text) == want


def test_only_a_surely_inside_position_breaks_the_floor() -> None:
    from app.rules.relations import Verdict, _vertical

    lic = _lic([(180.0, 320.0)] * 2)
    # straddling the boundary (sigma 30 m, 10 m inside): uncertain stays, even 80 m deep
    p = np.array([[500.0, 990.0]])
    v = classify(
        p[:, 0],
        p[:, 1],
        p[:, 0],
        p[:, 1],
        np.eye(2)[None] * 900.0,
        ["excavator"],
        DAY,
        [lic],
        [],
        MINING,
        height=np.array([100.0]),
        sigma_z=np.array([1.0]),
    )
    assert v[0].relation == "uncertain" and v[0].p_outside == pytest.approx(0.369, abs=1e-3)
    # a near_boundary verdict keeps its relation unless p_outside < 0.05
    for p_out, want in ((0.05, "near_boundary"), (0.2, "near_boundary"), (0.049, "below_floor")):
        near = Verdict("near_boundary", 1, None, -10.0, p_out)
        assert _vertical(near, [lic], 500.0, 990.0, 100.0, 1.0).relation == want
