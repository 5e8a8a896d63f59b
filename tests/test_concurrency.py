"""Concurrent ingest on real servers: one Idempotency-Key raced from many clients across two
processes on PostgreSQL stores one batch; concurrent batches of shared tracks all land."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from datetime import timedelta
from pathlib import Path

import httpx

from tests.conftest import ADMIN
from tests.ingest_helpers import batch, box, make_site, t0
from tests.servers import running_server, server_env


def test_raced_idempotency_key_and_shared_tracks(pg_url: str, tmp_path: Path) -> None:
    """8 clients on 2 processes send one keyed batch at once: one stored, 8 equal answers.
    Then 40 batches sharing 5 client tracks from 8 clients: every detection stored once."""
    env = server_env(pg_url, tmp_path)
    with running_server(env) as a, running_server(env) as b:
        with httpx.Client(base_url=a, timeout=60) as c:
            s = make_site(c)
        body = batch(s, [{"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "k"}], t0())
        headers = {**ADMIN, "Idempotency-Key": "race-1"}

        def send(i: int) -> httpx.Response:
            return httpx.post(
                f"{(a, b)[i % 2]}/api/v1/detections", headers=headers, json=body, timeout=60
            )

        with ThreadPoolExecutor(8) as ex:
            answers = list(ex.map(send, range(8)))
        assert {r.status_code for r in answers} == {201}, [r.text for r in answers]
        assert len({r.text for r in answers}) == 1
        stored = httpx.get(f"{a}/api/v1/detections", headers=ADMIN).json()["items"]
        assert len(stored) == 1

        def shared(k: int) -> httpx.Response:
            objs = [
                {"class": "excavator", "bbox": box(s.px["inside"]), "track_id": f"s{(k + j) % 5}"}
                for j in range(3)
            ]
            body = batch(s, objs, t0() + timedelta(seconds=k))
            return httpx.post(
                f"{(a, b)[k % 2]}/api/v1/detections", headers=ADMIN, json=body, timeout=60
            )

        with ThreadPoolExecutor(8) as ex:
            answers = list(ex.map(shared, range(40)))
        assert {r.status_code for r in answers} == {201}, [
            r.text for r in answers if r.status_code != 201
        ]
        items = httpx.get(f"{a}/api/v1/detections", headers=ADMIN, params={"limit": 500}).json()[
            "items"
        ]
        assert len(items) == 1 + 40 * 3
        tracks = {d["track_id"] for d in items if d["relation"] == "inside"}
        assert len(tracks) == 5  # the five client tracks, never duplicated by the race
