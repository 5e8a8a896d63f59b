"""The elevation range of imported licences (issue 19), as licence tables print it.

A corner-point CSV may carry it
- in lines above the header row: `开采标高：+320m至+180m` (the whole licence), `1号区块 开采标高
  +320m至+180m`, `区块2,开采标高,+300～+150米`, `part 2 elevation 320-180` (one block, the
  `part` / `区块` column's number), `高程基准：1985国家高程基准` (the vertical datum);
- in columns: `开采标高` (`开采深度`, `标高范围`, `elevation_range`) holding a range text,
  or `min_elevation_m` and `max_elevation_m` (also `最低标高`, `最高标高`), per row (a
  block's rows agree; empty cells say nothing), and `vertical_datum` / `高程基准` (the rows of
  one mine agree). A generic `标高` / `elevation` column is a range only where its cell is one;
  a single number there is a corner's height and ignored.
A file that states nothing about elevations leaves a stored mine's limits as they are (an
import with on_conflict=update); a range column present with empty cells clears them.
The higher number is the ceiling, the lower the floor. When every block has the same range
it is the mine's; otherwise each block gets its own in `part_elevations`.
A GeoJSON feature's properties: `min_elevation_m`, `max_elevation_m`, `vertical_datum`,
`part_elevations`, or a `开采标高` text.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from typing import Any

from app.errors import InvalidError
from app.rules.elevations import Range, parse_range

RANGE_COLUMNS = (
    "开采标高",
    "开采标高(m)",
    "开采标高（m）",
    "开采标高(米)",
    "开采标高（米）",
    "开采标高范围",
    "开采深度",
    "标高范围",
    "elevation_range",
)
# a generic height column: a range when its cell is one, else a corner's height (ignored)
GENERIC_COLUMNS = ("标高", "elevation")
MIN_COLUMNS = ("min_elevation_m", "最低标高", "开采最低标高")
MAX_COLUMNS = ("max_elevation_m", "最高标高", "开采最高标高")
DATUM_COLUMNS = ("vertical_datum", "高程基准", "高程系")
_BLOCK = re.compile(
    r"^\s*(?:第?\s*(\d+)\s*号?\s*区块|区块\s*(\d+)|part\s*(\d+)|block\s*(\d+))", re.I
)
_DATUM_LINE = re.compile(r"^\s*(?:高程基准|高程系统?|vertical[ _]datum)\s*[:：]?\s*(.+)$", re.I)
_MENTIONS = re.compile(r"标高|高程|elevation|vertical", re.I)


@dataclass
class Preamble:
    """What the lines above the header said."""

    whole: Range | None = None
    parts: dict[int, Range] = field(default_factory=dict)
    datum: str | None = None
    lines: dict[int | None, int] = field(default_factory=dict)  # block (None: whole) → line

    def states_range(self) -> bool:
        """Whether a line above the header states an elevation range."""
        return self.whole is not None or bool(self.parts)


def _cells(line: str) -> str:
    """A CSV line's cells joined by spaces."""
    row = next(csv.reader([line]), [])
    return " ".join(c.strip() for c in row if c.strip())


def split_preamble(text: str) -> tuple[str, Preamble]:
    """The CSV from its header row on, and the elevation lines above it (left as it is
    when a line above the header says something else)."""
    lines = text.lstrip("\ufeff").splitlines()
    head = next(
        (i for i, ln in enumerate(lines) if "mine" in [c.strip().lower() for c in ln.split(",")]),
        None,
    )
    pre = Preamble()
    if not head:
        return text, pre
    above = [(n, _cells(ln)) for n, ln in enumerate(lines[:head], start=1)]
    if any(t and not _MENTIONS.search(t) for _, t in above):
        return text, pre
    for n, t in above:
        if not t:
            continue
        loc: list[str | int] = ["body", "file", f"line {n}"]
        dm = _DATUM_LINE.match(t)
        if dm:
            pre.datum = dm.group(1).strip()[:120]
            continue
        bm = _BLOCK.match(t)
        rest = t[bm.end() :] if bm else t
        try:
            rng = parse_range(rest.strip(" :：,"))
        except ValueError as exc:
            raise InvalidError(str(exc), loc) from exc
        block = int(next(g for g in bm.groups() if g)) if bm else None
        if block in pre.lines:
            raise InvalidError(f"line {pre.lines[block]} already states this range", loc)
        pre.lines[block] = n
        if block is not None:
            pre.parts[block] = rng
        else:
            pre.whole = rng
    return "\n".join(lines[head:]) + "\n", pre


def _first(row: dict[str, str], names: tuple[str, ...]) -> tuple[str, str] | None:
    """(column, value) of the first named column with a value."""
    for k in names:
        if row.get(k):
            return k, row[k]
    return None


_HEIGHT = re.compile(r"^\s*[+-]?\d+(?:\.\d+)?\s*(?:m|米)?\s*$", re.I)


def _generic(row: dict[str, Any], loc: list[str | int]) -> Range | None:
    """The range a generic `标高` / `elevation` cell states; None for a corner's height."""
    got = next(((k, str(row[k])) for k in GENERIC_COLUMNS if row.get(k) not in (None, "")), None)
    if got is None or isinstance(row[got[0]], int | float) or _HEIGHT.match(got[1]):
        return None
    try:
        return parse_range(got[1])
    except ValueError as exc:
        raise InvalidError(
            f"{exc} (a `{got[0]}` column holds a range or a corner's height)", [*loc, got[0]]
        ) from exc


