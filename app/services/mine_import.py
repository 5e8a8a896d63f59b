"""Bulk import of mines from a GeoJSON FeatureCollection or a CSV of corner points; every
imported record (also from a Shapefile, GeoPackage or KML) becomes a mine here."""

from __future__ import annotations

import csv
import io
import json
import math
from collections import OrderedDict
from datetime import date
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Mine
from app.errors import ConflictError, InvalidError
from app.geo.crs import parse_crs
from app.geo.errors import GeoError
from app.services import import_elevations as elev
from app.services.datums import site_from_request
from app.services.mines import create_mine, update_mine
from app.services.xml_chars import one_line

XY_ORDERS = ("easting_northing", "northing_easting")


def _date(value: Any, loc: list[str | int]) -> date | None:
    """An ISO date or None."""
    if value in (None, ""):
        return None
    try:
        return date.fromisoformat(str(value).strip())
    except ValueError as exc:
        raise InvalidError(f"not an ISO date (YYYY-MM-DD): {value!r}", loc) from exc


def _number(
    value: Any, loc: list[str | int], minimum: float | None = None, maximum: float | None = None
) -> float | None:
    """A finite number (within the bounds given) or None."""
    if value in (None, ""):
        return None
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidError(f"not a number: {value!r}", loc) from exc
    low = minimum is not None and v < minimum
    high = maximum is not None and v > maximum
    if not math.isfinite(v) or low or high:
        bounds = " and ".join(
            f"{op} {b:g}" for op, b in ((">=", minimum), ("<=", maximum)) if b is not None
        )
        raise InvalidError(
            f"must be a finite number{' ' + bounds if bounds else ''}: {value!r}", loc
        )
    return v


def _mine_fields(props: dict[str, Any], loc: list[str | int]) -> dict[str, Any]:
    """The mine attributes of one feature or CSV group."""
    name = one_line(str(props.get("name") or props.get("mine") or "")).strip()
    if not name:
        raise InvalidError("a mine needs a name", [*loc, "name"])
    licence = one_line(str(props.get("licence_no") or props.get("license_no") or name)).strip()
    out: dict[str, Any] = {
        "name": name[:200],
        "licence_no": licence[:100],
        "valid_from": _date(props.get("valid_from"), [*loc, "valid_from"]),
        "valid_to": _date(props.get("valid_to"), [*loc, "valid_to"]),
    }
    for k, most in (("warning_band_m", 10_000.0), ("cross_border_radius_m", 100_000.0)):
        v = _number(props.get(k), [*loc, k], 0.0, most)
        if v is not None:
            out[k] = v
    return out


