"""Grey equipment silhouettes for the motion classifier: from a folder of PNGs named
`<class>_*.png`, from the server's template library (GET /api/v1/templates), or cut from a
frame (an evidence crop)."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np

CLASS = re.compile(r"^[a-z][a-z0-9_]*$", re.IGNORECASE)
MIN_SIDE_PX = 3
MAX_TEMPLATES = 500  # the server's cap (a library, not a data set)
MAX_PNG_BYTES = 1_000_000  # a template's PNG; bigger is refused unread
MAX_DECODE_SIDE_PX = 4096  # a PNG header saying more is refused undecoded (a bomb)
MAX_SIDE_PX = 512  # a decoded picture with a longer side is shrunk ...
SHRINK_SIDE_PX = 128  # ... to this longest side
PAGE = 50  # the server's smallest page: the most pages read is limit // PAGE + 2
TEMPLATE_PATH = "/api/v1/templates/"
Log = Callable[[str], None]


@dataclass(frozen=True)
class Template:
    """One silhouette: its class, grey picture (float32) and object mask (uint8 0/255)."""

    cls: str
    grey: np.ndarray
    mask: np.ndarray | None = None
    source: str = ""

    def object_size(self) -> tuple[int, int]:
        """Width and height (px) of the object in the picture (its mask's box; the whole
        picture without a mask): what is scaled to a blob's box."""
        h, w = self.grey.shape[:2]
        if self.mask is None or not self.mask.any():
            return w, h
        ys, xs = np.nonzero(self.mask)
        return int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)


