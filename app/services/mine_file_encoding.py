"""Attribute encodings of licence Shapefiles: the accepted names, detection, cut names.

Only a short list of encodings is accepted (UTF-8, GBK, GB18030 and Windows / DOS code
pages as `CPnnnn`, `ANSI nnnn` or `nnnn`). Without a .cpg the records' bytes decide
between UTF-8 and GB18030. A UTF-8 field name cut at the DBF's 11 bytes mid-character has
that character trimmed in the private copy before GDAL reads it.
"""

from __future__ import annotations

import re
from pathlib import Path

from app.errors import InvalidError

_CODE_PAGES = {437, 850, 866, 874, 932, 936, 949, 950, *range(1250, 1259)}
_ENCODINGS = {"UTF-8", "GBK", "GB18030", *(f"CP{n}" for n in _CODE_PAGES)}


def normalize_encoding(name: str, loc: list[str | int]) -> str:
    """A code page as GDAL and Python both know it (`936` / `ANSI 936` → CP936, `GB2312` →
    GBK), one of a short list of attribute encodings; anything else is a 422."""
    text = re.sub(r"\s+", " ", name.strip().strip("\ufeff").upper())
    text = re.sub(r"^(?:ANSI |CP ?|WINDOWS-)?(\d{3,5})$", r"CP\1", text)
    text = {"UTF8": "UTF-8", "CP65001": "UTF-8", "GB2312": "GBK"}.get(text, text)
    if text not in _ENCODINGS:
        raise InvalidError(
            f"unsupported encoding {name[:40]!r}; one of UTF-8, GBK, GB18030, CP936, CP1252, "
            "ANSI nnnn",
            loc,
        )
    return text


def dbf_encoding(dbf: Path) -> str:
    """UTF-8 when the .dbf's records are valid UTF-8, else GB18030 (GBK's superset); the
    field names are not asked (GDAL and others cut them at 11 bytes, mid-character)."""
    raw = dbf.read_bytes()
    head = int.from_bytes(raw[8:10], "little") if len(raw) >= 32 else 0
    try:
        raw[head:].decode("utf-8")
    except UnicodeDecodeError:
        return "GB18030"
    return "UTF-8"


def _utf8_cut(name: bytes) -> bytes:
    """A UTF-8 name without the incomplete character a cut at 11 bytes left at its end."""
    for back in range(1, min(4, len(name)) + 1):
        b = name[-back]
        if b & 0xC0 == 0x80:
            continue
        need = 2 if b & 0xE0 == 0xC0 else 3 if b & 0xF0 == 0xE0 else 4 if b & 0xF8 == 0xF0 else 1
        return name if need <= back else name[:-back]
    return name


def trim_dbf_names(dbf: Path) -> None:
    """Trim each UTF-8 field name's incomplete last character in the private copy."""
    raw = bytearray(dbf.read_bytes())
    head = int.from_bytes(raw[8:10], "little") if len(raw) >= 32 else 0
    for at in range(32, min(head, len(raw)) - 31, 32):
        if raw[at] == 0x0D:
            break
        name = bytes(raw[at : at + 11]).split(b"\0")[0]
        cut = _utf8_cut(name)
        if cut != name:
            raw[at : at + 11] = cut.ljust(11, b"\0")
    dbf.write_bytes(bytes(raw))
