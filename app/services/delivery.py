"""The delivery worker: claims due outbox messages, signs and sends them, retries for days.

Claiming is a short transaction: PostgreSQL picks due rows with `FOR UPDATE SKIP LOCKED`,
and every backend then takes each row with a conditional UPDATE that moves its
`next_attempt_at` to a lease (and counts the attempt), so two workers never send the same
attempt. A worker that dies mid-send leaves the lease to expire; the message is sent again
with the same `webhook-id` (receivers deduplicate on it).
"""

from __future__ import annotations

import base64
import email.utils
import hashlib
import hmac
import json
import logging
import random
import threading
import time
from datetime import UTC, datetime, timedelta
from typing import Any
from urllib.parse import urlsplit

import httpx
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import Camera
from app.db.webhook_models import DeliveryAttempt, OutboxMessage, WebhookEndpoint
from app.services import outbox
from app.services.webhooks import blocked_address, signing_secrets

log = logging.getLogger("pitwatch.delivery")
# delays before attempts 1, 2, ...: immediately, 5 s, 5 min, 30 min, 2 h, 5 h, then 10 h
# seven times: 13 attempts over about 3.2 days
DEFAULT_SCHEDULE = (0, 5, 300, 1800, 7200, 18000, *([36000] * 7))
LEASE_S = 60.0
MAX_RETRY_AFTER_S = 86400.0


def sign(secrets_: list[str], msg_id: str, ts: int, body: str) -> str:
    """The webhook-signature header: `v1,<base64 HMAC-SHA256>` per secret, space-separated."""
    out = []
    for s in secrets_:
        key = base64.b64decode(s.removeprefix("whsec_"))
        mac = hmac.new(key, f"{msg_id}.{ts}.{body}".encode(), hashlib.sha256).digest()
        out.append("v1," + base64.b64encode(mac).decode())
    return " ".join(out)


def retry_after(value: str | None) -> float | None:
    """Seconds from a Retry-After header (delta seconds or an HTTP date)."""
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        return max(0.0, (when - datetime.now(UTC)).total_seconds())


