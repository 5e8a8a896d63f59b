"""The relation rules of DESIGN.md §6 on a local metric plane (lon/lat = metres here)."""

from __future__ import annotations

from datetime import date

import numpy as np

from app.geo.pnpoly import Rings
from app.rules.relations import Area, classify

MINING = frozenset({"excavator", "bulldozer"})
DAY = date(2026, 6, 1)


def _sq(x0: float, y0: float, size: float) -> list[np.ndarray]:
    """A square ring."""
    return [np.array([(x0, y0), (x0 + size, y0), (x0 + size, y0 + size), (x0, y0 + size)], float)]


def _area(i: int, rings: list[np.ndarray], **kw) -> Area:  # type: ignore[no-untyped-def]
    """An area whose lon/lat and local frames coincide (a metric toy world)."""
    r = Rings.of(rings)
    return Area(i, r, r, **kw)


def _run(
    xy: list[tuple[float, float]],
    sigma: float = 0.0,
    classes: list[str] | None = None,
    licences: list[Area] | None = None,
    zones: list[Area] | None = None,
):  # type: ignore[no-untyped-def]
    """Classify points with isotropic sigma."""
    p = np.array(xy, float)
    cov = np.tile(np.eye(2) * sigma**2, (len(p), 1, 1))
    return classify(
        p[:, 0],
        p[:, 1],
        p[:, 0],
        p[:, 1],
        cov,
        classes or ["excavator"] * len(p),
        DAY,
        licences if licences is not None else LIC,
        zones or [],
        MINING,
    )


LIC = [
    _area(1, _sq(0, 0, 1000), warning_band_m=50, cross_border_radius_m=300),
    _area(2, _sq(3000, 0, 1000), valid_to=date(2025, 1, 1)),
    _area(3, _sq(6000, 0, 1000), monitored=False),
]


def test_relations_and_distances() -> None:
    """inside, near_boundary, cross_border, illegal, expired; signed metres."""
    v = _run([(500, 500), (500, 980), (1200, 500), (2000, 500), (3500, 500), (6000 - 200, 500)])
    assert [x.relation for x in v] == [
        "inside",
        "near_boundary",
        "cross_border",
        "illegal_mining",
        "expired_licence",
        "illegal_mining",
    ]
    assert v[0].distance_m == -500 and v[1].distance_m == -20 and v[2].distance_m == 200
    assert v[2].mine_id == 1 and v[4].mine_id == 2
    assert v[5].mine_id is None  # mine 3 is near but not monitored: no cross-border claim
    assert v[0].p_outside == 0.0 and v[2].p_outside == 1.0


def test_uncertainty_straddling_the_boundary_is_uncertain() -> None:
    """10 m outside with a 20 m sigma is uncertain; with 2 m it is cross_border; p_outside
    follows the normal CDF."""
    wide = _run([(1010, 500)], sigma=20)[0]
    assert wide.relation == "uncertain" and abs(wide.p_outside - 0.6915) < 1e-3
    tight = _run([(1010, 500)], sigma=2)[0]
    assert tight.relation == "cross_border" and tight.p_outside > 0.999
    inner = _run([(990, 500)], sigma=20)[0]
    assert inner.relation == "uncertain" and abs(inner.p_outside - 0.3085) < 1e-3


def test_zones_first_for_every_class_and_trucks_ignored_elsewhere() -> None:
    """A truck in a restricted zone alarms; elsewhere it is ignored; a zone wins over a licence."""
    zones = [_area(9, _sq(400, 400, 200))]
    v = _run(
        [(500, 500), (100, 100), (500, 500)], classes=["truck", "truck", "excavator"], zones=zones
    )
    assert [x.relation for x in v] == ["restricted_zone", "ignored", "restricted_zone"]
    assert v[0].zone_id == 9


def test_holes_multipolygons_and_overlaps() -> None:
    """A hole is outside; a second part is inside; a valid licence wins over an expired one."""
    holed = _area(1, _sq(0, 0, 1000) + _sq(400, 400, 200), cross_border_radius_m=150)
    parts = _area(2, _sq(2000, 0, 100) + _sq(2500, 0, 100))
    old = _area(3, _sq(0, 0, 2000), valid_to=date(2020, 1, 1))
    v = _run([(500, 500), (2550, 50), (300, 300)], licences=[holed, parts, old])
    # in the hole: outside mine 1 but inside the expired licence 3 that covers everything
    assert v[0].relation == "expired_licence" and v[0].mine_id == 3
    assert v[1].relation == "inside" and v[1].mine_id == 2
    assert v[2].relation == "inside" and v[2].mine_id == 1
    solo = _run([(500, 500)], licences=[holed])[0]
    assert solo.relation == "cross_border" and solo.distance_m == 100
    assert _run([(5, 5)], licences=[])[0].relation == "illegal_mining"
