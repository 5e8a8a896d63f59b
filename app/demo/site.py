"""Create (or find) the demo site through the public HTTP API with an admin key."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import httpx

from app.demo.render import World
from app.demo.scenario import CAMERAS, MINES, ZONE, lonlat
from app.demo.towers import MAPPING
from app.geo.local import REFRACTION_K

DEM_NAME = "Demo terrain (procedural)"


@dataclass(frozen=True)
class SiteIds:
    """Server ids of the demo's DEM, mines, zone and cameras (in scenario order)."""

    dem_id: int
    mine_ids: list[int]
    zone_id: int
    camera_ids: list[int]


def _ok(r: httpx.Response) -> dict:  # type: ignore[type-arg]
    if r.status_code >= 300:
        raise RuntimeError(
            f"{r.request.method} {r.request.url.path}: {r.status_code} {r.text[:300]}"
        )
    return r.json()  # type: ignore[no-any-return]


def _by_name(c: httpx.Client, path: str) -> dict[str, dict]:  # type: ignore[type-arg]
    return {x["name"]: x for x in _ok(c.get(path, params={"limit": 500}))["items"]}


def ensure_site(c: httpx.Client, world: World) -> SiteIds:
    """The demo site on this server, created where missing (existing parts are reused)."""
    dems = _by_name(c, "/api/v1/dems")
    if DEM_NAME in dems:
        dem_id = dems[DEM_NAME]["id"]
    else:
        dem_id = _ok(
            c.post(
                "/api/v1/dems",
                data={"name": DEM_NAME, "height_sigma_m": "2"},
                files={"file": ("demo.tif", world.tiff, "image/tiff")},
            )
        )["id"]
    mines = _by_name(c, "/api/v1/mines")
    mine_ids = [
        mines[m["name"]]["id"] if m["name"] in mines else _ok(c.post("/api/v1/mines", json=m))["id"]
        for m in MINES
    ]
    zones = _by_name(c, "/api/v1/restricted-zones")
    zone_id = (
        zones[ZONE["name"]]["id"]
        if ZONE["name"] in zones
        else _ok(c.post("/api/v1/restricted-zones", json=ZONE))["id"]
    )
    cams = _by_name(c, "/api/v1/cameras")
    camera_ids = []
    for spec in CAMERAS:
        if spec.name in cams:
            camera_ids.append(cams[spec.name]["id"])
            continue
        lon, lat = lonlat(spec.e, spec.n)
        cam = _ok(
            c.post(
                "/api/v1/cameras",
                json={
                    "name": spec.name,
                    "latitude": lat,
                    "longitude": lon,
                    "mast_height_m": spec.mast_m,
                    "image_width": spec.width,
                    "image_height": spec.height,
                    "dem_id": dem_id,
                    "mine_ids": [mine_ids[i] for i in spec.mines],
                    "max_range_m": 8000,
                },
            )
        )
        _ok(
            c.post(
                f"/api/v1/cameras/{cam['id']}/calibrations",
                json={
                    "intrinsics": {
                        "model": "linear_zoom",
                        "fx1": spec.fx1,
                        "fy1": spec.fx1,
                        "cx": (spec.width - 1) / 2,
                        "cy": (spec.height - 1) / 2,
                        "dist": [0, 0, 0, 0, 0],
                    },
                    "refraction_k": REFRACTION_K,
                    "pixel_sigma_px": 1.0,
                    "calibration_sigma_deg": 0.02,
                    # the tower heads report ONVIF generic values (app/demo/towers.py)
                    "ptz_mapping": asdict(MAPPING),
                },
            )
        )
        patrol = {
            "presets": [
                {
                    "name": f"P{i + 1}",
                    "pan": p.pan,
                    "tilt": p.tilt,
                    "zoom": p.zoom,
                    "dwell_s": min(p.dwell_s, 86400.0),
                }
                for i, p in enumerate(spec.presets)
            ],
            "enabled": True,
            "resume_after_s": 120.0,
        }
        _ok(c.put(f"/api/v1/cameras/{cam['id']}/patrol", json=patrol))
        camera_ids.append(cam["id"])
    return SiteIds(dem_id, mine_ids, zone_id, camera_ids)
