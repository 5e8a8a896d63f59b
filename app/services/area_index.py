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
from typing import Any

import numpy as np
import shapely
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.models import Camera, Mine, RestrictedZone
from app.geo.pnpoly import Rings
from app.geo.relations import Area
from app.geo.spatial import Site

_lock = threading.Lock()
_trees: dict[str, tuple[Any, shapely.STRtree, list[int]]] = {}
_prepared: OrderedDict[tuple[Any, ...], Area] = OrderedDict()


def rings_of(geojson: dict[str, Any]) -> list[np.ndarray]:
    """Every ring of a stored Polygon/MultiPolygon."""
    polys = [geojson["coordinates"]] if geojson["type"] == "Polygon" else geojson["coordinates"]
    return [np.asarray(r, float) for p in polys for r in p]


def _tree(session: Session, model: type, geom_attr: str) -> tuple[shapely.STRtree, list[int]]:
    """The bounding-box tree of one table, rebuilt when its rows change."""
    gen = session.execute(select(func.count(model.id), func.max(model.updated_at))).one()
    key = model.__tablename__
    with _lock:
        hit = _trees.get(key)
        if hit and hit[0] == tuple(gen):
            return hit[1], hit[2]
    rows = session.execute(select(model.id, getattr(model, geom_attr))).all()
    boxes = []
    for _, gj in rows:
        allv = np.concatenate(rings_of(gj))
        boxes.append(shapely.box(*allv.min(axis=0), *allv.max(axis=0)))
    tree = shapely.STRtree(boxes)
    ids = [r[0] for r in rows]
    with _lock:
        _trees[key] = (tuple(gen), tree, ids)
    return tree, ids


def _near_ids(
    session: Session, model: type, attr: str, lon: np.ndarray, lat: np.ndarray, pad_m: float
) -> list[int]:
    """Ids of the areas whose bounding box is within pad_m of the points' envelope."""
    tree, ids = _tree(session, model, attr)
    if not ids or not len(lon):
        return []
    dlat = pad_m / 111_320.0
    dlon = dlat / max(math.cos(math.radians(float(np.mean(lat)))), 0.01)
    env = shapely.box(lon.min() - dlon, lat.min() - dlat, lon.max() + dlon, lat.max() + dlat)
    return sorted(ids[i] for i in tree.query(env))


def _prepare(site: Site, key: tuple[Any, ...], gj: dict[str, Any], **kw: Any) -> Area:
    """An Area with lon/lat rings and rings in the camera's frame (cached)."""
    with _lock:
        if key in _prepared:
            return _prepared[key]
    rings = rings_of(gj)
    local = []
    for r in rings:
        e, n = site.frame.lonlat_to_enu(r[:, 0], r[:, 1])
        local.append(np.column_stack([e, n]))
    area = Area(lonlat=Rings.of(rings), local=Rings.of(local), **kw)
    with _lock:
        _prepared[key] = area
        while len(_prepared) > 4096:
            _prepared.popitem(last=False)
    return area


def areas_near(
    session: Session, site: Site, cam: Camera, lon: np.ndarray, lat: np.ndarray
) -> tuple[list[Area], list[Area]]:
    """(licences, zones) that can matter for these located points."""
    pad = max([m.cross_border_radius_m for m in cam.mines] + [500.0]) + 100.0
    frame_key = (site.frame.lat, site.frame.lon)
    monitored = {m.id for m in cam.mines}
    lic_ids = _near_ids(session, Mine, "licensed_area", lon, lat, pad)
    licences = []
    for m in session.scalars(select(Mine).where(Mine.id.in_(lic_ids))) if lic_ids else []:
        licences.append(
            _prepare(
                site,
                (*frame_key, "mine", m.id, m.updated_at, m.id in monitored),
                m.licensed_area,
                id=m.id,
                valid_from=m.valid_from,
                valid_to=m.valid_to,
                warning_band_m=m.warning_band_m,
                cross_border_radius_m=m.cross_border_radius_m,
                monitored=m.id in monitored,
            )
        )
    zone_ids = _near_ids(session, RestrictedZone, "area", lon, lat, 100.0)
    zones = [
        _prepare(site, (*frame_key, "zone", z.id, z.updated_at), z.area, id=z.id)
        for z in (
            session.scalars(select(RestrictedZone).where(RestrictedZone.id.in_(zone_ids)))
            if zone_ids
            else []
        )
    ]
    return licences, zones
