"""Licensed areas and restricted zones near a batch, prepared in the camera's frame.

An STRtree over every area's bounding box picks the candidates near a batch's points, so
each point is tested against nearby polygons only. The tree is cached per process and
rebuilt when the mines or zones change (their count and newest `updated_at`, checked per
batch); prepared rings are cached per camera frame and area version.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.models import Camera, Mine, RestrictedZone
from app.geo.antimeridian import joined_rings
from app.geo.georef import Site
from app.geo.pnpoly import Rings
from app.geo.rings import geojson_polygons, geojson_rings
from app.rules import elevations
from app.rules.relations import Area

_lock = threading.Lock()
_tables: dict[str, Any] = {}
_prepared: OrderedDict[tuple[Any, ...], Area] = OrderedDict()


@dataclass(frozen=True)
class _Table:
    """One table's areas at one generation: rows by id and a tree of their boxes."""

    gen: tuple[Any, ...]
    rows: dict[int, dict[str, Any]]
    ids: list[int]
    tree: shapely.STRtree


def _table(
    session: Session,
    model: type,
    geom_attr: str,
    cols: tuple[str, ...],
    gen: tuple[Any, ...] | None = None,
) -> _Table:
    """Every area of a table (cached until its row count or newest update changes; `gen`
    is that pair when the caller has just read it)."""
    if gen is None:
        gen = tuple(session.execute(select(func.count(model.id), func.max(model.updated_at))).one())
    key = model.__tablename__
    with _lock:
        hit = _tables.get(key)
        if hit and hit.gen == gen:
            return hit
    names = ("id", "updated_at", geom_attr, *cols)
    rows = {
        r[0]: dict(zip(names, r, strict=True))
        for r in session.execute(select(*(getattr(model, n) for n in names)))
    }
    ids = list(rows)
    boxes = []
    for i in ids:
        allv = np.concatenate(geojson_rings(rows[i][geom_attr]))
        boxes.append(shapely.box(*allv.min(axis=0), *allv.max(axis=0)))
    table = _Table(gen, rows, ids, shapely.STRtree(boxes))
    with _lock:
        _tables[key] = table
    return table


def _near(table: _Table, lon: np.ndarray, lat: np.ndarray, pad_m: float) -> list[int]:
    """Ids of the areas whose bounding box is within pad_m of the points' envelope."""
    if not table.ids or not len(lon):
        return []
    dlat = pad_m / 111_320.0
    dlon = dlat / max(math.cos(math.radians(float(np.mean(lat)))), 0.01)
    env = shapely.box(lon.min() - dlon, lat.min() - dlat, lon.max() + dlon, lat.max() + dlat)
    return sorted(table.ids[i] for i in table.tree.query(env))


def _prepare(site: Site, key: tuple[Any, ...], gj: dict[str, Any], **kw: Any) -> Area:
    """An Area with lon/lat rings and rings in the camera's frame (cached)."""
    with _lock:
        if key in _prepared:
            return _prepared[key]
    rings = geojson_rings(gj)
    local = []
    for r in joined_rings(gj):  # parts cut at ±180° joined: the cut is no boundary
        e, n = site.frame.lonlat_to_enu(r[:, 0], r[:, 1])
        local.append(np.column_stack([e, n]))
    area = Area(lonlat=Rings.of(rings), local=Rings.of(local), **kw)
    with _lock:
        _prepared[key] = area
        while len(_prepared) > 4096:
            _prepared.popitem(last=False)
    return area


_MINE_COLS = ("valid_from", "valid_to", "warning_band_m", "cross_border_radius_m")
_RULE_COLS = (
    "alarm_inertia",
    "alarm_min_dwell_s",
    "suspected_excavator_alarms",
    *elevations.MINE_COLUMNS,
)


def part_ranges(row: dict[str, Any]) -> tuple[tuple[Rings, elevations.Range], ...]:
    """Each polygon part's lon/lat rings with the elevation range in force there (empty
    when the licence sets no limit)."""
    polys = geojson_polygons(row["licensed_area"])
    ranges = elevations.part_ranges(
        row["min_elevation_m"], row["max_elevation_m"], row["part_elevations"], len(polys)
    )
    if all(r == (None, None) for r in ranges):
        return ()
    return tuple((Rings.of(p), r) for p, r in zip(polys, ranges, strict=True))


def mine_rules(
    session: Session, gen: tuple[Any, ...] | None = None
) -> dict[int, tuple[int | None, float | None]]:
    """Each mine's own (alarm_inertia, alarm_min_dwell_s), from the cached mine table."""
    rows = _table(session, Mine, "licensed_area", _MINE_COLS + _RULE_COLS, gen).rows
    return {i: (r["alarm_inertia"], r["alarm_min_dwell_s"]) for i, r in rows.items()}


def excavator_hint_mines(session: Session, gen: tuple[Any, ...] | None = None) -> frozenset[int]:
    """The mines whose rule judges a suspected-excavator truck as an excavator (cached)."""
    rows = _table(session, Mine, "licensed_area", _MINE_COLS + _RULE_COLS, gen).rows
    return frozenset(i for i, r in rows.items() if r["suspected_excavator_alarms"])


def areas_near(
    session: Session,
    site: Site,
    cam: Camera,
    lon: np.ndarray,
    lat: np.ndarray,
    gens: tuple[tuple[Any, ...], tuple[Any, ...]] | None = None,
) -> tuple[list[Area], list[Area]]:
    """(licences, zones) that can matter for these located points; `gens` are the mine
    and zone tables' generations when the caller has just read them."""
    pad = max([m.cross_border_radius_m for m in cam.mines] + [500.0]) + 100.0
    frame_key = (site.frame.lat, site.frame.lon)
    monitored = {m.id for m in cam.mines}
    mines = _table(
        session, Mine, "licensed_area", _MINE_COLS + _RULE_COLS, gens[0] if gens else None
    )
    licences = []
    for i in _near(mines, lon, lat, pad):
        m = mines.rows[i]
        licences.append(
            _prepare(
                site,
                (*frame_key, "mine", i, m["updated_at"], i in monitored),
                m["licensed_area"],
                id=i,
                monitored=i in monitored,
                part_ranges=part_ranges(m),
                **{c: m[c] for c in _MINE_COLS},
            )
        )
    zones = _table(session, RestrictedZone, "area", (), gens[1] if gens else None)
    return licences, [
        _prepare(
            site, (*frame_key, "zone", i, zones.rows[i]["updated_at"]), zones.rows[i]["area"], id=i
        )
        for i in _near(zones, lon, lat, 100.0)
    ]
