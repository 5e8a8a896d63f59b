"""The demo site's script: licences, a restricted zone, two tower cameras and equipment
moving along paths. Places are metres east/north of the terrain's centre (UTM grid)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pyproj import Transformer

from app.demo.terrain import CENTRE_LONLAT, CRS

_TO_UTM = Transformer.from_crs("EPSG:4326", CRS, always_xy=True)
_TO_WGS = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)
_CX, _CY = _TO_UTM.transform(*CENTRE_LONLAT)


def utm(e: float, n: float) -> tuple[float, float]:
    """Grid coordinates (EPSG:32650) of a place `e`, `n` metres from the centre."""
    return _CX + e, _CY + n


def lonlat(e: float, n: float) -> tuple[float, float]:
    """WGS84 lon/lat of a place `e`, `n` metres from the centre."""
    lon, lat = _TO_WGS.transform(_CX + e, _CY + n)
    return float(lon), float(lat)


def polygon(points: list[tuple[float, float]]) -> dict[str, object]:
    """A GeoJSON Polygon from local metres (closed)."""
    ring = [list(lonlat(e, n)) for e, n in points]
    return {"type": "Polygon", "coordinates": [[*ring, ring[0]]]}


def rect(e0: float, n0: float, e1: float, n1: float) -> dict[str, object]:
    """An axis-aligned rectangle as a GeoJSON Polygon."""
    return polygon([(e0, n0), (e1, n0), (e1, n1), (e0, n1)])


MINES = (
    {
        "name": "Dongkeng quarry",
        "licence_no": "GZ-2024-017",
        "valid_from": "2024-01-01",
        "valid_to": "2030-12-31",
        # the pit's eastern benches lie outside: the licence ends at 180 m east
        "licensed_area": polygon([(-330, -270), (180, -270), (180, 120), (60, 270), (-330, 270)]),
    },
    {
        "name": "Xishan quarry",
        "licence_no": "GZ-2015-004",
        "valid_from": "2015-03-01",
        "valid_to": "2022-02-28",  # expired
        "licensed_area": rect(-1120, -720, -700, -330),
    },
    {
        "name": "Beiling sand pit",
        "licence_no": "GZ-2023-031",
        "valid_from": "2023-06-01",
        "valid_to": "2029-05-31",
        "licensed_area": rect(480, -520, 860, -180),
    },
)
# the licences' elevation ranges (开采标高), set on the site after the mines: Beiling may dig
# down to +175 m (its ground lies at +181 m and above; the newest survey shows a bench at +167)
ELEVATIONS = {
    "Beiling sand pit": {
        "min_elevation_m": 175.0,
        "max_elevation_m": 240.0,
        "vertical_datum": "1985 National Height Datum",
    },
}
ZONE = {
    "name": "Reservoir protection zone",
    "description": "no excavation within the drinking-water catchment",
    "area": polygon([(-260, 380), (260, 360), (300, 620), (-240, 640)]),
}


@dataclass(frozen=True)
class Preset:
    """A PTZ preset and how long the camera dwells there (s)."""

    pan: float
    tilt: float
    zoom: float
    dwell_s: float = 45.0


@dataclass(frozen=True)
class CameraSpec:
    """A simulated tower camera."""

    name: str
    e: float
    n: float
    mast_m: float
    presets: tuple[Preset, ...]
    width: int = 1280
    height: int = 720
    fx1: float = 1100.0
    mines: tuple[int, ...] = (0, 1, 2)


def aim(cam_e: float, cam_n: float, e: float, n: float) -> float:
    """Pan (azimuth, degrees from grid north, clockwise) from a camera to a place."""
    return math.degrees(math.atan2(e - cam_e, n - cam_n)) % 360.0


CAMERAS = (
    CameraSpec(
        "Tower A (Laoshan hill)",
        -900.0,
        700.0,
        35.0,
        (Preset(aim(-900, 700, 90, -10), -11.5, 2.4, 1e9),),
    ),
    CameraSpec(
        "Tower B (Fenghuang hill)",
        1000.0,
        500.0,
        30.0,
        (
            Preset(aim(1000, 500, 150, 0), -9.5, 1.8),
            Preset(aim(1000, 500, 600, -300), -10.0, 1.4),
            Preset(aim(1000, 500, -900, -520), -5.0, 2.6),
        ),
    ),
)


@dataclass
class Machine:
    """Equipment moving along waypoints (ping-pong or loop) at a speed."""

    name: str
    cls: str
    path: list[tuple[float, float]]
    speed: float  # m/s
    size_m: tuple[float, float] = (8.0, 4.0)  # width, height
    colour: tuple[int, int, int] = (40, 200, 255)  # BGR
    loop: bool = False
    phase_s: float = 0.0
    _lengths: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = np.asarray(self.path, float)
        self._lengths = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])

    def at(self, t: float) -> tuple[float, float]:
        """Where the machine is `t` seconds into the script (local metres)."""
        total = float(self._lengths[-1])
        s = (t + self.phase_s) * self.speed
        if self.loop:
            s %= total
        else:
            s %= 2 * total
            s = s if s <= total else 2 * total - s
        pts = np.asarray(self.path, float)
        e = float(np.interp(s, self._lengths, pts[:, 0]))
        n = float(np.interp(s, self._lengths, pts[:, 1]))
        return e, n


HAUL_ROAD = [(-40.0, 0.0), (90.0, -90.0), (220.0, -150.0), (420.0, -230.0), (520.0, -120.0)]


def machines() -> list[Machine]:
    """The scripted equipment."""
    return [
        # works its way east across the licence boundary (180 m east) and back
        Machine("EX-1", "excavator", [(130, 20), (250, 45)], 0.9, phase_s=40.0),
        # two trucks on the haul road from the pit floor out of the licence to a dump
        *(
            Machine(name, "truck", HAUL_ROAD, 6.0, (9.0, 4.0), (30, 120, 255), phase_s=phase)
            for name, phase in (("TR-1", 0.0), ("TR-2", 55.0))
        ),
        # digging inside the expired licence
        Machine("EX-2", "excavator", [(-930, -540), (-870, -500)], 0.5),
        # legal work inside the valid licence
        Machine("BD-1", "bulldozer", [(-160, -110), (-90, -60)], 1.2, (7.0, 3.5), (60, 180, 230)),
        # on Beiling's new deep bench, under the licence floor (app/demo/terrain.DIGS): both
        # towers see it (Tower B at its second preset), 2.0 and 1.0 km away
        Machine("EX-3", "excavator", [(750, -490), (805, -482)], 0.5, colour=(40, 230, 255)),
    ]
