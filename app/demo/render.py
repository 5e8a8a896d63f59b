"""Frames of the demo site as a tower camera sees them: the DEM ray cast per pixel and
shaded, equipment drawn where it stands, sized by range and hidden behind terrain."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import map_coordinates

from app.demo.scenario import CameraSpec, Machine, Preset, aim, lonlat, utm
from app.demo.terrain import Terrain
from app.geo.camera import CameraModel, Intrinsics, Mount
from app.geo.dem import DemGrid, prepare_dem
from app.geo.georef import Site, project
from app.geo.local import REFRACTION_K, LocalFrame
from app.geo.raycast import LOCATED
from app.geo.raycast import Terrain as CastTerrain

SUN = np.array([0.55, -0.45, 0.70])  # from the south-east, 45° up
SUN = SUN / np.linalg.norm(SUN)
SKY_TOP, SKY_LOW = np.array([205.0, 150.0, 95.0]), np.array([235.0, 215.0, 200.0])  # BGR


@dataclass(frozen=True)
class World:
    """The terrain the cameras see (the truth), the DEM the server is given as the cameras'
    (the same, or last year's), a newer survey patch, and the shading inputs."""

    heights: Terrain
    tiff: bytes  # the GeoTIFF the server is given as the cameras' DEM
    grid: DemGrid
    cast: CastTerrain
    normal_z: np.ndarray  # (rows, cols) cosine of the sun angle, float32
    pit: np.ndarray  # float32 1 where dug
    texture: np.ndarray  # float32 0..1 ground tone
    base: Terrain | None = None  # the DEM as surveyed last year (None: `heights`)
    survey: bytes | None = None  # the newer survey patch (GeoTIFF), when there is one

    @staticmethod
    def build(heights: Terrain, base: Terrain | None = None, survey: bytes | None = None) -> World:
        """Prepare the true terrain exactly as an upload would be prepared (rendering and
        the machines' heights use it); `base`: the older DEM the server is given."""
        tiff = heights.geotiff()
        grid = prepare_dem(tiff).grid
        z = grid.heights.astype(float)
        gy, gx = np.gradient(z, heights.cell_m)
        normal = np.dstack([-gx, gy, np.ones_like(z)])  # rows run south: d/dnorth = -gy
        normal /= np.linalg.norm(normal, axis=2, keepdims=True)
        rng = np.random.default_rng(3)
        tex = cv2.GaussianBlur(rng.random(z.shape), (0, 0), 2.0)
        tex = (tex - tex.min()) / (np.ptp(tex) or 1.0)
        return World(
            heights,
            tiff if base is None else base.geotiff(),
            grid,
            CastTerrain.from_grid(grid),
            np.clip(normal @ SUN, 0, 1).astype(np.float32),
            heights.pit.astype(np.float32),
            tex.astype(np.float32),
            base,
            survey,
        )

    def ground(self, e: float, n: float) -> float:
        """DEM height at a local place."""
        x, y = utm(e, n)
        return float(self.grid.sample(np.array([x]), np.array([y]))[0])


@dataclass(frozen=True)
class View:
    """One camera at one preset: site and camera model."""

    spec: CameraSpec
    preset: Preset
    site: Site
    model: CameraModel


def camera_height(world: World, spec: CameraSpec) -> float:
    """Mast top in the DEM datum (the server computes the same)."""
    return world.ground(spec.e, spec.n) + spec.mast_m


def look_at(world: World, spec: CameraSpec, e: float, n: float, zoom: float) -> Preset:
    """The PTZ that puts the ground at a place in the middle of the picture."""
    drop = camera_height(world, spec) - world.ground(e, n)
    dist = math.hypot(e - spec.e, n - spec.n)
    return Preset(aim(spec.e, spec.n, e, n), -math.degrees(math.atan2(drop, dist)), zoom)


def intrinsics(spec: CameraSpec) -> Intrinsics:
    """The simulated lens: linear zoom, no distortion."""
    return Intrinsics.linear(spec.fx1, spec.fx1, (spec.width - 1) / 2, (spec.height - 1) / 2)


def view(
    world: World,
    spec: CameraSpec,
    preset: Preset,
    max_range_m: float = 8000.0,
    pose_error: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> View:
    """The site and camera model of a camera at a preset; `pose_error` (Δpan, Δtilt, Δroll
    degrees) makes the camera truly mounted as Mount(Δpan, Δtilt, Δroll) while the server
    believes Mount(): frames drawn with it show a drifted camera."""
    lon, lat = lonlat(spec.e, spec.n)
    frame = LocalFrame.build(world.grid, lat, lon, max_range_m)
    site = Site(
        world.cast, frame, camera_height(world, spec), REFRACTION_K, max_range_m=max_range_m
    )
    pan_err, tilt_err, roll_err = (float(a) for a in pose_error)
    model = CameraModel.at_ptz(
        intrinsics(spec),
        Mount(azimuth_offset_deg=pan_err, tilt_offset_deg=tilt_err, roll_deg=roll_err),
        preset.pan,
        preset.tilt,
        preset.zoom,
        spec.width,
        spec.height,
    )
    return View(spec, preset, site, model)


def background(world: World, v: View, scale: int = 2) -> np.ndarray:
    """The terrain and sky (BGR, full size), cast at 1/scale resolution and enlarged."""
    w, h = v.spec.width // scale, v.spec.height // scale
    uu, vv = np.meshgrid(np.arange(w), np.arange(h))
    uv = np.column_stack(
        [uu.ravel() * scale + (scale - 1) / 2, vv.ravel() * scale + (scale - 1) / 2]
    )
    rays = v.model.pixels_to_rays(uv)
    res = v.site.cast(rays)
    hit = res.status == LOCATED
    img = np.empty((len(uv), 3))
    up = np.clip(rays[:, 2] * 4 + 0.3, 0, 1)[:, None]
    img[:] = SKY_LOW * (1 - up) + SKY_TOP * up
    at = np.vstack([res.row[hit], res.col[hit]])

    def sample(a: np.ndarray) -> np.ndarray:
        return map_coordinates(a, at, order=1, mode="nearest")

    light = 0.35 + 0.65 * sample(world.normal_z)
    pit = sample(world.pit) > 0.5
    tone = sample(world.texture)[:, None]
    grass = np.array([70.0, 130.0, 95.0]) * (0.85 + 0.3 * tone)
    rock = np.array([120.0, 150.0, 175.0]) * (0.9 + 0.2 * tone)
    base = np.where(pit[:, None], rock, grass)
    shaded = base * light[:, None]
    haze = (1 - np.exp(-res.distance[hit] / 7000.0))[:, None]
    img[hit] = shaded * (1 - haze) + SKY_LOW * haze
    small = np.clip(img, 0, 255).astype(np.uint8).reshape(h, w, 3)
    return cv2.resize(small, (v.spec.width, v.spec.height), interpolation=cv2.INTER_LINEAR)


@dataclass(frozen=True)
class Drawn:
    """A machine as it appears in a frame: its box and true place."""

    machine: Machine
    bbox: tuple[float, float, float, float]
    lon: float
    lat: float


def draw(
    world: World, v: View, img: np.ndarray, places: list[tuple[Machine, float, float]]
) -> list[Drawn]:
    """Draw the machines at their places onto `img` (in place); the ones visible."""
    out: list[Drawn] = []
    order = []
    for m, e, n in places:
        lon, lat = lonlat(e, n)
        g = world.ground(e, n)
        pr = project(
            v.site,
            v.model,
            np.array([lon, lon]),
            np.array([lat, lat]),
            np.array([g, g + m.size_m[1]]),
        )
        if not (pr.in_frame[0] and pr.visible[0]):
            continue
        order.append((pr.depth[0], m, lon, lat, pr.uv))
    for _depth, m, lon, lat, uv in sorted(order, key=lambda t: -t[0]):  # far ones first
        (u0, v0), (_, v1) = uv
        height_px = max(v0 - v1, 2.0)
        width_px = max(height_px * m.size_m[0] / m.size_m[1], 3.0)
        x1, x2 = u0 - width_px / 2, u0 + width_px / 2
        y1, y2 = v0 - height_px, v0
        p1 = (int(round(x1)), int(round(y1)))
        p2 = (int(round(x2)), int(round(y2)))
        cv2.rectangle(img, p1, p2, m.colour, thickness=-1)
        cab = (int(round(x1 + width_px * 0.55)), int(round(y1 - height_px * 0.35)))
        cv2.rectangle(img, cab, (p2[0], p1[1]), tuple(int(c * 0.7) for c in m.colour), -1)
        cv2.rectangle(img, (p1[0], cab[1]), p2, (20, 20, 20), 1)
        # a detector reports the part in the picture (a box past the edge is refused);
        # pixel centres are integers, so the picture's edges are at -0.5 and size - 0.5
        w, h = v.spec.width - 0.5, v.spec.height - 0.5
        box = (max(x1, -0.5), max(y1 - height_px * 0.35, -0.5), min(x2, w), min(y2, h))
        if box[2] - box[0] >= 1 and box[3] - box[1] >= 1:
            out.append(Drawn(m, box, lon, lat))
    return out


def world_for(seed: int = 7, dug: bool = False) -> World:
    """The demo world for a seed; `dug`: the second pass, where the cameras see the site as
    the newest survey shows it (`make_survey`: Beiling's deep bench and cut) while their DEM
    is last year's, and the survey is a patch over Beiling (`SURVEY_WINDOW`)."""
    from app.demo.terrain import SURVEY_WINDOW, make_survey, make_terrain

    base = make_terrain(seed)
    if not dug:
        return World.build(base)
    now = make_survey(base)
    return World.build(now, base, now.geotiff(SURVEY_WINDOW))
