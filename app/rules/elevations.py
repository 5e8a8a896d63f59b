"""A licence's elevation range (开采标高): checking it, reading it as licence tables print
it, the range in force per polygon part, and how a height compares with it.

Elevations are metres in the DEM's vertical datum. A licence records its own vertical datum
as given; the 1985 National Height Datum (1985国家高程基准) is usually within a metre of the
DEMs' and is never converted (the answer says so, see `datum_note`).
"""

from __future__ import annotations

import math
import re
import unicodedata
from dataclasses import dataclass

Range = tuple[float | None, float | None]  # (floor, ceiling): min and max elevation, m
# the mine's stored fields the rule reads
MINE_COLUMNS = ("min_elevation_m", "max_elevation_m", "part_elevations")

DATUM_NOTE_1985 = (
    "The 1985 National Height Datum (1985国家高程基准) is usually within a metre of the "
    "DEMs' vertical datum; the elevations are compared as given and NOT converted."
)
_DATUM_1985 = re.compile(r"1985.*(national|height|高程|国家)|(国家|national).*1985", re.I)

_NUM = r"[+-]?\d+(?:\.\d+)?"
_UNIT = r"(?:m|米|公尺)?"
_SEP = r"(至|到|~|—|–|-|to)"
_RANGE = re.compile(
    rf"^\s*({_NUM})\s*{_UNIT}\s*{_SEP}\s*({_NUM})\s*{_UNIT}\s*(?:标高|高程)?\s*$", re.I
)
_LABEL = re.compile(
    r"^\s*(?:开采标高|开采深度|开采高程|标高|高程|elevations?(?:\s+range)?)?\s*(?:\(m\)|（m）|（米）)?"
    r"\s*[:：]?\s*(?:由|从|自|from)?\s*",
    re.I,
)


@dataclass(frozen=True)
class Vertical:
    """How a height compares with a range: the relation (None: within) and the excess."""

    relation: str | None  # "below_floor", "above_ceiling" or None
    excess_m: float | None = None  # floor − height, or height − ceiling (> 0)
    limit_m: float | None = None  # the floor or ceiling exceeded


def check_range(low: float | None, high: float | None) -> str | None:
    """Why (low, high) is no elevation range, or None: finite, low < high when both given."""
    for name, v in (("min_elevation_m", low), ("max_elevation_m", high)):
        if v is not None and not math.isfinite(v):
            return f"{name} must be a finite number"
    if low is not None and high is not None and not low < high:
        return f"min_elevation_m ({low:g}) must be below max_elevation_m ({high:g})"
    return None


def _ascii(text: str) -> str:
    """Full-width digits, signs and tildes as ASCII (NFKC), the minus sign as '-'."""
    t = unicodedata.normalize("NFKC", text)
    return t.replace("\u2212", "-").replace("\u301c", "~").replace("\uff5e", "~")


def parse_range(text: str) -> Range:
    """(floor, ceiling) from licence text such as `+320m至+180m`, `+320～+180米`, `320-180`,
    `标高 +320 m 至 +180 m` (either order: the lower is the floor); ValueError if not one,
    or if ambiguous (`-50-120`: a '-' separator after a negative number, second unsigned)."""
    t = _ascii(text).strip()
    t = _LABEL.sub("", t, count=1)
    m = _RANGE.match(t)
    if m is None:
        raise ValueError(f"not an elevation range (e.g. +320m至+180m): {text!r}")
    first, sep, second = m.group(1), m.group(2), m.group(3)
    if sep == "-" and first.startswith("-") and second[0] not in "+-":
        # "-50-120": -50 to 120, or -50 to -120 with the sign left off?
        raise ValueError(
            f"ambiguous elevation range {text!r}: a '-' after a negative elevation may be a "
            "minus sign; separate the bounds with 至, ~ or 'to' (e.g. -50m至+120m)"
        )
    a, b = float(first), float(second)
    if a == b:
        raise ValueError(f"the elevation range is empty: {text!r}")
    return min(a, b), max(a, b)


def is_1985_datum(datum: str | None) -> bool:
    """Whether a vertical datum's name is the 1985 National Height Datum."""
    return bool(datum) and bool(_DATUM_1985.search(_ascii(datum or "")))


def datum_note(datum: str | None) -> str | None:
    """What the answer says about the licence's vertical datum (None: nothing to say)."""
    return DATUM_NOTE_1985 if is_1985_datum(datum) else None


def part_ranges(
    low: float | None,
    high: float | None,
    parts: list[dict[str, float | None] | None] | None,
    n: int,
) -> list[Range]:
    """The range in force in each of `n` parts: the part's own, else the mine's (per bound)."""
    out: list[Range] = []
    for i in range(n):
        own = parts[i] if parts and i < len(parts) else None
        if own is None:
            out.append((low, high))
            continue
        lo = own.get("min_elevation_m")
        hi = own.get("max_elevation_m")
        out.append((low if lo is None else lo, high if hi is None else hi))
    return out


def compare(height: float, sigma_z: float, rng: Range) -> Vertical:
    """`below_floor` when height < floor − σz, `above_ceiling` when height > ceiling + σz;
    an unknown height (NaN) is within; an unknown σz counts as 0."""
    floor, ceiling = rng
    if not math.isfinite(height):
        return Vertical(None)
    s = sigma_z if math.isfinite(sigma_z) and sigma_z > 0 else 0.0
    if floor is not None and height < floor - s:
        return Vertical("below_floor", floor - height, floor)
    if ceiling is not None and height > ceiling + s:
        return Vertical("above_ceiling", height - ceiling, ceiling)
    return Vertical(None)


def range_text(rng: Range) -> str:
    """`+320 m to +180 m` (ceiling first, as licences print it); `—` for an open bound."""

    def f(v: float | None) -> str:
        return "\u2014" if v is None else f"{v:+g} m"

    return f"{f(rng[1])} to {f(rng[0])}"
