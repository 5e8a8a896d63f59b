"""The outbox of channels besides webhooks: one order key at a time, leases, retries."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from sqlalchemy import create_engine, select

from app.db.engine import make_session_factory
from app.db.migrate import upgrade
from app.db.webhook_models import OutboxMessage
from app.services import channel_outbox, outbox


def _factory(db_url: str):  # type: ignore[no-untyped-def]
    upgrade(db_url)
    return make_session_factory(create_engine(db_url))


def _put(factory, n: int, key: str | None) -> list[int]:  # type: ignore[no-untyped-def]
    with factory() as s:
        ms = [
            outbox.channel_message(s, "mqtt", "t/x", "incident.updated", {"n": i}, key)
            for i in range(n)
        ]
        s.commit()
        return [m.id for m in ms]


def test_an_order_key_leaves_one_message_at_a_time_in_order(db_url: str) -> None:
    f = _factory(db_url)
    a = _put(f, 3, "incident:1")
    b = _put(f, 2, "incident:2")
    free = _put(f, 2, None)
    got = channel_outbox.claim(f, "mqtt", 50, 30)
    # the head of each key and every message without a key; nothing of another channel
    assert sorted(j.id for j in got) == sorted([a[0], b[0], *free])
    assert channel_outbox.claim(f, "mqtt", 50, 30) == []  # leased: not claimed twice
    assert channel_outbox.claim(f, "email", 50, 30) == []
    first = next(j for j in got if j.id == a[0])
    # a failure holds the key back: the next message of incident 1 waits for it
    assert channel_outbox.settle(f, first, "broker said no", (0, 60)) == "pending"
    assert channel_outbox.claim(f, "mqtt", 50, 30) == []
    for j in got:
        if j.id != a[0]:
            assert channel_outbox.settle(f, j, None) == "delivered"
    nxt = channel_outbox.claim(f, "mqtt", 50, 30)
    assert [j.id for j in nxt] == [b[1]]  # incident 2 moves on; incident 1 still waits
    with f() as s:
        m = s.get(OutboxMessage, a[0])
        assert m is not None and m.attempts == 1 and m.last_error == "broker said no"
        m.next_attempt_at = datetime.now(UTC) - timedelta(seconds=1)
        s.commit()
    again = channel_outbox.claim(f, "mqtt", 50, 30)
    assert [j.id for j in again] == [a[0]] and again[0].attempts == 2


def test_give_back_does_not_count_and_a_lost_lease_does_not_settle(db_url: str) -> None:
    f = _factory(db_url)
    (mid,) = _put(f, 1, "k")
    (job,) = channel_outbox.claim(f, "mqtt", 5, 30)
    assert channel_outbox.settle(f, job, "unreachable", give_back=True) == "pending"
    (job2,) = channel_outbox.claim(f, "mqtt", 5, 30)
    assert job2.id == mid and job2.attempts == 1  # the give-back did not spend an attempt
    assert channel_outbox.settle(f, job, None) == "lost"  # the old lease is not ours
    assert channel_outbox.settle(f, job2, "no", schedule=(0,)) == "dead"
    with f() as s:
        m = s.scalars(select(OutboxMessage).where(OutboxMessage.id == mid)).one()
        assert m.status == "dead"
        assert channel_outbox.backlog(s, "mqtt") == 0
