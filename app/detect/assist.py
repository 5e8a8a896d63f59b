"""`pitwatch detect --server-assist`: learn the picture's scale (metres per pixel) per PTZ
and image row band from the server's batch answers, and drop blobs whose metric size is
obviously noise before sending them."""

from __future__ import annotations

import statistics
import sys
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

ROW_BAND_PX = 40  # metres per pixel varies with the row (range): one scale per 40 rows
PAN_TILT_DECIMALS = 1  # a PTZ state is its pan and tilt to 0.1° ...
ZOOM_DECIMALS = 2  # ... and its zoom to 0.01
ONVIF_DECIMALS = 3  # ONVIF's normalised values (pan -1..1 is 360°): 0.001 is about 0.2°
KEEP = 15  # the newest answers kept per band; their median is the band's scale
MIN_ANSWERS = 3  # answers a band needs before it judges (its median outvotes one outlier)
MAX_SPREAD = 2.0  # a band whose answers' max / min is over this does not judge
MAX_BANDS = 4096  # (PTZ state, band) keys kept, least recently used forgotten
MAX_LOCATED = 4096  # track ids the server answered as located, kept (newest)
MIN_ACROSS_M = 0.5  # smaller than this (both ways) is not equipment: a drop, an insect
# larger than this across is not one machine: about 3x the widest prior (12 m)
MAX_ACROSS_M = 40.0
Log = Callable[..., None]


def ptz_key(ptz: dict[str, Any]) -> tuple[float, float, float]:
    """The PTZ state a scale belongs to (rounded pan, tilt, zoom)."""
    onvif = ptz.get("space") == "onvif"
    pt, z = (ONVIF_DECIMALS, ONVIF_DECIMALS) if onvif else (PAN_TILT_DECIMALS, ZOOM_DECIMALS)
    return (
        round(float(ptz["pan"]), pt),
        round(float(ptz["tilt"]), pt),
        round(float(ptz["zoom"]), z),
    )


def band_of(bbox: list[float] | tuple[float, ...]) -> int:
    """The row band of a box: where its bottom (its ground) is."""
    return int(float(bbox[3]) // ROW_BAND_PX)


@dataclass
class ScaleBook:
    """Per PTZ state, a table row band → metres per pixel (from answers), and what was
    dropped."""

    log: Log = print
    bands: OrderedDict[tuple[tuple[float, float, float], int], deque[float]] = field(
        default_factory=OrderedDict
    )
    located: OrderedDict[str, None] = field(default_factory=OrderedDict)  # never dropped
    dropped: int = 0
    dropped_small: int = 0
    dropped_large: int = 0
    learnt: int = 0

    def learn(
        self, ptz: dict[str, Any], objects: list[dict[str, Any]], answers: list[dict[str, Any]]
    ) -> None:
        """Take the scale of each answered detection (its physics.metres_per_px)."""
        key = ptz_key(ptz)
        for a in answers:
            i = a.get("index") if isinstance(a, dict) else None
            if not isinstance(i, int) or not 0 <= i < len(objects):
                continue
            if a.get("status") == "located" and _sized(a):
                self._locate(objects[i].get("track_id"))
            phys = a.get("physics")
            mpp = phys.get("metres_per_px") if isinstance(phys, dict) else None
            if not isinstance(mpp, int | float) or not 0 < mpp < 1e3:
                continue
            band = (key, band_of(objects[i]["bbox"]))
            self.bands.setdefault(band, deque(maxlen=KEEP)).append(float(mpp))
            self.bands.move_to_end(band)
            while len(self.bands) > MAX_BANDS:
                self.bands.popitem(last=False)
            self.learnt += 1

    def _locate(self, track_id: Any) -> None:
        """Remember a track the server located (its blobs are always sent)."""
        if track_id is None:
            return
        self.located[str(track_id)] = None
        self.located.move_to_end(str(track_id))
        while len(self.located) > MAX_LOCATED:
            self.located.popitem(last=False)

    def scale(self, ptz: dict[str, Any], bbox: list[float] | tuple[float, ...]) -> float | None:
        """Metres per pixel at this box's row band in this PTZ state (None: not known)."""
        band = (ptz_key(ptz), band_of(bbox))
        got = self.bands.get(band)
        if got is not None:
            self.bands.move_to_end(band)
        if got is None or len(got) < MIN_ANSWERS or max(got) > MAX_SPREAD * min(got):
            return None
        return statistics.median(got)

    def keep(
        self,
        ptz: dict[str, Any],
        bbox: list[float] | tuple[float, ...],
        track_id: str | None = None,
    ) -> bool:
        """Whether to send a blob: its track already located by the server, unknown scale,
        or a metric size a machine could have."""
        if track_id is not None and str(track_id) in self.located:
            return True
        mpp = self.scale(ptz, bbox)
        if mpp is None:
            return True
        w_m = (float(bbox[2]) - float(bbox[0]) + 1) * mpp
        h_m = (float(bbox[3]) - float(bbox[1]) + 1) * mpp
        if max(w_m, h_m) < MIN_ACROSS_M:
            self.dropped_small += 1
        elif w_m > MAX_ACROSS_M:
            self.dropped_large += 1
        else:
            return True
        self.dropped += 1
        if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
            self.log(
                f"server-assist: dropped {self.dropped} blobs as noise so far "
                f"({self.dropped_small} under {MIN_ACROSS_M} m, {self.dropped_large} over "
                f"{MAX_ACROSS_M} m across); this one {w_m:.1f} x {h_m:.1f} m",
                file=sys.stderr,
            )
        return False


def _sized(answer: dict[str, Any]) -> bool:
    """Whether an answer's plausibility is not a size refusal (too small or too large)."""
    return answer.get("plausibility") not in ("too_small", "too_large")


def outgoing(
    found: list[Any],
    motion_class: str,
    drop_unknown: bool,
    ptz: dict[str, Any] | None,
    book: ScaleBook | None,
    stats: Any,
) -> list[dict[str, Any]]:
    """The detections of a frame to send: unknowns left out with --drop-unknown, metric
    noise with --server-assist (both counted in `stats.dropped`)."""
    out = []
    for b in found:
        cls = b.cls or motion_class
        if (drop_unknown and cls == "unknown") or (
            book is not None and ptz is not None and not book.keep(ptz, b.bbox, b.track_id)
        ):
            stats.dropped += 1
            continue
        out.append(
            {
                "class": cls,
                "bbox": [round(x, 2) for x in b.bbox],
                "track_id": b.track_id,
                **({"confidence": round(b.confidence, 3)} if b.confidence is not None else {}),
            }
        )
    return out
