"""The demo's script and renderer: deterministic terrain, machines on their paths, cameras
dwelling and slewing between presets, machines sized by range and hidden by terrain."""

from __future__ import annotations

import numpy as np
import pytest

from app.demo.render import World, background, draw, look_at, view
from app.demo.scenario import CAMERAS, Machine, machines
from app.demo.simulator import PAN_S, SimCamera
from app.demo.terrain import BENCH_HEIGHT_M, make_terrain


@pytest.fixture(scope="module")
def world() -> World:
    """The demo world."""
    return World.build(make_terrain())


def test_terrain_is_deterministic_and_has_a_terraced_pit() -> None:
    a, b = make_terrain(7), make_terrain(7)
    assert np.array_equal(a.z, b.z) and not np.array_equal(a.z, make_terrain(8).z)
    pit = a.z[a.pit]
    assert a.pit.sum() > 1000
    # benches: the pit's heights cluster on 10 m steps above its floor
    steps = np.round((pit - pit.min()) / BENCH_HEIGHT_M, 2)
    assert np.mean(steps == np.round(steps)) > 0.9
    assert pit.max() - pit.min() >= 50 and np.mean(pit == pit.min()) > 0.05  # deep, a floor


def test_machines_ping_pong_and_loop() -> None:
    m = Machine("x", "excavator", [(0, 0), (100, 0)], 2.0)
    assert m.at(0) == (0.0, 0.0) and m.at(25) == (50.0, 0.0) and m.at(75) == (50.0, 0.0)
    loop = Machine("y", "truck", [(0, 0), (100, 0)], 2.0, loop=True)
    assert loop.at(75) == (50.0, 0.0) and loop.at(50) == (0.0, 0.0)
    ex1 = next(x for x in machines() if x.name == "EX-1")
    east = [ex1.at(t)[0] for t in range(0, 300, 5)]
    assert min(east) < 180 < max(east)  # it crosses Dongkeng's eastern boundary


def test_presets_dwell_then_slew_the_short_way() -> None:
    cam = SimCamera(CAMERAS[1], 1)
    p0, p1 = cam.spec.presets[0], cam.spec.presets[1]
    assert cam.preset_index(10.0) == (0, 10.0)
    assert cam.moving(10.0) is None
    half = cam.moving(p0.dwell_s + PAN_S / 2)
    assert half is not None
    dpan = (p1.pan - p0.pan + 180) % 360 - 180
    assert half.pan == pytest.approx((p0.pan + dpan / 2) % 360)
    assert half.zoom == pytest.approx((p0.zoom + p1.zoom) / 2)
    still = SimCamera(CAMERAS[0], 2)
    assert still.moving(1.0) is None  # one preset: it never moves


def test_machines_are_sized_by_range_and_hidden_by_terrain(world: World) -> None:
    spec = CAMERAS[0]
    m = Machine("x", "excavator", [(0, 0), (1, 0)], 1.0)

    def drawn_at(e: float, n: float, zoom: float = 2.0):  # type: ignore[no-untyped-def]
        v = view(world, spec, look_at(world, spec, e, n, zoom))
        img = background(world, v, scale=8)
        return draw(world, v, img, [(m, e, n)]), img

    (near,), _ = drawn_at(-800.0, 200.0)
    (far,), img = drawn_at(200.0, -400.0)
    width = lambda d: d.bbox[2] - d.bbox[0]  # noqa: E731
    range_near = np.hypot(-800 - spec.e, 200 - spec.n)
    range_far = np.hypot(200 - spec.e, -400 - spec.n)
    assert width(near) / width(far) == pytest.approx(range_far / range_near, rel=0.15)
    # drawn in the machine's colour where the box is
    x = int((far.bbox[0] + far.bbox[2]) / 2)
    y = int(far.bbox[3] - 1)
    assert tuple(img[y, x]) == m.colour
    # the pit floor under the near rim is out of sight from Tower A
    hidden, _ = drawn_at(-30.0, 20.0, zoom=4.0)
    assert hidden == []


def test_a_machine_at_the_edge_is_reported_clipped_to_the_picture(world: World) -> None:
    """A box partly past the picture's edge is cut to it (the server refuses boxes off the
    image, and the whole batch with them)."""
    spec = CAMERAS[0]
    m = Machine("x", "excavator", [(0, 0), (1, 0)], 1.0)
    p = look_at(world, spec, -800.0, 200.0, 2.0)
    full = None
    for k in range(400):  # turn left step by step until the machine leaves on the right
        v = view(world, spec, type(p)(p.pan - 0.05 * k, p.tilt, p.zoom))
        seen = draw(
            world, v, np.zeros((spec.height, spec.width, 3), np.uint8), [(m, -800.0, 200.0)]
        )
        if not seen:
            break
        (d,) = seen
        assert -0.5 <= d.bbox[0] < d.bbox[2] <= spec.width - 0.5
        assert -0.5 <= d.bbox[1] < d.bbox[3] <= spec.height - 0.5
        width = d.bbox[2] - d.bbox[0]
        full = full or width
        if width < 0.8 * full:
            assert d.bbox[2] == spec.width - 0.5  # cut at the edge, not moved
            return
    pytest.fail("the machine never reached the picture's right edge")
