"""Posting frames and detections to PitWatch: an ordered queue (on disk when given a
folder, so nothing is lost while the server is unreachable), retries with backoff, and an
idempotency key per batch so a retried POST is never counted twice."""

from __future__ import annotations

import json
import os
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx

TRANSIENT = {408, 425, 429, 500, 502, 503, 504}


@dataclass
class Item:
    """One frame's worth: the picture (optional) and its detections."""

    camera_id: int
    captured_at: str
    ptz: dict[str, Any]  # pan, tilt, zoom (and space, moving: see app/detect/run.py)
    objects: list[dict[str, Any]]
    jpeg: bytes | None = None
    key: str = field(default_factory=lambda: uuid.uuid4().hex)
    frame_id: str | None = None  # set once the picture is stored, so a retry does not resend it
    seq: int = field(default_factory=time.time_ns)  # queue order: the order items were made


@dataclass
class Stats:
    """What the uplink has done."""

    read: int = 0  # frames read by the client
    sent: int = 0
    frames: int = 0
    retries: int = 0
    rejected: int = 0
    dropped: int = 0  # blobs the client did not send (noise by --server-assist, unknowns)
    results: list[dict[str, Any]] = field(default_factory=list)


class Uplink:
    """Ordered delivery of items to one PitWatch server."""

    def __init__(
        self,
        base_url: str,
        api_key: str,
        queue_dir: Path | None = None,
        timeout_s: float = 15.0,
        max_backoff_s: float = 60.0,
        keep_results: bool = False,
        on_answer: Callable[[Item, list[dict[str, Any]]], None] | None = None,
    ) -> None:
        self.http = httpx.Client(
            base_url=base_url.rstrip("/"),
            headers={"Authorization": f"Bearer {api_key}"},
            timeout=timeout_s,
        )
        self.queue_dir = queue_dir
        if queue_dir:
            (queue_dir / "rejected").mkdir(parents=True, exist_ok=True)
        self.memory: list[Item] = []
        self.max_backoff_s = max_backoff_s
        self.backoff_s = 0.0
        self.retry_after_s = 0.0  # what the server asked for with its last refusal
        self.retry_at = 0.0
        self.stats = Stats()
        self.keep_results = keep_results
        self.on_answer = on_answer  # called with each delivered item and its detections
        self.last_error = ""

    # the queue: files named by a time-ordered sequence number, written atomically
    def _path(self, item: Item) -> Path:
        assert self.queue_dir is not None
        return self.queue_dir / f"{item.seq:020d}-{item.key}.json"

    def _store(self, item: Item) -> None:
        if not self.queue_dir:
            return
        p = self._path(item)
        if item.jpeg is not None and not p.with_suffix(".jpg").exists():
            tmp = p.with_suffix(".jpg.tmp")
            tmp.write_bytes(item.jpeg)
            os.replace(tmp, p.with_suffix(".jpg"))
        data = {k: v for k, v in asdict(item).items() if k != "jpeg"}
        tmp = p.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(data))
        os.replace(tmp, p)

    def _load(self) -> list[tuple[Path, Item]]:
        assert self.queue_dir is not None
        out = []
        for p in sorted(self.queue_dir.glob("*.json")):
            d = json.loads(p.read_text())
            jpg = p.with_suffix(".jpg")
            d["jpeg"] = jpg.read_bytes() if jpg.exists() else None
            out.append((p, Item(**d)))
        return out

    def _drop(self, item: Item, reason: str | None = None) -> None:
        if not self.queue_dir:
            self.memory.remove(item)
            return
        p = self._path(item)
        if reason is not None:  # keep what the server refused, with why, for the operator
            dest = self.queue_dir / "rejected" / p.name
            os.replace(p, dest)
            dest.with_suffix(".error.txt").write_text(reason)
            if p.with_suffix(".jpg").exists():
                os.replace(p.with_suffix(".jpg"), dest.with_suffix(".jpg"))
            return
        p.unlink(missing_ok=True)
        p.with_suffix(".jpg").unlink(missing_ok=True)

    def pending(self) -> int:
        """Items waiting to be delivered."""
        if self.queue_dir:
            return len(list(self.queue_dir.glob("*.json")))
        return len(self.memory)

    def send(self, item: Item) -> None:
        """Queue an item and deliver what the server will take now."""
        if self.queue_dir:
            self._store(item)
        else:
            self.memory.append(item)
        self.flush()

    def flush(self) -> bool:
        """Deliver queued items in order; False if some are left (server unreachable, or
        still backing off after the last failure)."""
        if time.monotonic() < self.retry_at:
            return False
        items = self._load() if self.queue_dir else [(None, i) for i in list(self.memory)]
        for _, item in items:
            if self._deliver(item) == "retry":
                self.stats.retries += 1
                doubled = min(self.max_backoff_s, max(1.0, self.backoff_s * 2))
                self.backoff_s = max(doubled, self.retry_after_s)
                self.retry_after_s = 0.0
                self.retry_at = time.monotonic() + self.backoff_s
                return False
            self.backoff_s = 0.0
        return True

    def _deliver(self, item: Item) -> str:
        """POST one item: 'done', 'rejected' or 'retry'."""
        try:
            if item.jpeg is not None and item.frame_id is None:
                r = self.http.post(
                    f"/api/v1/cameras/{item.camera_id}/frames",
                    data={
                        "captured_at": item.captured_at,
                        **{k: str(v) for k, v in item.ptz.items()},
                    },
                    files={"file": ("frame.jpg", item.jpeg, "image/jpeg")},
                )
                verdict = self._verdict(r, item)
                if verdict != "done":
                    return verdict
                item.frame_id = r.json()["frame_id"]
                self.stats.frames += 1
                self._store(item)
            if not item.objects:
                self._drop(item)
                return "done"
            body: dict[str, Any] = {
                "camera_id": item.camera_id,
                "captured_at": item.captured_at,
                "ptz": item.ptz,
                "objects": item.objects,
            }
            if item.frame_id:
                body["frame_id"] = item.frame_id
            r = self.http.post(
                "/api/v1/detections", json=body, headers={"Idempotency-Key": item.key}
            )
            verdict = self._verdict(r, item)
            if verdict == "done":
                self.stats.sent += len(item.objects)
                answer = r.json().get("detections") or []
                if self.keep_results:
                    self.stats.results.extend(answer)
                if self.on_answer is not None:
                    self.on_answer(item, answer)
                self._drop(item)
            return verdict
        except httpx.TransportError as exc:
            self.last_error = f"{type(exc).__name__}: {exc}"
            return "retry"

    def _verdict(self, r: httpx.Response, item: Item) -> str:
        if r.status_code < 300:
            return "done"
        self.last_error = f"HTTP {r.status_code}: {r.text[:300]}"
        if r.status_code in TRANSIENT:
            after = r.headers.get("Retry-After")
            if after and after.isdigit():
                self.retry_after_s = float(after)
            return "retry"
        self.stats.rejected += 1
        self._drop(item, self.last_error)
        return "rejected"

    def close(self) -> None:
        """Close the HTTP connection pool."""
        self.http.close()
