"""The delivery worker: claims due outbox messages, signs and sends them, retries for days.

Claiming is a short transaction: PostgreSQL picks due rows with `FOR UPDATE SKIP LOCKED`,
and every backend then takes each row with a conditional UPDATE that moves its
`next_attempt_at` to a lease (and counts the attempt), so two workers never send the same
attempt. The lease outlives the attempt's total deadline by `LEASE_S`, and the outcome is
recorded only while the lease is still held. A worker that dies mid-send leaves the lease
to expire; the message is sent again with the same `webhook-id` (receivers deduplicate on
it). A worker sends on a small thread pool, at most `per_endpoint` messages to one endpoint
at a time, so a slow receiver holds only its own slots.
"""

from __future__ import annotations

import json
import logging
import random
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from app.db.webhook_models import DeliveryAttempt, OutboxMessage, WebhookEndpoint
from app.services import outbox, webhook_http
from app.services.webhooks import sign, signing_secrets

log = logging.getLogger("pitwatch.delivery")
# delays before attempts 1, 2, ...: immediately, 5 s, 5 min, 30 min, 2 h, 5 h, then 10 h
# seven times: 13 attempts over about 3.2 days
DEFAULT_SCHEDULE = (0, 5, 300, 1800, 7200, 18000, *([36000] * 7))
LEASE_S = 15.0  # a lease lasts the attempt's deadline and this much more, to record it
CONCURRENCY = 8  # attempts in flight per worker
PER_ENDPOINT = 2  # of which at most this many to one endpoint


@dataclass(frozen=True)
class Job:
    """A leased message: what to send and until when this worker holds it."""

    id: int
    endpoint_id: int
    lease: datetime  # the message's next_attempt_at while this worker holds it
    deadline: float  # time.monotonic() after which nothing is sent or awaited


