"""The digest sweep: for each digest-mode user whose period is over, one outbox message
listing the incidents raised or escalated in it (by the audit log)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import AuditEntry, User
from app.services import outbox

CHANNEL = "email"
RAISING_ACTIONS = ("incident.raise", "incident.escalate")  # what a digest lists
# a digest's period ends this long before the sweep: an incident's audit row is stamped
# at flush, not commit, and hosts' clocks differ; one committed within it is not lost
DIGEST_LAG_S = 60.0


def _raised_between(session: Session, since: datetime, until: datetime) -> list[int]:
    """Incidents raised or escalated in (since, until], by the audit log's wall clock."""
    rows = session.execute(
        select(AuditEntry.target_id)
        .where(
            AuditEntry.target_type == "incident",
            AuditEntry.action.in_(RAISING_ACTIONS),
            AuditEntry.at > since,
            AuditEntry.at <= until,
        )
        .order_by(AuditEntry.id)
    ).all()
    out: list[int] = []
    for (tid,) in rows:
        if tid is not None and tid.isdigit() and int(tid) not in out:
            out.append(int(tid))
    return out


def digest_sweep(factory: sessionmaker[Session], now: datetime | None = None) -> int:
    """For each digest-mode user whose period is over: in one transaction, move
    `digest_sent_at` (compare-and-set) and enqueue one digest of the incidents raised since
    (none: no mail), so a crash neither sends two nor drops one. A period ends
    DIGEST_LAG_S before `now` (and `digest_sent_at` is that end). The digests enqueued."""
    now = (now or datetime.now(UTC)) - timedelta(seconds=DIGEST_LAG_S)
    with factory() as s:
        due = s.execute(
            select(User.id, User.digest_sent_at, User.digest_minutes).where(
                User.notify_mode == "digest", User.email.is_not(None), User.is_active.is_(True)
            )
        ).all()
    sent_n = 0
    for uid, sent, minutes in due:
        if sent is not None and now - sent < timedelta(minutes=minutes):
            continue
        with factory() as s:
            held = User.digest_sent_at.is_(None) if sent is None else User.digest_sent_at == sent
            res = s.execute(
                update(User)
                .where(User.id == uid, User.notify_mode == "digest", held)
                .values(digest_sent_at=now)
            )
            if res.rowcount != 1:  # type: ignore[attr-defined]
                s.rollback()  # another worker swept this user
                continue
            ids = _raised_between(s, sent, now) if sent is not None else []
            if ids:
                body = outbox.body_of(
                    "digest",
                    {"incident_ids": ids, "since": sent.isoformat(), "until": now.isoformat()},  # type: ignore[union-attr]
                    now,
                )
                outbox.channel_message(s, CHANNEL, str(uid), "digest", body, f"mail:{uid}")
                sent_n += 1
            s.commit()
    return sent_n
