"""E-mail from the outbox: the fan-out that writes one message per immediate-mode user for
each new incident, and the worker that sends them over SMTP (`mail_smtp`) and runs the
digest sweep (`mail_digest`), composing each mail at send time and never sending on a lease it may
have lost."""

from __future__ import annotations

import logging
import smtplib
import threading
import time
from datetime import UTC, datetime
from email.message import EmailMessage
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import User
from app.rules.kinds import EventType
from app.services import channel_outbox, outbox
from app.services.channel_outbox import DEFAULT_SCHEDULE, Lease
from app.services.mail_compose import MailHead, compose
from app.services.mail_digest import digest_sweep
from app.services.mail_items import (
    BadPayloadError,
    Crops,
    dashboard_link,
    digest_overflow,
    items_of,
)
from app.services.mail_smtp import (
    SmtpConfig,
    Verdict,
    ascii_address,
    config_of,
    connect,
    verdict,
)

__all__ = ["Mailer", "SmtpConfig", "config_of", "connect", "digest_sweep", "fanout"]

log = logging.getLogger(__name__)
CHANNEL = "email"
MAIL_EVENTS = frozenset({EventType.INCIDENT_RAISED.value, EventType.INCIDENT_ESCALATED.value})
SWEEP_S = 30.0
MAX_BACKOFF_S = 30.0


def fanout(session: Session, event_type: str, body: dict[str, Any], mine_id: int | None) -> None:
    """One message per active immediate-mode user with an address, for a new or escalated
    incident (in the unit of work of the change)."""
    if event_type not in MAIL_EVENTS:
        return
    uids = session.scalars(
        select(User.id).where(
            User.notify_mode == "immediate", User.email.is_not(None), User.is_active.is_(True)
        )
    ).all()
    for uid in uids:
        outbox.channel_message(session, CHANNEL, str(uid), event_type, body, f"mail:{uid}")