class Deliverer:
    """Sends due messages; one per worker thread or process."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        name: str,
        schedule: tuple[float, ...] = DEFAULT_SCHEDULE,
        timeout_s: float = 15.0,
        allow_private: bool = False,
        camera_offline_s: float = 600.0,
    ) -> None:
        self.factory = factory
        self.name = name
        self.schedule = schedule
        self.timeout_s = timeout_s
        self.allow_private = allow_private
        self.camera_offline_s = camera_offline_s
        self._last_sweep = 0.0
        self.http = httpx.Client(
            timeout=timeout_s, follow_redirects=False, headers={"User-Agent": "PitWatch-Webhooks/1"}
        )

    def claim(self, limit: int = 20) -> list[int]:
        """Lease due messages of enabled endpoints to this worker."""
        now = datetime.now(UTC)
        with self.factory() as s:
            rows = s.execute(
                select(OutboxMessage.id, OutboxMessage.next_attempt_at)
                .join(WebhookEndpoint, WebhookEndpoint.id == OutboxMessage.endpoint_id)
                .where(
                    OutboxMessage.status == "pending",
                    OutboxMessage.next_attempt_at <= now,
                    WebhookEndpoint.enabled.is_(True),
                )
                .order_by(OutboxMessage.next_attempt_at, OutboxMessage.id)
                .limit(limit)
                .with_for_update(skip_locked=True, of=OutboxMessage)
            ).all()
            lease = now + timedelta(seconds=LEASE_S)
            got = []
            for mid, due in rows:
                res = s.execute(
                    update(OutboxMessage)
                    .where(
                        OutboxMessage.id == mid,
                        OutboxMessage.status == "pending",
                        OutboxMessage.next_attempt_at == due,
                    )
                    .values(next_attempt_at=lease, attempts=OutboxMessage.attempts + 1)
                )
                if res.rowcount == 1:
                    got.append(mid)
            s.commit()
        return got

    def _send(
        self, m: OutboxMessage, ep: WebhookEndpoint
    ) -> tuple[int | None, str | None, httpx.Response | None]:
        """One HTTP attempt: (status code, error, response)."""
        host = urlsplit(ep.url).hostname or ""
        if not self.allow_private:
            why = blocked_address(host)
            if why:
                return None, f"refused: {why}", None
        body = json.dumps(m.payload, separators=(",", ":"), sort_keys=True)
        ts = int(time.time())
        headers = {
            "content-type": "application/json",
            "webhook-id": m.msg_id,
            "webhook-timestamp": str(ts),
            "webhook-signature": sign(signing_secrets(ep, datetime.now(UTC)), m.msg_id, ts, body),
        }
        try:
            r = self.http.post(ep.url, content=body.encode(), headers=headers)
        except (OSError, httpx.HTTPError) as exc:
            return None, f"{type(exc).__name__}: {exc}"[:500], None
        return r.status_code, None, r

    def deliver(self, message_id: int) -> str:
        """Send one leased message and record the attempt; returns its new status."""
        with self.factory() as s:
            m = s.get(OutboxMessage, message_id)
            if m is None or m.status != "pending":
                return "gone"
            ep = s.get(WebhookEndpoint, m.endpoint_id)
            assert ep is not None
            t0 = time.perf_counter()
            code, err, resp = self._send(m, ep)
            ms = (time.perf_counter() - t0) * 1000
            now = datetime.now(UTC)
            if err is None and code is not None and not 200 <= code < 300:
                err = f"HTTP {code}"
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
            m.last_status_code, m.last_error = code, err
            if code is not None and 200 <= code < 300:
                m.status, m.delivered_at = "delivered", now
            elif code == 410:
                m.status = "failed"
                ep.enabled = False
                ep.disabled_reason = f"the receiver answered 410 Gone at {now.isoformat()}"
            elif m.attempts >= len(self.schedule):
                m.status = "dead"
            else:
                delay = self.schedule[m.attempts] * random.uniform(0.9, 1.1)
                ra = retry_after(resp.headers.get("retry-after")) if resp is not None else None
                if ra is not None:
                    delay = max(delay, min(ra, MAX_RETRY_AFTER_S))
                m.next_attempt_at = now + timedelta(seconds=delay)
            s.commit()
            return m.status

    def sweep_cameras(self) -> int:
        """camera.offline for cameras silent longer than the limit (once per silence)."""
        now = datetime.now(UTC)
        cutoff = now - timedelta(seconds=self.camera_offline_s)
        with self.factory() as s:
            cams = list(
                s.scalars(
                    select(Camera).where(
                        Camera.last_activity_at.is_not(None),
                        Camera.last_activity_at < cutoff,
                        Camera.offline_notified_at.is_(None),
                    )
                )
            )
            for c in cams:
                c.offline_notified_at = now
                outbox.enqueue(
                    s,
                    "camera.offline",
                    {
                        "camera": {
                            "id": c.id,
                            "name": c.name,
                            "last_activity_at": c.last_activity_at.isoformat(),
                        }
                    },
                )
            s.commit()
        return len(cams)

    def run_once(self) -> int:
        """Claim and send what is due; returns how many were sent."""
        if time.monotonic() - self._last_sweep > min(30.0, self.camera_offline_s / 2):
            self._last_sweep = time.monotonic()
            self.sweep_cameras()
        ids = self.claim()
        for i in ids:
            try:
                self.deliver(i)
            except Exception:  # one bad message must not stop the others
                log.exception("delivering message %s failed", i)
        return len(ids)

    def run(self, stop: threading.Event, poll_s: float) -> None:
        """Loop until stopped; wake early when this process enqueues."""
        while not stop.is_set():
            try:
                n = self.run_once()
            except Exception:  # the database may be away for a moment
                log.exception("delivery loop error")
                n = 0
            if n == 0:
                outbox.WAKE.wait(poll_s)
                outbox.WAKE.clear()
        self.http.close()


def from_settings(factory: sessionmaker[Session], settings: Any, name: str) -> Deliverer:
    """A deliverer configured by the settings."""
    return Deliverer(
        factory,
        name,
        schedule=settings.retry_schedule() or DEFAULT_SCHEDULE,
        timeout_s=settings.webhook_timeout_s,
        allow_private=settings.webhook_allow_private,
        camera_offline_s=settings.camera_offline_s,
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