class Deliverer:
    """Sends due messages on a small thread pool; one per worker thread or process."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        name: str,
        schedule: tuple[float, ...] = DEFAULT_SCHEDULE,
        timeout_s: float = 15.0,
        allow_private: bool = False,
        camera_offline_s: float = 600.0,
        concurrency: int = CONCURRENCY,
        per_endpoint: int = PER_ENDPOINT,
    ) -> None:
        self.factory = factory
        self.name = name
        self.schedule = schedule
        self.timeout_s = timeout_s  # the total deadline of one attempt
        self.allow_private = allow_private
        self.camera_offline_s = camera_offline_s
        self.concurrency = concurrency
        self.per_endpoint = per_endpoint
        self._last_sweep = 0.0
        self._busy: Counter[int] = Counter()  # attempts in flight per endpoint
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(concurrency, thread_name_prefix=f"deliver-{name}")

    def claim(self, limit: int = 20, busy: dict[int, int] | None = None) -> list[Job]:
        """Lease due messages of enabled endpoints to this worker, at most `per_endpoint`
        (counting `busy`, those in flight) to one endpoint."""
        busy = busy or {}
        now = datetime.now(UTC)
        full = [e for e, n in busy.items() if n >= self.per_endpoint]
        q = (
            select(OutboxMessage.id, OutboxMessage.endpoint_id, OutboxMessage.next_attempt_at)
            .join(WebhookEndpoint, WebhookEndpoint.id == OutboxMessage.endpoint_id)
            .where(
                OutboxMessage.status == "pending",
                OutboxMessage.next_attempt_at <= now,
                WebhookEndpoint.enabled.is_(True),
            )
        )
        if full:
            q = q.where(OutboxMessage.endpoint_id.not_in(full))
        lease = now + timedelta(seconds=self.timeout_s + LEASE_S)
        deadline = time.monotonic() + self.timeout_s
        taken = Counter(busy)
        got: list[Job] = []
        with self.factory() as s:
            rows = s.execute(
                q.order_by(OutboxMessage.next_attempt_at, OutboxMessage.id)
                .limit(limit * 4)  # room to pass over an endpoint at its cap
                .with_for_update(skip_locked=True, of=OutboxMessage)
            ).all()
            for mid, ep, due in rows:
                if len(got) >= limit or taken[ep] >= self.per_endpoint:
                    continue
                res = s.execute(
                    update(OutboxMessage)
                    .where(
                        OutboxMessage.id == mid,
                        OutboxMessage.status == "pending",
                        OutboxMessage.next_attempt_at == due,
                    )
                    .values(next_attempt_at=lease, attempts=OutboxMessage.attempts + 1)
                )
                if res.rowcount == 1:  # type: ignore[attr-defined]
                    got.append(Job(mid, ep, lease, deadline))
                    taken[ep] += 1
            s.commit()
        return got

    def _held(self, job: Job) -> Any:
        """The WHERE clause of a message this worker still holds."""
        return (
            (OutboxMessage.id == job.id)
            & (OutboxMessage.status == "pending")
            & (OutboxMessage.next_attempt_at == job.lease)
        )

    def _request(self, job: Job) -> tuple[str, bytes, dict[str, str]] | None:
        """(url, body, headers) of a held message, read in a transaction that ends before
        the network is touched; None if the message is no longer this worker's."""
        with self.factory() as s:
            m = s.scalars(select(OutboxMessage).where(self._held(job))).first()
            ep = s.get(WebhookEndpoint, job.endpoint_id)
            if m is None or ep is None:
                return None
            body = json.dumps(m.payload, separators=(",", ":"), sort_keys=True)
            ts = int(time.time())
            sig = sign(signing_secrets(ep, datetime.now(UTC)), m.msg_id, ts, body)
            headers = {
                "content-type": "application/json",
                "webhook-id": m.msg_id,
                "webhook-timestamp": str(ts),
                "webhook-signature": sig,
            }
            return ep.url, body.encode(), headers

    def deliver(self, job: Job) -> str:
        """Send one leased message and record the attempt; returns its new status."""
        left = job.deadline - time.monotonic()
        if left <= 0:  # started too late to finish within the lease: hand it back
            with self.factory() as s:
                s.execute(
                    update(OutboxMessage)
                    .where(self._held(job))
                    .values(next_attempt_at=datetime.now(UTC), attempts=OutboxMessage.attempts - 1)
                )
                s.commit()
            return "pending"
        req = self._request(job)
        if req is None:
            return "gone"
        t0 = time.perf_counter()
        out = webhook_http.post(*req, deadline_s=left, allow_private=self.allow_private)
        ms = (time.perf_counter() - t0) * 1000
        return self._record(job, out, ms)

    def _record(self, job: Job, out: webhook_http.Outcome, ms: float) -> str:
        """Write the attempt to the log and move the message on, if it is still held."""
        code, err = out.status, out.error
        if err is None and code is not None and not 200 <= code < 300:
            err = f"HTTP {code}"
        now = datetime.now(UTC)
        with self.factory() as s:
            m = s.get(OutboxMessage, job.id)
            ep = s.get(WebhookEndpoint, job.endpoint_id)
            if m is None or ep is None:
                return "gone"
            s.add(
                DeliveryAttempt(
                    message_id=m.id,
                    endpoint_id=ep.id,
                    attempt=m.attempts,
                    status_code=code,
                    duration_ms=ms,
                    error=err,
                    worker=self.name,
                )
            )
            values: dict[str, Any] = {"last_status_code": code, "last_error": err}
            if code is not None and 200 <= code < 300:
                values.update(status="delivered", delivered_at=now)
            elif code == 410:
                values["status"] = "failed"
            elif m.attempts >= len(self.schedule):
                values["status"] = "dead"
            else:
                delay = self.schedule[m.attempts] * random.uniform(0.9, 1.1)
                ra = webhook_http.retry_after(out.retry_after)
                if ra is not None:
                    delay = max(delay, min(ra, webhook_http.MAX_RETRY_AFTER_S))
                values["next_attempt_at"] = now + timedelta(seconds=delay)
            res = s.execute(update(OutboxMessage).where(self._held(job)).values(**values))
            if res.rowcount != 1:  # type: ignore[attr-defined]
                log.warning("message %s: lease lost before its attempt was recorded", job.id)
            elif code == 410:
                ep.enabled = False
                ep.disabled_reason = f"the receiver answered 410 Gone at {now.isoformat()}"
            s.commit()
            s.refresh(m)
            return m.status

    def sweep_cameras(self) -> int:
        """camera.offline for cameras silent longer than the limit (once per silence)."""
        with self.factory() as s:
            n = outbox.camera_offline(s, datetime.now(UTC), self.camera_offline_s)
            s.commit()
        return n

    def run_once(self) -> int:
        """Claim what is due for the free slots and start sending it; how many started."""
        if time.monotonic() - self._last_sweep > min(30.0, self.camera_offline_s / 2):
            self._last_sweep = time.monotonic()
            self.sweep_cameras()
        with self._lock:
            busy = dict(self._busy)
        free = self.concurrency - sum(busy.values())
        if free <= 0:
            return 0
        jobs = self.claim(free, busy)
        for job in jobs:
            with self._lock:
                self._busy[job.endpoint_id] += 1
            self._pool.submit(self._work, job)
        return len(jobs)

    def _work(self, job: Job) -> None:
        """One job on the pool; frees its slot and wakes the loop when done."""
        try:
            self.deliver(job)
        except Exception:  # one bad message must not stop the others
            log.exception("delivering message %s failed", job.id)
        finally:
            with self._lock:
                self._busy[job.endpoint_id] -= 1
                if self._busy[job.endpoint_id] <= 0:
                    del self._busy[job.endpoint_id]
            outbox.WAKE.set()

    def run(self, stop: threading.Event, poll_s: float) -> None:
        """Loop until stopped; wake early when this process enqueues or a slot frees.
        Attempts in flight finish (each within its deadline) before it returns."""
        try:
            while not stop.is_set():
                try:
                    n = self.run_once()
                except Exception:  # the database may be away for a moment
                    log.exception("delivery loop error")
                    n = 0
                if n == 0:
                    outbox.WAKE.wait(poll_s)
                    outbox.WAKE.clear()
        finally:
            self._pool.shutdown(wait=True)


def from_settings(factory: sessionmaker[Session], settings: Any, name: str) -> Deliverer:
    """A deliverer configured by the settings."""
    return Deliverer(
        factory,
        name,
        schedule=settings.retry_schedule() or DEFAULT_SCHEDULE,
        timeout_s=settings.webhook_timeout_s,
        allow_private=settings.webhook_allow_private,
        camera_offline_s=settings.camera_offline_s,
        concurrency=settings.webhook_concurrency,
        per_endpoint=settings.webhook_endpoint_concurrency,
    )


def start_worker(
    factory: sessionmaker[Session], settings: Any, name: str
) -> tuple[threading.Thread, threading.Event]:
    """The in-process worker of `pitwatch serve`: (thread, stop event)."""
    stop = threading.Event()
    d = from_settings(factory, settings, name)
    t = threading.Thread(
        target=d.run, args=(stop, settings.webhook_poll_s), name="pitwatch-delivery", daemon=True
    )
    t.start()
    return t, stop
