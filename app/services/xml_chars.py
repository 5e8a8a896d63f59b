"""Characters XML 1.0 cannot hold, and single-line user text: one pattern for the XML
builders (CAP, Atom) and for the names read from import files."""

from __future__ import annotations

import re

# C0 controls but tab, newline, carriage return; U+FFFE, U+FFFF; lone surrogates
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")
# what a single line of text may not hold: every C0 control, DEL, and what XML forbids
_NOT_LINE = re.compile("[\x00-\x1f\x7f\ud800-\udfff\ufffe\uffff]")


def xml_safe(text: str) -> str:
    """The text without the characters XML 1.0 forbids (the rest is escaped by the writer)."""
    return _NOT_XML.sub("", text)


def one_line(text: str) -> str:
    """The text without control characters (a name read from a file)."""
    return _NOT_LINE.sub("", text)


def line_fault(text: str) -> str | None:
    """Why the text is not a single line of printable text, or None."""
    m = _NOT_LINE.search(text)
    return None if m is None else f"must not contain control character U+{ord(m.group()):04X}"


def note_fault(text: str) -> str | None:
    """Why the text cannot be a note (tab and line breaks allowed), or None."""
    m = _NOT_LINE.search(text.replace("\t", " ").replace("\n", " ").replace("\r", " "))
    return None if m is None else f"must not contain control character U+{ord(m.group()):04X}"