def parse_geojson(text: str, crs: str | None) -> list[dict[str, Any]]:
    """Mine records from a FeatureCollection (a legacy `crs` member is honoured)."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidError(
            f"not valid JSON: {exc.msg} at line {exc.lineno}", ["body", "file"]
        ) from exc
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise InvalidError("expected a GeoJSON FeatureCollection", ["body", "file"])
    if crs is None:
        named = ((doc.get("crs") or {}).get("properties") or {}).get("name")
        crs = str(named) if named else "EPSG:4326"
    feats = doc.get("features")
    if not isinstance(feats, list) or not feats:
        raise InvalidError("the FeatureCollection has no features", ["body", "file", "features"])
    records = []
    for i, f in enumerate(feats):
        loc: list[str | int] = ["body", "file", "features", i]
        if not isinstance(f, dict) or not isinstance(f.get("properties") or {}, dict):
            raise InvalidError("a feature must be an object with properties", loc)
        rec = _mine_fields(f.get("properties") or {}, [*loc, "properties"])
        rec.update(elev.feature_fields(f.get("properties") or {}, [*loc, "properties"]))
        rec.update(licensed_area=f.get("geometry"), crs=crs, _loc=loc)
        records.append(rec)
    return records


def parse_csv(text: str, crs: str | None, xy_order: str) -> list[dict[str, Any]]:
    """Mine records from corner-point rows: mine, [part], ring, point, x/y or easting/northing."""
    if xy_order not in XY_ORDERS:
        raise InvalidError(f"xy_order must be one of {list(XY_ORDERS)}", ["body", "xy_order"])
    text, pre = elev.split_preamble(text)
    reader = csv.DictReader(io.StringIO(text.lstrip("\ufeff")))
    cols = {c.strip().lower(): c for c in (reader.fieldnames or [])}
    if "part" not in cols and "区块" in cols:
        cols["part"] = cols["区块"]  # licence tables number their blocks
    ex, ny = ("easting", "northing") if {"easting", "northing"} <= cols.keys() else ("x", "y")
    if ex == "x" and xy_order == "northing_easting":
        ex, ny = "y", "x"  # surveyors' X is northing
    missing = [c for c in ("mine", "ring", "point", ex, ny) if c not in cols]
    if missing:
        raise InvalidError(f"CSV lacks columns {missing}; has {list(cols)}", ["body", "file"])
    groups: OrderedDict[str, dict[str, Any]] = OrderedDict()
    for n, raw in enumerate(reader, start=2):
        row = {k: (raw.get(v) or "").strip() for k, v in cols.items()}
        loc: list[str | int] = ["body", "file", f"row {n}"]
        mine = row["mine"]
        if not mine:
            raise InvalidError("mine is empty", [*loc, "mine"])
        g = groups.setdefault(mine, {"props": row, "pts": [], "loc": loc, "elev": {}, "vd": None})
        try:
            part, ring, point = int(row.get("part") or 0), int(row["ring"]), int(row["point"])
        except ValueError as exc:
            raise InvalidError("part, ring and point must be whole numbers", loc) from exc
        x, y = _number(row[ex], [*loc, ex]), _number(row[ny], [*loc, ny])
        if x is None or y is None:
            raise InvalidError("a corner needs both coordinates", loc)
        g["pts"].append((part, ring, point, x, y))
        elev.note_range(g["elev"], part, elev.row_range(row, loc), loc)
        elev.note_datum(g, row, loc)
    if not groups:
        raise InvalidError("the CSV has no rows", ["body", "file"])
    elev.check_preamble(pre, {k: sorted({p[0] for p in g["pts"]}) for k, g in groups.items()})
    stated = (elev.range_columns(cols), any(c in cols for c in elev.DATUM_COLUMNS))
    records = []
    for name, g in groups.items():
        polys: dict[int, dict[int, list[tuple[int, float, float]]]] = {}
        for part, ring, point, x, y in g["pts"]:
            polys.setdefault(part, {}).setdefault(ring, []).append((point, x, y))
        coords = [
            [[[x, y] for _, x, y in sorted(rings[r])] for r in sorted(rings)]
            for _, rings in sorted(polys.items())
        ]
        geom = (
            {"type": "Polygon", "coordinates": coords[0]}
            if len(coords) == 1
            else {"type": "MultiPolygon", "coordinates": coords}
        )
        rec = _mine_fields({**g["props"], "name": name}, g["loc"])
        rec.update(elev.mine_fields(sorted(polys), g["elev"], pre, g["vd"], stated))
        rec.update(
            licensed_area=geom,
            crs=crs or "EPSG:4326",
            _loc=["body", "file", f"mine {name}"],
            _close_rings=True,
        )
        records.append(rec)
    return records


def import_mines(
    session: Session,
    text: str,
    filename: str,
    crs: str | None,
    on_conflict: str,
    xy_order: str,
    actor: str,
    datum: dict[str, Any] | None = None,
) -> list[tuple[Mine, str]]:
    """Validate every record, then create or update them all (one transaction); `datum`
    holds the site transformation fields that apply to every record."""
    check_options(session, crs, on_conflict, datum)
    looks_json = filename.lower().endswith((".json", ".geojson")) or text.lstrip().startswith("{")
    records = parse_geojson(text, crs) if looks_json else parse_csv(text, crs, xy_order)
    return store_records(session, records, on_conflict, actor, datum)


def check_options(
    session: Session, crs: str | None, on_conflict: str, datum: dict[str, Any] | None
) -> None:
    """The form's on_conflict, datum fields and crs, each named as such."""
    if on_conflict not in ("error", "update"):
        raise InvalidError("on_conflict must be 'error' or 'update'", ["body", "on_conflict"])
    site_from_request(session, datum or {})
    if crs is not None:
        try:
            parse_crs(crs, "crs")
        except GeoError as exc:
            raise InvalidError(exc.message, ["body", "crs"]) from exc


def store_records(
    session: Session,
    records: list[dict[str, Any]],
    on_conflict: str,
    actor: str,
    datum: dict[str, Any] | None = None,
) -> list[tuple[Mine, str]]:
    """Create or update the mines of parsed records (licence numbers unique in the file)."""
    seen: set[str] = set()
    for r in records:
        if r["licence_no"] in seen:
            raise InvalidError(f"licence_no {r['licence_no']!r} appears twice", r["_loc"])
        seen.add(r["licence_no"])
    existing = dict(
        (licence, mine_id)
        for licence, mine_id in session.execute(
            select(Mine.licence_no, Mine.id).where(Mine.licence_no.in_(seen))
        )
    )
    if existing and on_conflict == "error":
        raise ConflictError(f"licences already stored: {sorted(existing)}; use on_conflict=update")
    out = []
    for r in records:
        r.update({k: v for k, v in (datum or {}).items() if v is not None})
        loc = tuple(r.pop("_loc"))
        if r["licence_no"] in existing:
            out.append((update_mine(session, existing[r["licence_no"]], r, actor, loc), "updated"))
        else:
            out.append((create_mine(session, r, actor, loc), "created"))
    return out