def _mask(grey: np.ndarray) -> np.ndarray:
    """The object in a silhouette: Otsu's threshold, the side the border is not on."""
    u8 = np.clip(grey, 0, 255).astype(np.uint8)
    _, th = cv2.threshold(u8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    border = np.concatenate([th[0], th[-1], th[:, 0], th[:, -1]])
    return th if border.mean() < 128 else 255 - th


def from_grey(cls: str, grey: np.ndarray, source: str = "") -> Template | None:
    """A template from a grey (or BGR) picture, shrunk to SHRINK_SIDE_PX if a side is over
    MAX_SIDE_PX; None if it is too small or flat."""
    if grey.ndim == 3:
        grey = cv2.cvtColor(grey, cv2.COLOR_BGR2GRAY)
    if max(grey.shape[:2]) > MAX_SIDE_PX:
        f = SHRINK_SIDE_PX / max(grey.shape[:2])
        size = (max(1, round(grey.shape[1] * f)), max(1, round(grey.shape[0] * f)))
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    if min(grey.shape[:2]) < MIN_SIDE_PX or float(grey.std()) < 1.0:
        return None
    g = grey.astype(np.float32)
    return Template(cls.strip().lower(), g, _mask(g), source)


def from_crop(
    cls: str, frame_bgr: np.ndarray, box: tuple[float, float, float, float], pad: float = 0.25
) -> Template | None:
    """A template cut from a frame around a box (grown by `pad` each side, as matched)."""
    h, w = frame_bgr.shape[:2]
    bw, bh = box[2] - box[0] + 1, box[3] - box[1] + 1
    px, py = max(2, int(bw * pad)), max(2, int(bh * pad))
    x1, y1 = max(int(box[0]) - px, 0), max(int(box[1]) - py, 0)
    x2, y2 = min(int(np.ceil(box[2])) + px, w - 1), min(int(np.ceil(box[3])) + py, h - 1)
    return from_grey(cls, frame_bgr[y1 : y2 + 1, x1 : x2 + 1], "crop")


def class_of(name: str) -> str | None:
    """A template file's class: `dump_truck_1.png` is dump_truck (the name up to its last
    `_`), `truck.png` truck; None if it is no `.png` or no class name."""
    if not name.lower().endswith(".png"):
        return None
    stem = name[:-4]
    cls = stem.rsplit("_", 1)[0] if "_" in stem else stem
    return cls if CLASS.match(cls) else None


def decode_png(cls: str, data: bytes, source: str = "") -> Template | None:
    """A template from PNG bytes; None if they are not a usable picture or over
    MAX_PNG_BYTES or MAX_DECODE_SIDE_PX."""
    if len(data) > MAX_PNG_BYTES or data[:8] != b"\x89PNG\r\n\x1a\n" or len(data) < 24:
        return None
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if max(w, h) > MAX_DECODE_SIDE_PX:
        return None
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    return None if arr is None else from_grey(cls, arr, source)


def load_dir(folder: Path, log: Log = lambda _: None) -> list[Template]:
    """Every `<class>_*.png` (or `<class>.png`) file in a folder (others, and unreadable
    or oversized files, are skipped and logged)."""
    if not folder.is_dir():
        raise OSError(f"--templates: {folder} is not a folder")
    out = []
    for p in sorted(folder.iterdir()):
        cls = class_of(p.name)
        if cls is None:
            log(f"template {p.name}: not named <class>_<tag>.png, skipped")
            continue
        try:
            if not p.is_file() or p.stat().st_size > MAX_PNG_BYTES:
                log(f"template {p.name}: not a file or over {MAX_PNG_BYTES} bytes, skipped")
                continue
            data = p.read_bytes()
        except OSError as exc:
            log(f"template {p.name}: unreadable ({type(exc).__name__}), skipped")
            continue
        t = decode_png(cls, data, str(p))
        if t is None:
            log(f"template {p.name}: not a usable picture, skipped")
        else:
            out.append(t)
    return out


def _items(body: Any) -> list[dict[str, Any]]:
    """The list of a templates answer: a bare list or {"items": [...]}."""
    items = body.get("items") if isinstance(body, dict) else body
    return [i for i in items if isinstance(i, dict)] if isinstance(items, list) else []


def _list(http: httpx.Client, log: Log, limit: int) -> list[dict[str, Any]] | None:
    """The library's entries, page after page (None: no list from this server)."""
    items: list[dict[str, Any]] = []
    params: dict[str, Any] = {"limit": min(limit, MAX_TEMPLATES)}
    seen: set[str] = set()
    for _ in range(limit // PAGE + 2):
        try:
            r = http.get("/api/v1/templates", params=params)
        except httpx.HTTPError as exc:
            log(f"templates: server unreachable ({type(exc).__name__}); none fetched")
            return None
        if r.status_code != 200:
            why = " (the key needs the read scope)" if r.status_code in (401, 403) else ""
            log(f"templates: GET /api/v1/templates answered {r.status_code}{why}; none fetched")
            return None
        try:
            body = r.json()
        except ValueError:
            log("templates: the list is not JSON; none fetched")
            return None
        page = _items(body)
        items += page
        nxt = body.get("next_cursor") if isinstance(body, dict) else None
        if not page or not nxt or str(nxt) in seen or len(items) >= limit:
            break
        seen.add(str(nxt))
        params = {**params, "cursor": nxt}
    return items[:limit]


def _own(http: httpx.Client, url: str) -> bool:
    """Whether a png_url may be fetched with the key: a path under TEMPLATE_PATH, or a URL
    on the base URL's own scheme, host and port."""
    if url.startswith(TEMPLATE_PATH) and ".." not in url and "\\" not in url:
        return True
    try:
        u, base = httpx.URL(url), http.base_url
    except httpx.InvalidURL:
        return False
    return bool(u.host) and (u.scheme, u.host, u.port) == (base.scheme, base.host, base.port)


def _get_png(http: httpx.Client, url: str) -> tuple[int, bytes]:
    """A PNG's status and body; the body is empty if it is over MAX_PNG_BYTES."""
    with http.stream("GET", url) as r:
        size = r.headers.get("content-length", "0")
        if r.status_code != 200 or (size.isdigit() and int(size) > MAX_PNG_BYTES):
            return r.status_code, b""
        data = b""
        for chunk in r.iter_bytes():
            data += chunk
            if len(data) > MAX_PNG_BYTES:
                return r.status_code, b""
        return r.status_code, data


def fetch(
    http: httpx.Client, log: Log = lambda _: None, limit: int = MAX_TEMPLATES
) -> list[Template]:
    """The server's template library (GET /api/v1/templates, then each PNG); whatever
    fails (no such API, no scope, a bad picture) is logged and skipped."""
    items = _list(http, log, limit)
    out: list[Template] = []
    for it in items or []:
        cls = it.get("class") or it.get("cls")
        url = it.get("png_url") or (
            f"/api/v1/templates/{it['id']}.png" if it.get("id") is not None else None
        )
        if not isinstance(cls, str) or not cls or not isinstance(url, str):
            continue
        if not _own(http, url):
            log(f"templates: {url} is not under {TEMPLATE_PATH} of this server, skipped")
            continue
        try:
            status, data = _get_png(http, url)
        except httpx.HTTPError:
            log(f"templates: {url} unreachable, skipped")
            continue
        t = decode_png(cls, data, url) if status == 200 and data else None
        if t is None:
            log(f"templates: {url} ({status}) not a usable picture (or too big), skipped")
        else:
            out.append(t)
    return out


def library(
    folder: Path | None, server: tuple[str, str] | None, log: Log = lambda _: None
) -> list[Template]:
    """The classifier's templates: a folder's (--templates) and the server's (base URL and
    API key; None: not asked)."""
    lib = load_dir(folder, log) if folder else []
    if server is not None:
        headers = {"Authorization": f"Bearer {server[1]}"}
        with httpx.Client(base_url=server[0].rstrip("/"), headers=headers, timeout=15) as c:
            lib += fetch(c, log)
    return lib
