"""Leasing and settling outbox messages of a channel other than webhooks (MQTT, e-mail).

The same transactional outbox as webhooks (`webhook_outbox`, rows with `channel` set and no
endpoint): a message is written in the unit of work of the change behind it, leased by a
conditional UPDATE that moves `next_attempt_at` (as `delivery.Deliverer` does), and settled
only while the lease holds. Messages that share an `order_key` leave one at a time in id
order: only the oldest pending message of a key is ever leased, so a failing one holds the
later ones back (an incident's life-cycle never arrives out of order).
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import and_, func, or_, select, update
from sqlalchemy.orm import Session, sessionmaker

from app.db.webhook_models import OutboxMessage

# delays before attempts 2, 3, ...: 2 s, 5 s, 15 s, 1 min, 5 min, then 15 min for ~3 days
DEFAULT_SCHEDULE: tuple[float, ...] = (0, 2, 5, 15, 60, 300, *([900] * 288))


@dataclass(frozen=True)
class Lease:
    """A leased message: its row, what to send, and the lease that proves it is ours."""

    id: int
    msg_id: str
    target: str
    event_type: str
    payload: dict[str, Any]
    order_key: str | None
    attempts: int
    lease: datetime


def claim(factory: sessionmaker[Session], channel: str, limit: int, lease_s: float) -> list[Lease]:
    """Lease up to `limit` due messages of `channel`: per order key only its oldest pending."""
    now = datetime.now(UTC)
    pending = (OutboxMessage.channel == channel) & (OutboxMessage.status == "pending")
    heads = (
        select(func.min(OutboxMessage.id))
        .where(pending, OutboxMessage.order_key.is_not(None))
        .group_by(OutboxMessage.order_key)
    )
    q = (
        select(OutboxMessage.id, OutboxMessage.next_attempt_at)
        .where(
            pending,
            OutboxMessage.next_attempt_at <= now,
            or_(OutboxMessage.order_key.is_(None), OutboxMessage.id.in_(heads)),
        )
        .order_by(OutboxMessage.id)
        .limit(limit)
    )
    lease = now + timedelta(seconds=lease_s)
    got: list[Lease] = []
    with factory() as s:
        for mid, due in s.execute(q.with_for_update(skip_locked=True, of=OutboxMessage)).all():
            res = s.execute(
                update(OutboxMessage)
                .where(
                    OutboxMessage.id == mid,
                    OutboxMessage.status == "pending",
                    OutboxMessage.next_attempt_at == due,
                )
                .values(next_attempt_at=lease, attempts=OutboxMessage.attempts + 1)
            )
            if res.rowcount != 1:  # type: ignore[attr-defined]
                continue
            m = s.get(OutboxMessage, mid)
            if m is not None:
                got.append(
                    Lease(
                        m.id,
                        m.msg_id,
                        m.target or "",
                        m.event_type,
                        m.payload,
                        m.order_key,
                        m.attempts,
                        lease,
                    )
                )
        s.commit()
    return got


def _held(job: Lease) -> Any:
    """The WHERE clause of a message whose lease is still `job`'s."""
    return and_(
        OutboxMessage.id == job.id,
        OutboxMessage.status == "pending",
        OutboxMessage.next_attempt_at == job.lease,
    )


def settle(
    factory: sessionmaker[Session],
    job: Lease,
    error: str | None,
    schedule: tuple[float, ...] = DEFAULT_SCHEDULE,
    give_back: bool = False,
) -> str:
    """Record the outcome of a leased message: delivered (error None), a retry on the
    schedule, `dead` when the schedule is spent; `give_back` returns it untried (the
    channel was not reachable: it is due again at once and the attempt is not counted)."""
    now = datetime.now(UTC)
    values: dict[str, Any] = {"last_error": error[:2000] if error else None}
    if give_back:
        values.update(next_attempt_at=now, attempts=OutboxMessage.attempts - 1)
        status = "pending"
    elif error is None:
        values.update(status="delivered", delivered_at=now)
        status = "delivered"
    elif job.attempts >= len(schedule):
        values["status"] = status = "dead"
    else:
        delay = schedule[job.attempts] * random.uniform(0.9, 1.1)
        values["next_attempt_at"] = now + timedelta(seconds=delay)
        status = "pending"
    with factory() as s:
        res = s.execute(update(OutboxMessage).where(_held(job)).values(**values))
        s.commit()
    return status if res.rowcount == 1 else "lost"  # type: ignore[attr-defined]


def backlog(session: Session, channel: str) -> int:
    """How many messages of `channel` wait to be sent."""
    return int(
        session.scalar(
            select(func.count())
            .select_from(OutboxMessage)
            .where(OutboxMessage.channel == channel, OutboxMessage.status == "pending")
        )
        or 0
    )
