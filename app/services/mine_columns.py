"""Which column of a licence file holds which mine field, and the export's short names.

A mapping names, for each mine field, the file's column (`{"name": "矿山名称"}`); fields the
user leaves out are guessed from common Chinese and English column names, and a field
mapped to null is left unread. A Shapefile column cut at the DBF's 10 bytes (`有效期` of
`有效期起`, in UTF-8) matches a guess it begins.

Export short names (DBF field names are at most 10 bytes): a name of 10 bytes or fewer is
kept (`name`, `licence_no`, `valid_from`, `valid_to`, `id`); longer ones are cut by this
table, which the import's guesses include.
"""

from __future__ import annotations

import json
import re
from typing import Any

from app.errors import InvalidError
from app.services import import_elevations as elev

SHORT_NAMES = {
    "min_elevation_m": "min_elev_m",
    "max_elevation_m": "max_elev_m",
    "vertical_datum": "vert_datum",
    "description": "descr",
    "warning_band_m": "warn_band",
    "cross_border_radius_m": "xborder_m",
}
GUESSES: dict[str, tuple[str, ...]] = {
    "name": ("name", "mine", "mine_name", "矿山名称", "矿山名", "矿名", "名称", "采矿权人"),
    "licence_no": (
        "licence_no",
        "license_no",
        "licence",
        "license",
        "采矿许可证号",
        "许可证号",
        "采矿证号",
        "许可证编号",
        "证号",
        "证书编号",
    ),
    "valid_from": ("valid_from", "有效期起", "有效期起始", "有效期开始", "起始日期", "开始日期"),
    "valid_to": ("valid_to", "有效期止", "有效期至", "有效期截止", "截止日期", "终止日期"),
    "elevation_range": (*elev.RANGE_COLUMNS,),
    "min_elevation_m": (*elev.MIN_COLUMNS, "min_elev_m"),
    "max_elevation_m": (*elev.MAX_COLUMNS, "max_elev_m"),
    "vertical_datum": (*elev.DATUM_COLUMNS, "vert_datum"),
    "part": ("part", "区块", "区块号", "block"),
    "warning_band_m": ("warning_band_m", "warn_band"),
    "cross_border_radius_m": ("cross_border_radius_m", "xborder_m"),
}
FIELDS = tuple(GUESSES)


def _matches(column: str, candidate: str, dbf: bool) -> bool:
    """Whether a column is the candidate, or (`dbf`) the candidate cut at 10 bytes."""
    col, cand = column.strip().casefold(), candidate.casefold()
    if col == cand:
        return True
    cut = dbf and not col.isascii() and len(col) >= 2 and len(cand.encode("utf-8")) > 10
    return cut and cand.startswith(col)


def parse_mapping(text: str | None) -> dict[str, str | None]:
    """The `mapping` form field: a JSON object of mine field → column (or null)."""
    if not text:
        return {}
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidError(f"mapping is not JSON: {exc.msg}", ["body", "mapping"]) from exc
    if not isinstance(doc, dict):
        raise InvalidError("mapping must be a JSON object", ["body", "mapping"])
    for k, v in doc.items():
        if k not in FIELDS:
            raise InvalidError(f"unknown field {k!r}; one of {list(FIELDS)}", ["body", "mapping"])
        if v is not None and not isinstance(v, str):
            raise InvalidError("a column name or null", ["body", "mapping", k])
    return doc


def resolve(
    columns: list[str], given: dict[str, str | None], dbf: bool = False
) -> tuple[dict[str, str | None], list[str]]:
    """(field → column, the fields guessed); a given column the file lacks is a 422;
    `dbf`: the columns are a Shapefile's (names cut at 10 bytes)."""
    out: dict[str, str | None] = {}
    for k, col in given.items():
        if col is not None and col not in columns:
            raise InvalidError(
                f"the file has no column {col[:80]!r}; it has {columns}", ["body", "mapping", k]
            )
        if col is not None and col in out.values():
            raise InvalidError(
                f"two fields are mapped to the column {col[:80]!r}", ["body", "mapping", k]
            )
        out[k] = col
    used = {c for c in out.values() if c is not None}
    guessed = []
    for k, cands in GUESSES.items():
        if k in out:
            continue
        hit = next(
            (c for cand in cands for c in columns if c not in used and _matches(c, cand, dbf)), None
        )
        out[k] = hit
        if hit is not None:
            used.add(hit)
            guessed.append(k)
    return out, guessed


_CN_DATE = re.compile(r"^\s*(\d{4})\s*[年./-]\s*(\d{1,2})\s*[月./-]\s*(\d{1,2})\s*日?\s*$")


def iso_date(value: Any) -> Any:
    """`2020年1月1日`, `2020/1/1`, `2020.01.01`, `20200101` as ISO; anything else as it is."""
    if value is None or not isinstance(value, str | int):
        return value
    text = str(value).strip()
    if re.fullmatch(r"\d{8}", text):
        return f"{text[:4]}-{text[4:6]}-{text[6:]}"
    m = _CN_DATE.match(text)
    return f"{m[1]}-{int(m[2]):02d}-{int(m[3]):02d}" if m else text


def props_of(row: dict[str, Any], mapping: dict[str, str | None]) -> dict[str, Any]:
    """The mine properties of a row by the mapping (text as text; dates as ISO)."""
    out: dict[str, Any] = {}
    for k, col in mapping.items():
        if col is None:
            continue
        v = row.get(col)
        if k in ("valid_from", "valid_to"):
            v = iso_date(v)
        elif v is not None and not isinstance(v, str):
            v = str(int(v)) if isinstance(v, float) and v.is_integer() else str(v)
        out[k] = v if v is not None else ""
    return out
