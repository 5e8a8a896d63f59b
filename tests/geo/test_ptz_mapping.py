"""The PTZ mapping: ONVIF normalised readings to native degrees, checked against the linear
formulas and numpy's interpolation written out here."""

from __future__ import annotations

import numpy as np
import pytest

from app.geo.errors import GeoError
from app.geo.ptz_mapping import AxisMap, PtzMapping, TablePoint, fit_axis


def test_default_linear_spaces() -> None:
    m = PtzMapping()  # pan -1..1 = -180..180°, tilt -1..1 = -90..0°, zoom 0..1 = 1..30×
    for raw in (-1.0, -0.37, 0.0, 0.5, 1.0):
        pan, tilt, zoom = m.to_native(raw, raw, (raw + 1) / 2)
        assert pan == pytest.approx(180.0 * raw)
        assert tilt == pytest.approx(-90.0 + (raw + 1) / 2 * 90.0)
        assert zoom == pytest.approx(1.0 + (raw + 1) / 2 * 29.0)
        back = m.to_raw(pan, tilt, zoom)
        assert back[1:] == pytest.approx((raw, (raw + 1) / 2))
        assert (back[0] - raw) % 2.0 == pytest.approx(0.0, abs=1e-9) or abs(back[0] - raw) == 2
        # a full turn: +1 and -1 are the same direction


def test_a_reversed_tilt_axis_and_a_full_turn_pan() -> None:
    m = PtzMapping.from_spaces(pan_deg=(0.0, 360.0), tilt_deg=(45.0, -45.0))
    assert m.to_native(0.5, 0.2, 0.0)[:2] == pytest.approx((270.0, -9.0))
    # a pan of -90° is the same direction as 270°: the raw value is inside the range
    assert m.to_raw(-90.0, -9.0, 1.0)[:2] == pytest.approx((0.5, 0.2))


def test_readings_outside_the_declared_range_are_refused() -> None:
    m = PtzMapping()
    with pytest.raises(GeoError) as e:
        m.to_native(0.0, 1.2, 0.5)
    assert e.value.field == "ptz.tilt"
    with pytest.raises(GeoError):
        m.to_native(float("nan"), 0.0, 0.5)
    assert PtzMapping(space="degrees").to_native(250.0, -18.0, 3.0) == (250.0, -18.0, 3.0)


def test_a_table_interpolates_like_numpy() -> None:
    pts = [(-1.0, -170.0), (-0.2, -40.0), (0.3, 60.0), (1.0, 175.0)]
    ax = AxisMap(-1.0, 1.0, -170.0, 175.0, tuple(TablePoint(r, v) for r, v in pts))
    xs, ys = zip(*pts, strict=True)
    for raw in np.linspace(-1, 1, 17):
        assert ax.apply(float(raw), "pan") == pytest.approx(np.interp(raw, xs, ys))
        assert ax.invert(ax.apply(float(raw), "pan")) == pytest.approx(raw)
    with pytest.raises(ValueError):
        AxisMap(table=(TablePoint(0.0, 1.0), TablePoint(0.5, 3.0), TablePoint(1.0, 2.0)))


def test_the_fit_learns_sign_offset_and_scale() -> None:
    rng = np.random.default_rng(4)
    raw = rng.uniform(-1, 1, 12)
    native = 12.0 - 88.0 * raw + rng.normal(0, 0.01, 12)  # reversed, offset, scaled
    ax = fit_axis(raw, native, (-1.0, 1.0))
    assert ax.min == pytest.approx(12.0 + 88.0, abs=0.05)
    assert ax.max == pytest.approx(12.0 - 88.0, abs=0.05)
    tab = fit_axis(raw, native, (-1.0, 1.0), table=True)
    assert len(tab.table) == 12 and tab.apply(0.0, "tilt") == pytest.approx(12.0, abs=0.1)
    with pytest.raises(GeoError):
        fit_axis(np.array([0.1, 0.1]), np.array([3.0, 4.0]), (-1.0, 1.0))