class Mailer:
    """Drains the outbox's e-mail channel."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        cfg: SmtpConfig,
        schedule: tuple[float, ...] = DEFAULT_SCHEDULE,
        batch: int = 20,
    ) -> None:
        """A mailer for these settings: a lease of ten SMTP timeouts (at least a minute) and
        a batch small enough that it is sent well inside it."""
        self.factory, self.cfg, self.schedule = factory, cfg, schedule
        self.lease_s = max(60.0, cfg.timeout_s * 10)
        self.guard_s = 2 * cfg.timeout_s  # a send is not begun with less of the lease left
        self.batch = max(1, min(batch, int(self.lease_s // self.guard_s) - 1))

    def message(
        self, session: Session, job: Lease, crops: Crops | None = None
    ) -> EmailMessage | None:
        """The mail of a leased message for its user as they are now (None: mail is off)."""
        user = session.get(User, int(job.target)) if job.target.isdigit() else None
        if user is None or not user.is_active or user.notify_mode == "off" or not user.email:
            return None
        base = outbox.PUBLIC["url"].rstrip("/")
        items = items_of(session, job.event_type, job.payload, base, crops)
        if not items:
            return None
        head = MailHead(
            msg_id=job.msg_id,
            sender=self.cfg.sender,
            to=ascii_address(user.email),
            unsubscribe_url=f"{base}/api/v1/unsubscribe?token={user.unsubscribe_token}",
            dashboard_url=dashboard_link(base),
            sent_at=datetime.now(UTC),
            more=digest_overflow(job.event_type, job.payload),
        )
        return compose(job.event_type, items, head)

    def _settle(
        self,
        job: Lease,
        error: str | None,
        schedule: tuple[float, ...] | None = None,
        give_back: bool = False,
    ) -> str:
        """Settle a message (schedule None: the mailer's; () is dead at once); a lost lease
        (another worker has it now) is logged."""
        sched = self.schedule if schedule is None else schedule
        got = channel_outbox.settle(self.factory, job, error, sched, give_back=give_back)
        if got == "lost":
            log.error(
                "mail %s to user %s: lease lost before it was settled (%s); it may be sent "
                "twice (same Message-ID)",
                job.msg_id,
                job.target,
                error or "sent",
            )
        return got

    def run_once(self) -> tuple[int, bool]:
        """Send what is due: (messages handled, whether the server was unreachable)."""
        jobs = channel_outbox.claim(self.factory, CHANNEL, self.batch, self.lease_s)
        if not jobs:
            return 0, False
        ready: list[tuple[Lease, EmailMessage]] = []
        crops: Crops = {}  # an incident's picture is made once for all its recipients
        with self.factory() as s:
            for job in jobs:
                try:
                    msg = self.message(s, job, crops)
                except BadPayloadError as exc:  # a mail that cannot be built never will be
                    log.error("mail %s has a bad payload: %s", job.msg_id, exc)
                    self._settle(job, f"bad payload: {exc}", ())
                    s.rollback()
                    continue
                except Exception as exc:  # perhaps passing (a file, the database): retry
                    log.exception("mail %s cannot be composed", job.msg_id)
                    self._settle(job, f"compose: {exc}")
                    s.rollback()
                    continue
                if msg is None:
                    self._settle(job, None)  # mail turned off: done
                else:
                    ready.append((job, msg))
        if not ready:
            return len(jobs), False
        try:
            smtp = connect(self.cfg)
        except (OSError, smtplib.SMTPException) as exc:
            level = (
                logging.ERROR
                if isinstance(exc, smtplib.SMTPAuthenticationError)
                else logging.WARNING
            )
            log.log(level, "SMTP %s:%s unreachable: %s", self.cfg.host, self.cfg.port, exc)
            self._give_back(ready, f"unreachable: {exc}")
            return len(jobs), True
        try:
            return len(jobs), self._send_all(smtp, ready)
        finally:
            try:
                smtp.quit()
            except (OSError, smtplib.SMTPException):
                smtp.close()

    def _give_back(self, rest: list[tuple[Lease, EmailMessage]], err: str) -> None:
        """Return these untried."""
        for job, _ in rest:
            self._settle(job, err, give_back=True)

    def _send_all(self, smtp: smtplib.SMTP, ready: list[tuple[Lease, EmailMessage]]) -> bool:
        """Send each while the lease has room; True when the connection broke or the server
        refuses us (the rest are given back)."""
        for n, (job, msg) in enumerate(ready):
            left = (job.lease - datetime.now(UTC)).total_seconds()
            if left < self.guard_s:  # too little lease left: another worker may take it
                self._give_back(ready[n:], "not tried: lease running out")
                return False
            try:
                smtp.send_message(msg)
            except smtplib.SMTPException as exc:  # (an OSError too: this clause comes first)
                kind, code = verdict(exc)
                err = f"SMTP {code}: {exc}" if code else f"SMTP: {exc}"
                if kind is Verdict.BROKEN:
                    self._broken(ready[n:], f"disconnected: {exc}")
                    return True
                if kind is Verdict.CONFIG:
                    log.error(
                        "SMTP %s:%s refuses to send for us (%s): fix the server's or "
                        "PITWATCH_SMTP_* settings; mail waits",
                        self.cfg.host,
                        self.cfg.port,
                        err,
                    )
                    self._give_back(ready[n:], f"refused: {err}")
                    return True
                self._settle(job, err, () if kind is Verdict.DEAD else self.schedule)
                log.warning("mail %s to user %s: %s", job.msg_id, job.target, err)
            except OSError as exc:
                self._broken(ready[n:], f"disconnected: {exc}")
                return True
            else:
                self._settle(job, None)
        return False

    def _broken(self, rest: list[tuple[Lease, EmailMessage]], err: str) -> None:
        """The connection broke while sending rest[0]: it counts as tried, the rest not."""
        self._settle(rest[0][0], err)
        self._give_back(rest[1:], "not tried")

    def run(self, stop: threading.Event, poll_s: float = 2.0, sweep_s: float = SWEEP_S) -> None:
        """Loop until `stop`: digests every `sweep_s`, mail when woken or every `poll_s`."""
        wake = outbox.wake_event()
        backoff, next_sweep = 0.0, 0.0
        try:
            while not stop.is_set():
                try:
                    if time.monotonic() >= next_sweep:
                        digest_sweep(self.factory)
                        next_sweep = time.monotonic() + sweep_s
                    n, down = self.run_once()
                except Exception:  # the database went away: try again shortly
                    log.exception("mail worker")
                    n, down = 0, True
                if down:
                    backoff = min(max(1.0, backoff * 2), MAX_BACKOFF_S)
                    stop.wait(backoff)
                    continue
                backoff = 0.0
                if n == 0:
                    wake.wait(poll_s)
                    wake.clear()
        finally:
            outbox.drop_wake_event(wake)


def start_worker(
    factory: sessionmaker[Session], settings: Any, name: str
) -> tuple[threading.Thread, threading.Event]:
    """The mail worker thread of serve or `pitwatch worker`: (thread, stop event)."""
    cfg = config_of(settings)
    assert cfg is not None
    mailer = Mailer(factory, cfg, settings.retry_schedule() or DEFAULT_SCHEDULE)
    stop = threading.Event()
    t = threading.Thread(target=mailer.run, args=(stop,), name=f"pitwatch-mail-{name}", daemon=True)
    t.start()
    return t, stop
