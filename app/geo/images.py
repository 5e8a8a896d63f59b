"""Untrusted JPEG and PNG bytes: the size a header declares, read without decoding, so an
image too large to decode is refused before a decoder allocates it (decompression bombs)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from app.geo.errors import GeoError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# start-of-frame markers (baseline, extended, progressive, lossless; Huffman or arithmetic)
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})  # TEM, RST0-7: no length field
_SOS, _SOI, _EOI, _DHP = 0xDA, 0xD8, 0xD9, 0xDE


@dataclass(frozen=True)
class ImageHeader:
    """What an image's header declares."""

    format: str  # "jpeg" or "png"
    width: int
    height: int

    @property
    def pixels(self) -> int:
        """Declared width x height."""
        return self.width * self.height


def _next_marker(data: bytes, pos: int, field: str) -> tuple[int, int]:
    """The next marker code at or after pos and the position after it (as libjpeg scans:
    bytes before 0xFF are skipped, 0xFF fill bytes and stuffed 0xFF00 too)."""
    n = len(data)
    while True:
        while pos < n and data[pos] != 0xFF:
            pos += 1
        while pos < n and data[pos] == 0xFF:
            pos += 1
        if pos >= n:
            raise GeoError("the JPEG ends before its image data", field)
        if data[pos] != 0x00:
            return data[pos], pos + 1
        pos += 1


def _jpeg_size(data: bytes, field: str) -> tuple[int, int]:
    """(width, height) of the JPEG's frame header; every segment up to the first scan is
    walked, so a second frame header (which a decoder could use instead) is refused."""
    pos, size = 2, None
    while True:
        marker, pos = _next_marker(data, pos, field)
        if marker in _STANDALONE:
            continue
        if marker in (_SOI, _EOI, _DHP):
            raise GeoError("the JPEG's structure is not a single baseline/progressive frame", field)
        if pos + 2 > len(data):
            raise GeoError("the JPEG ends inside a header segment", field)
        length = int.from_bytes(data[pos : pos + 2], "big")
        if length < 2 or pos + length > len(data):
            raise GeoError("the JPEG has a header segment of impossible length", field)
        if marker in _SOF:
            if size is not None or length < 8:
                raise GeoError("the JPEG has more than one (or a short) frame header", field)
            height = int.from_bytes(data[pos + 3 : pos + 5], "big")
            width = int.from_bytes(data[pos + 5 : pos + 7], "big")
            size = (width, height)
        if marker == _SOS:
            if size is None:
                raise GeoError("the JPEG has no frame header before its image data", field)
            return size
        pos += length


def read_header(data: bytes, field: str = "file") -> ImageHeader:
    """The format and declared size of a JPEG or PNG; GeoError naming `field` otherwise."""
    if data[:2] == b"\xff\xd8":
        width, height = _jpeg_size(data, field)
        fmt = "jpeg"
    elif data[:8] == PNG_SIGNATURE:
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise GeoError("the PNG does not start with its IHDR header", field)
        width = int.from_bytes(data[16:20], "big")
        height = int.from_bytes(data[20:24], "big")
        fmt = "png"
    else:
        raise GeoError("the file is not a JPEG or PNG image", field)
    if width == 0 or height == 0:
        raise GeoError(f"the {fmt.upper()} declares an empty {width}x{height} image", field)
    return ImageHeader(fmt, width, height)


def check_pixels(head: ImageHeader, max_pixels: int, field: str = "file") -> None:
    """Refuse an image whose declared size is over the pixel limit."""
    if head.pixels > max_pixels:
        raise GeoError(
            f"the {head.format.upper()} declares {head.width}x{head.height} "
            f"({head.pixels / 1e6:.4g} MP), over the limit of {max_pixels / 1e6:.4g} MP",
            field,
        )


def decode(
    data: bytes,
    max_pixels: int,
    field: str = "file",
    formats: tuple[str, ...] = ("jpeg", "png"),
    flags: int = cv2.IMREAD_GRAYSCALE,
) -> np.ndarray:
    """Decode a JPEG or PNG after its header passed the format and pixel checks."""
    head = read_header(data, field)
    if head.format not in formats:
        raise GeoError(f"the file is a {head.format.upper()}, not {' or '.join(formats)}", field)
    check_pixels(head, max_pixels, field)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise GeoError(f"the {head.format.upper()} cannot be decoded", field)
    return img