def range_columns(columns: Any) -> bool:
    """Whether a CSV header has a column that states elevation ranges."""
    return any(c in columns for c in (*RANGE_COLUMNS, *MIN_COLUMNS, *MAX_COLUMNS))


def row_range(row: dict[str, str], loc: list[str | int]) -> Range | None:
    """The range a corner row states, if any."""
    got = _first(row, RANGE_COLUMNS)
    if got:
        try:
            return parse_range(got[1])
        except ValueError as exc:
            raise InvalidError(str(exc), [*loc, got[0]]) from exc
    lo, hi = _first(row, MIN_COLUMNS), _first(row, MAX_COLUMNS)
    if lo is None and hi is None:
        return _generic(row, loc)
    vals = []
    for g in (lo, hi):
        if g is None:
            vals.append(None)
            continue
        try:
            vals.append(float(g[1].rstrip("m米 ").lstrip("+")))
        except ValueError as exc:
            raise InvalidError(f"not a number of metres: {g[1]!r}", [*loc, g[0]]) from exc
    return (vals[0], vals[1])


def note_datum(g: dict[str, Any], row: dict[str, str], loc: list[str | int]) -> None:
    """Record the vertical datum a row names in its mine's group `g` (key "vd"); the rows
    of one mine must agree."""
    got = _first(row, DATUM_COLUMNS)
    if got is None:
        return
    vd = got[1][:120]
    if g.get("vd") not in (None, vd):
        raise InvalidError(
            f"the rows of one mine name two vertical datums: {g['vd']!r} and {vd!r}",
            [*loc, got[0]],
        )
    g["vd"] = vd


def note_range(
    ranges: dict[int, Range], part: int, rng: Range | None, loc: list[str | int]
) -> None:
    """Record a row's range for its block; rows of one block must agree."""
    if rng is None:
        return
    if part in ranges and ranges[part] != rng:
        raise InvalidError(
            f"block {part} states two elevation ranges: {ranges[part]} and {rng}", loc
        )
    ranges[part] = rng


def check_preamble(pre: Preamble, mines: dict[str, list[int]]) -> None:
    """Refuse preamble ranges that fit no block, or a file of several mines (the lines
    name no mine); `mines` maps each mine to its block numbers as the file numbers them."""
    if not pre.states_range():
        return
    first = min(pre.lines.values())
    if len(mines) > 1:
        raise InvalidError(
            f"the elevation lines above the header name no mine but the file holds "
            f"{len(mines)} mines ({', '.join(sorted(mines))}); give each mine's range in a "
            "开采标高 column",
            ["body", "file", f"line {first}"],
        )
    blocks = sorted(next(iter(mines.values()), []))
    for b in sorted(pre.parts):
        if b not in blocks:
            raise InvalidError(
                f"block {b} matches no block of the mine: the part / 区块 column numbers its "
                f"blocks {', '.join(map(str, blocks))}",
                ["body", "file", f"line {pre.lines[b]}"],
            )


def mine_fields(
    parts: list[int],
    ranges: dict[int, Range],
    pre: Preamble,
    datum: str | None,
    stated: tuple[bool, bool] = (True, True),
) -> dict[str, Any]:
    """A mine's elevation fields from its blocks' ranges (in block order) and the preamble;
    only those the file states: `stated` = (a range column in the header, a datum column)."""
    out: dict[str, Any] = {}
    if pre.datum and datum and pre.datum != datum:
        raise InvalidError(
            f"the vertical datum column says {datum!r} but the line above the header {pre.datum!r}",
            ["body", "file", "vertical_datum"],
        )
    if stated[1] or pre.datum or datum:
        out["vertical_datum"] = datum or pre.datum
    if not (stated[0] or pre.states_range() or ranges):
        return out
    per = [ranges.get(p) or pre.parts.get(p) or pre.whole for p in parts]
    if len(set(per)) == 1:
        whole = per[0] or (None, None)
        return {
            **out,
            "min_elevation_m": whole[0],
            "max_elevation_m": whole[1],
            "part_elevations": None,
        }
    base = pre.whole or (None, None)
    out.update(min_elevation_m=base[0], max_elevation_m=base[1])
    out["part_elevations"] = [
        None if r is None or r == pre.whole else {"min_elevation_m": r[0], "max_elevation_m": r[1]}
        for r in per
    ]
    return out


def feature_fields(props: dict[str, Any], loc: list[str | int]) -> dict[str, Any]:
    """A GeoJSON feature's elevation fields (checked by the mine service): only the
    properties it has (a property set to null clears)."""
    out: dict[str, Any] = {
        k: props[k]
        for k in ("min_elevation_m", "max_elevation_m", "vertical_datum", "part_elevations")
        if k in props
    }
    got = next(((k, props[k]) for k in RANGE_COLUMNS if props.get(k)), None)
    rng: Range | None = None
    if got is not None:
        try:
            rng = parse_range(str(got[1]))
        except ValueError as exc:
            raise InvalidError(str(exc), [*loc, got[0]]) from exc
    else:
        rng = _generic(props, loc)
    if (
        rng is not None
        and out.get("min_elevation_m") is None
        and out.get("max_elevation_m") is None
    ):
        out["min_elevation_m"], out["max_elevation_m"] = rng
    for k in ("min_elevation_m", "max_elevation_m"):
        if isinstance(out.get(k), str):
            try:
                out[k] = float(out[k]) if out[k].strip() else None
            except ValueError as exc:
                raise InvalidError(f"not a number of metres: {out[k]!r}", [*loc, k]) from exc
    return out
