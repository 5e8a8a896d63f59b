"""A mine's elevation limits (issue 19): checked against its licensed area's parts, and
answered with the note on its vertical datum."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from app.db.models import Mine
from app.errors import InvalidError
from app.geo.rings import geojson_polygons
from app.rules import elevations

FIELDS = ("min_elevation_m", "max_elevation_m", "vertical_datum", "part_elevations")
_BOUNDS = (-12_000.0, 9_000.0)  # deeper than any mine, higher than any mountain


def _number(v: Any, loc: list[str | int]) -> float | None:
    """A finite elevation in metres, or None."""
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise InvalidError(f"must be a finite number of metres: {v!r}", loc)
    if not _BOUNDS[0] <= v <= _BOUNDS[1]:
        raise InvalidError(f"must be between {_BOUNDS[0]:g} and {_BOUNDS[1]:g} m: {v!r}", loc)
    return float(v)


def _range(lo: float | None, hi: float | None, loc: list[str | int], sent_lo: bool) -> None:
    """InvalidError naming the bound when (lo, hi) is no range."""
    why = elevations.check_range(lo, hi)
    if why:
        raise InvalidError(why, [*loc, "min_elevation_m" if sent_lo else "max_elevation_m"])


def _parts(value: Any, loc: list[str | int]) -> list[dict[str, float | None] | None] | None:
    """part_elevations as stored: a list of null or {min_elevation_m, max_elevation_m}."""
    if value is None:
        return None
    if not isinstance(value, list):
        raise InvalidError("part_elevations must be a list (one entry per polygon part)", loc)
    out: list[dict[str, float | None] | None] = []
    for i, p in enumerate(value):
        if p is None:
            out.append(None)
            continue
        if hasattr(p, "model_dump"):
            p = p.model_dump()
        if not isinstance(p, dict) or set(p) - {"min_elevation_m", "max_elevation_m"}:
            raise InvalidError("each part is null or {min_elevation_m, max_elevation_m}", [*loc, i])
        lo = _number(p.get("min_elevation_m"), [*loc, i, "min_elevation_m"])
        hi = _number(p.get("max_elevation_m"), [*loc, i, "max_elevation_m"])
        _range(lo, hi, [*loc, i], lo is not None)
        out.append({"min_elevation_m": lo, "max_elevation_m": hi})
    return out


def apply(mine: Mine, data: dict[str, Any], loc: tuple[str | int, ...]) -> dict[str, str]:
    """Set the elevation fields `data` carries (null clears one) and check the result
    against the licensed area already on `mine`; the audit note of what changed."""
    base = list(loc)
    changes: dict[str, str] = {}
    data = dict(data)
    for k in ("min_elevation_m", "max_elevation_m"):
        if k in data:
            data[k] = _number(data[k], [*base, k])
    if "vertical_datum" in data:
        vd = data["vertical_datum"]
        if vd is not None and (not isinstance(vd, str) or len(vd.strip()) > 120):
            raise InvalidError(
                "vertical_datum is a name of at most 120 characters", [*base, "vertical_datum"]
            )
        data["vertical_datum"] = (vd or "").strip() or None
    if "part_elevations" in data:
        data["part_elevations"] = along_cut(
            _parts(data["part_elevations"], [*base, "part_elevations"]), mine.licensed_area
        )
    for k in FIELDS:
        if k in data and getattr(mine, k) != data[k]:
            changes[k] = str(data[k])
            setattr(mine, k, data[k])
    _range(mine.min_elevation_m, mine.max_elevation_m, base, "min_elevation_m" in data)
    check_parts(mine, base)
    return changes


def cut_groups(area: dict[str, Any] | None) -> list[int]:
    """How many stored parts each licence part became: a part crossing 180° is stored cut
    there, as pieces touching +180° followed by pieces touching −180°."""
    groups: list[list[str]] = []  # per licence part, its pieces' sides: "e", "w" or ""
    for p in geojson_polygons(area) if area else []:
        east, west = p[0][:, 0].max() >= 180.0 - 1e-9, p[0][:, 0].min() <= -180.0 + 1e-9
        side = "e" if east and not west else "w" if west and not east else ""
        last = groups[-1] if groups else []
        if last and last[0] == "e" and (side == "w" or (side == "e" and "w" not in last)):
            last.append(side)
        else:
            groups.append([side])
    out: list[int] = []
    for g in groups:  # eastern pieces with no western one were no cut
        out.extend([len(g)] if "w" in g else [1] * len(g))
    return out


def along_cut(
    parts: list[dict[str, float | None] | None] | None, area: dict[str, Any] | None
) -> list[dict[str, float | None] | None] | None:
    """part_elevations given per licence part, copied to every piece a part crossing 180°
    was cut into (as given when it has one entry per stored part, or fits no cut)."""
    if parts is None or not area or len(parts) == len(geojson_polygons(area)):
        return parts
    groups = cut_groups(area)
    if len(groups) != len(parts):
        return parts
    return [p for p, g in zip(parts, groups, strict=True) for _ in range(g)]


def check_parts(mine: Mine, loc: list[str | int]) -> None:
    """part_elevations must have one entry per polygon part, and each part's range in
    force (its own bound, else the mine's) must be a range."""
    parts = mine.part_elevations
    if parts is None:
        return
    n = len(geojson_polygons(mine.licensed_area))
    if len(parts) != n:
        cut = sum(g - 1 for g in cut_groups(mine.licensed_area))
        note = (
            f" ({cut} more because a part crossing 180° is stored cut there; give one entry "
            "per part as given, or one per stored part)"
            if cut
            else ""
        )
        raise InvalidError(
            f"part_elevations has {len(parts)} entries but licensed_area has {n} polygon "
            f"part{'s' if n != 1 else ''}{note}",
            [*loc, "part_elevations"],
        )
    ranges = elevations.part_ranges(mine.min_elevation_m, mine.max_elevation_m, parts, n)
    for i, (lo, hi) in enumerate(ranges):
        why = elevations.check_range(lo, hi)
        if why:
            raise InvalidError(
                f"part {i}: {why} (its own bound, else the mine's)", [*loc, "part_elevations", i]
            )


def answer(mine: Any) -> dict[str, Any]:
    """The elevation fields of a mine's answer, with the note on its vertical datum."""
    return {
        "min_elevation_m": mine.min_elevation_m,
        "max_elevation_m": mine.max_elevation_m,
        "vertical_datum": mine.vertical_datum,
        "vertical_datum_note": elevations.datum_note(mine.vertical_datum),
        "part_elevations": mine.part_elevations,
    }


def words(t: Callable[..., str], mine: dict[str, Any]) -> str:
    """The limits in a catalogue's words (`t` as the alarm sheet's), like
    static/js/elevation.js: "开采标高 +320 米 至 +180 米 （1985国家高程基准）"; "" for none."""

    def val(v: float | None) -> str:
        if v is None:
            return t("elev.open")
        n = round(v, 1) + 0.0
        return t("elev.m", n=f"{'+' if n > 0 else ''}{n:g}")

    lo, hi, parts = (
        mine.get("min_elevation_m"),
        mine.get("max_elevation_m"),
        mine.get("part_elevations"),
    )
    if parts and any(parts):
        ranges = elevations.part_ranges(lo, hi, parts, len(parts))
        text = "; ".join(
            t("elev.part", n=i + 1, top=val(b), floor=val(a)) for i, (a, b) in enumerate(ranges)
        )
    elif lo is None and hi is None:
        return ""
    else:
        text = t("elev.range", top=val(hi), floor=val(lo))
    vd = mine.get("vertical_datum")
    return f"{text} {t('elev.datum', datum=vd)}" if vd else text
