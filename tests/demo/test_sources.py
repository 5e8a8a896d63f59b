"""Frame sources: image folders with sidecars, and HTTP streams that drop and come back."""

from __future__ import annotations

import functools
import http.server
import json
import threading
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.demo.video import write_video
from app.detect.sources import from_capture, open_source
from tests.servers import free_port


def test_folder_in_name_order_with_sidecars(tmp_path: Path) -> None:
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"img{k}.jpg"), np.full((20, 30, 3), 40 * k, np.uint8))
    when = "2026-12-01T08:00:05+00:00"
    (tmp_path / "img1.json").write_text(
        json.dumps({"pan": 10, "tilt": -5, "zoom": 2, "captured_at": when})
    )
    (tmp_path / "notes.txt").write_text("not an image")
    start = datetime(2026, 12, 1, 8, tzinfo=UTC)
    frames = list(open_source(str(tmp_path), start, fps=2.0))
    assert [f.name for f in frames] == ["img0.jpg", "img1.jpg", "img2.jpg"]
    assert frames[1].ptz == {"pan": 10.0, "tilt": -5.0, "zoom": 2.0}
    assert frames[1].captured_at == datetime.fromisoformat(when)
    assert frames[0].ptz is None and frames[2].captured_at == start + timedelta(seconds=1)
    with pytest.raises(FileNotFoundError):
        open_source(str(tmp_path / "missing.avi"))


def test_http_stream_reconnects_when_it_ends_and_when_it_is_down(tmp_path: Path) -> None:
    vid = write_video(tmp_path, seconds=2.0)  # 20 frames
    port = free_port()
    hits: list[str] = []

    class Handler(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args: object) -> None:
            hits.append(self.path)

    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", port), functools.partial(Handler, directory=str(tmp_path))
    )
    # the stream is down for the first second
    threading.Timer(1.0, server.serve_forever).start()
    try:
        frames = []
        for f in from_capture(f"http://127.0.0.1:{port}/{vid.video.name}", None, 0.2):
            frames.append(f)
            if len(frames) == 45:
                break
    finally:
        server.shutdown()
        server.server_close()
    assert [f.index for f in frames] == list(range(45))  # numbering carries on
    assert len([h for h in hits if h.endswith(".avi")]) >= 3  # two ends, three connections
    times = [f.captured_at for f in frames]
    assert times == sorted(times) and times[0].tzinfo is not None  # wall clock for streams
