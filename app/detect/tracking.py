"""What every detector backend returns, and the centroid tracker they share."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Box:
    """A detected object: pixel box [x1, y1, x2, y2], its track, and what a backend knows
    of it (motion: its classifier's class and confidence, or neither without one)."""

    bbox: tuple[float, float, float, float]
    track_id: str
    cls: str | None = None
    confidence: float | None = None


@dataclass
class CentroidTracker:
    """Greedy nearest-centroid matching; a track is dropped after `max_missed` frames."""

    max_distance_px: float = 60.0
    max_missed: int = 10
    next_id: int = 1
    tracks: dict[int, tuple[float, float, int]] = field(default_factory=dict)  # id: cx, cy, missed

    def update(self, centres: list[tuple[float, float]]) -> list[int]:
        """Track ids for these centres (new ids for unmatched ones)."""
        ids = [-1] * len(centres)
        pairs = sorted(
            (np.hypot(cx - tx, cy - ty), i, tid)
            for i, (cx, cy) in enumerate(centres)
            for tid, (tx, ty, _) in self.tracks.items()
        )
        used: set[int] = set()
        for d, i, tid in pairs:
            if d > self.max_distance_px or ids[i] != -1 or tid in used:
                continue
            ids[i] = tid
            used.add(tid)
        for tid in list(self.tracks):
            if tid not in used:
                x, y, missed = self.tracks[tid]
                if missed + 1 > self.max_missed:
                    del self.tracks[tid]
                else:
                    self.tracks[tid] = (x, y, missed + 1)
        for i, (cx, cy) in enumerate(centres):
            if ids[i] == -1:
                ids[i] = self.next_id
                self.next_id += 1
            self.tracks[ids[i]] = (cx, cy, 0)
        return ids
