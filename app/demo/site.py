"""Create (or find) the demo site through the public HTTP API with an admin key."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import datetime

import httpx

from app.demo.render import World
from app.demo.scenario import CAMERAS, ELEVATIONS, MINES, ZONE, lonlat
from app.demo.towers import MAPPING
from app.geo.local import REFRACTION_K

DEM_NAME = "Demo terrain (procedural)"
SURVEY_NAME = "Beiling drone survey"


@dataclass(frozen=True)
class SiteIds:
    """Server ids of the demo's DEM, mines, zone and cameras (in scenario order)."""

    dem_id: int
    mine_ids: list[int]
    zone_id: int
    camera_ids: list[int]
    survey_id: int | None = None  # the newer survey patch of the DEM, when uploaded
    notes: list[str] = field(default_factory=list)  # what the server did not take


def _ok(r: httpx.Response) -> dict:  # type: ignore[type-arg]
    if r.status_code >= 300:
        raise RuntimeError(
            f"{r.request.method} {r.request.url.path}: {r.status_code} {r.text[:300]}"
        )
    return r.json()  # type: ignore[no-any-return]


def _by_name(c: httpx.Client, path: str) -> dict[str, dict]:  # type: ignore[type-arg]
    return {x["name"]: x for x in _ok(c.get(path, params={"limit": 500}))["items"]}


def ensure_site(
    c: httpx.Client,
    world: World,
    survey_at: datetime | None = None,
    log: Callable[[str], None] = lambda _: None,
) -> SiteIds:
    """The demo site on this server, created where missing (existing parts are reused).
    With `survey_at` and a world that has a newer survey, the survey is uploaded as a patch
    of the cameras' DEM flown then; without it, a stored patch is removed (a stale DEM)."""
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
    notes: list[str] = []
    survey_id = _ensure_survey(c, dem_id, world, survey_at, notes)
    mines = _by_name(c, "/api/v1/mines")
    mine_ids = []
    for m in MINES:
        got = mines.get(m["name"]) or _ok(c.post("/api/v1/mines", json=m))
        _ensure_elevations(c, got, notes)
        mine_ids.append(got["id"])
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
    for note in notes:
        log(f"  note: {note}")
    return SiteIds(dem_id, mine_ids, zone_id, camera_ids, survey_id, notes)


def _ensure_elevations(c: httpx.Client, mine: dict, notes: list[str]) -> None:  # type: ignore[type-arg]
    """Give a mine its licence's elevation range (scenario.ELEVATIONS) where it lacks it."""
    want = ELEVATIONS.get(mine["name"])
    if not want or all(mine.get(k) == v for k, v in want.items()):
        return
    r = c.put(f"/api/v1/mines/{mine['id']}", json=want)
    if r.status_code >= 300:
        notes.append(f"{mine['name']}: elevation range not accepted ({r.status_code})")


def _ensure_survey(
    c: httpx.Client, dem_id: int, world: World, at: datetime | None, notes: list[str]
) -> int | None:
    """The newer survey as a patch of the DEM (uploaded when missing); with `at` None, a
    stored one is deleted so the cameras cast on the stale DEM."""
    if world.survey is None:
        return None
    r = c.get(f"/api/v1/dems/{dem_id}/surveys")
    if r.status_code == 404:
        notes.append("the server has no survey patches (POST /dems/{id}/surveys)")
        return None
    stored = [x for x in _ok(r)["items"] if x["name"] == SURVEY_NAME]
    if at is None:
        for x in stored:
            _ok_empty(c.delete(f"/api/v1/dems/{x['id']}"))
        return None
    if stored:
        return int(stored[0]["id"])
    made = c.post(
        f"/api/v1/dems/{dem_id}/surveys",
        data={"name": SURVEY_NAME, "surveyed_at": at.isoformat(), "height_sigma_m": "0.3"},
        files={"file": ("survey.tif", world.survey, "image/tiff")},
    )
    return int(_ok(made)["id"])


def _ok_empty(r: httpx.Response) -> None:
    """Raise on an error answer without a body to read."""
    if r.status_code >= 300:
        raise RuntimeError(f"{r.request.method} {r.request.url.path}: {r.status_code}")
