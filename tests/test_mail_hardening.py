"""E-mail under stress, on both databases: a lease that runs out while a slow server takes
a batch (no mail twice), an incident committed after a digest's sweep began (not lost),
addresses a server without SMTPUTF8 cannot take, refusals that are the operator's to fix
(the queue waits, nothing dies), compose failures (retried), the digest's size limit, no
login in clear text, and a fresh unsubscribe link on resubscribing."""

from __future__ import annotations

import asyncio
import logging
import smtplib
import threading
import time
from collections import Counter
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from aiosmtpd.controller import Controller
from fastapi.testclient import TestClient

from app.db import audit
from app.db.detection_models import Detection
from app.db.models import User
from app.main import create_app
from app.services import mail_digest, mail_send, outbox
from app.services.mail_compose import MailHead, MailItem, compose
from app.services.mail_items import MAX_DIGEST_ITEMS, digest_overflow
from app.services.mail_smtp import InsecureAuthError, SmtpConfig, connect
from tests.conftest import ADMIN
from tests.ingest_helpers import t0
from tests.servers import free_port
from tests.test_mail import (
    LOGIN,
    PASSWORD,
    SENDER,
    Inbox,
    SmtpServer,
    _auth,
    _certificate,
    _incident,
    _mail_rows,
    _parts,
    _site,
    _user,
    mail_settings,
)


class SlowInbox(Inbox):
    """Takes `delay` seconds to accept each message."""

    delay = 0.8

    async def handle_DATA(self, server: Any, session: Any, envelope: Any) -> str:
        """Accept, slowly."""
        await asyncio.sleep(self.delay)
        return await super().handle_DATA(server, session, envelope)


class PickyInbox(Inbox):
    """Refuses as told: `mail` (the sender), `data` (the message) or `rcpt` replies."""

    def __init__(self) -> None:
        super().__init__()
        self.mail: str | None = None
        self.data: str | None = None
        self.rcpt: str | None = None

    async def handle_MAIL(
        self, server: Any, session: Any, envelope: Any, address: str, options: list[str]
    ) -> str:
        """The sender, refused when told."""
        if self.mail:
            return self.mail
        envelope.mail_from = address
        return "250 OK"

    async def handle_RCPT(
        self, server: Any, session: Any, envelope: Any, address: str, rcpt_options: list[str]
    ) -> str:
        """A recipient, refused when told."""
        if self.rcpt:
            return self.rcpt
        return await super().handle_RCPT(server, session, envelope, address, rcpt_options)

    async def handle_DATA(self, server: Any, session: Any, envelope: Any) -> str:
        """The message, refused when told."""
        if self.data:
            return self.data
        return await super().handle_DATA(server, session, envelope)


@pytest.fixture
def mail_app(db_url: str, tmp_path: Path) -> Iterator[tuple[TestClient, SmtpServer, Any]]:
    """The app with mail configured but no worker of its own (the test drives Mailers),
    and an SMTP server (no SMTPUTF8) whose handler the test swaps in before starting."""
    cert, key = _certificate(tmp_path)
    server = SmtpServer(cert, key)
    settings = mail_settings(
        db_url, tmp_path, server.port, cert, smtp_timeout_s=2, run_worker=False
    )
    try:
        with TestClient(create_app(settings)) as c:
            yield c, server, settings
    finally:
        server.stop()


def _start(server: SmtpServer) -> None:
    """Start the test's server as SmtpServer.start does, but with no SMTPUTF8 (as many
    relays)."""
    server.ctl = Controller(
        server.inbox,
        hostname="127.0.0.1",
        port=server.port,
        tls_context=server.tls,
        require_starttls=True,
        authenticator=_auth,
        auth_required=True,
        enable_SMTPUTF8=False,
    )
    server.ctl.start()


def _mailer(c: TestClient, settings: Any, **kw: Any) -> mail_send.Mailer:
    cfg = mail_send.config_of(settings)
    assert cfg is not None
    return mail_send.Mailer(c.app.state.session_factory, cfg, **kw)  # type: ignore[attr-defined]


def test_lease_running_out_is_given_back_not_sent_twice(
    mail_app: tuple[TestClient, SmtpServer, Any], caplog: pytest.LogCaptureFixture
) -> None:
    """Two workers, a slow server and a short lease: each gives back what its lease no
    longer covers, so every mail arrives exactly once."""
    c, server, settings = mail_app
    server.inbox = SlowInbox()
    _start(server)
    for n in range(8):
        _user(c, f"u{n}", email=f"u{n}@example.org", notify_mode="immediate")
    _incident(c, _site(c), "cross", "ex-1", t0())
    assert len(_mail_rows(c)) == 8
    a, b = _mailer(c, settings), _mailer(c, settings)
    assert a.batch * a.guard_s < a.lease_s  # the defaults: a batch fits inside its lease
    for m in (a, b):  # 8 sends of 0.8 s would outlast this lease (the case of a slow server)
        m.lease_s, m.batch = 5.0, 20
    deadline = time.monotonic() + 60

    def work(m: mail_send.Mailer) -> None:
        while time.monotonic() < deadline:
            if {r.status for r in _mail_rows(c)} == {"delivered"}:
                return
            m.run_once()
            time.sleep(0.1)

    caplog.set_level(logging.INFO, logger="app.services.mail_send")
    threads = [threading.Thread(target=work, args=(m,)) for m in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ids = Counter(str(m.msg["Message-ID"]) for m in server.inbox.mails)
    assert len(ids) == 8 and set(ids.values()) == {1}, ids
    assert {r.status for r in _mail_rows(c)} == {"delivered"}
    assert "lease lost" not in caplog.text


def test_lost_lease_is_logged(
    mail_app: tuple[TestClient, SmtpServer, Any], caplog: pytest.LogCaptureFixture
) -> None:
    """A settle after the lease was taken over says so in the log (it may be sent twice)."""
    c, server, settings = mail_app
    _start(server)
    _user(c, "u", email="u@example.org", notify_mode="immediate")
    _incident(c, _site(c), "cross", "ex-1", t0())
    f = c.app.state.session_factory  # type: ignore[attr-defined]
    from app.services import channel_outbox

    (job,) = channel_outbox.claim(f, "email", 5, 0.2)
    time.sleep(0.4)
    assert len(channel_outbox.claim(f, "email", 5, 60)) == 1  # another worker has it now
    m = _mailer(c, settings)
    assert m._settle(job, None) == "lost"
    assert "lease lost" in caplog.text


def test_digest_keeps_an_incident_committed_after_the_sweep(
    mail_app: tuple[TestClient, SmtpServer, Any],
) -> None:
    """An incident stamped before a sweep but committed after it is in the next digest."""
    c = mail_app[0]
    uid = _user(c, "dig", email="dig@example.org", notify_mode="digest", digest_minutes=5)
    inc = _incident(c, _site(c), "cross", "ex-1", t0())
    f = c.app.state.session_factory  # type: ignore[attr-defined]
    start = datetime.now(UTC) + timedelta(minutes=1)  # after the incident's own audit row
    with f() as db:
        db.get(User, uid).digest_sent_at = start  # type: ignore[union-attr]
        db.commit()
    sweep = start + timedelta(minutes=6)
    assert mail_digest.digest_sweep(f, sweep) == 0  # nothing committed yet
    with f() as db:  # stamped 30 s before that sweep, committed only now
        audit.record(db, "ingest", "incident.raise", "incident", inc, {}).at = sweep - timedelta(
            seconds=30
        )
        db.commit()
    assert mail_digest.digest_sweep(f, sweep + timedelta(minutes=6)) == 1
    (row,) = [r for r in _mail_rows(c) if r.event_type == "digest"]
    assert row.payload["data"]["incident_ids"] == [inc]


def test_addresses_a_plain_server_can_take(mail_app: tuple[TestClient, SmtpServer, Any]) -> None:
    """Control characters and a non-ASCII local part are refused naming `email`; an
    international domain is kept in punycode and delivered; an old non-ASCII address
    already stored kills only its own mail (the server is not 'down')."""
    c, server, settings = mail_app
    _start(server)
    uid = _user(c, "uni")
    for bad in ("ü@example.org", "a\x7fb@example.org", "a\x00b@example.org", "a\nb@example.org"):
        r = c.put(f"/api/v1/users/{uid}/notifications", headers=ADMIN, json={"email": bad})
        assert r.status_code == 422, (bad, r.text)
        assert "email" in r.json()["detail"][0]["loc"]
    idn = _user(c, "idn", email="ops@bücher.example", notify_mode="immediate")
    r = c.get(f"/api/v1/users/{idn}/notifications", headers=ADMIN)
    assert r.json()["email"] == "ops@xn--bcher-kva.example"
    old = _user(c, "old", email="old@example.org", notify_mode="immediate")
    f = c.app.state.session_factory  # type: ignore[attr-defined]
    with f() as db:  # stored before addresses were checked this way
        db.get(User, old).email = "ölaf@example.org"  # type: ignore[union-attr]
        db.commit()
    _incident(c, _site(c), "cross", "ex-1", t0())
    m = _mailer(c, settings)
    assert m.run_once() == (2, False)  # not "unreachable"
    by = {r.target: r for r in _mail_rows(c)}
    assert by[str(idn)].status == "delivered"
    assert by[str(old)].status == "dead" and "SMTPUTF8" in (by[str(old)].last_error or "")
    (got,) = server.inbox.mails
    assert got.rcpt_tos == ["ops@xn--bcher-kva.example"]


@pytest.mark.parametrize(
    ("where", "reply"),
    [
        ("mail", "553 5.7.1 sender address not allowed"),
        ("data", "554 5.7.1 relaying denied by policy"),
        ("rcpt", "530 5.7.0 authentication required"),
    ],
)
def test_refusals_of_the_operators_making_hold_the_queue(
    mail_app: tuple[TestClient, SmtpServer, Any],
    caplog: pytest.LogCaptureFixture,
    where: str,
    reply: str,
) -> None:
    """A refused sender, a 5.7.x policy refusal or a 530 kills nothing: every mail is given
    back untried, the worker backs off and logs it loudly (no password); fixed, all go."""
    c, server, settings = mail_app
    inbox = PickyInbox()
    setattr(inbox, where, reply)
    server.inbox = inbox
    _start(server)
    for n in range(3):
        _user(c, f"u{n}", email=f"u{n}@example.org", notify_mode="immediate")
    _incident(c, _site(c), "cross", "ex-1", t0())
    m = _mailer(c, settings)
    assert m.run_once() == (3, True)  # True: back off
    rows = _mail_rows(c)
    assert {r.status for r in rows} == {"pending"} and {r.attempts for r in rows} == {0}
    assert reply.split()[0] in caplog.text and PASSWORD not in caplog.text
    assert any(r.levelno == logging.ERROR for r in caplog.records)
    setattr(inbox, where, None)
    assert m.run_once() == (3, False)
    assert {r.status for r in _mail_rows(c)} == {"delivered"} and len(inbox.mails) == 3


def test_a_recipients_refusals(mail_app: tuple[TestClient, SmtpServer, Any]) -> None:
    """A 4xx on RCPT is retried on the schedule; a 5.7.x on RCPT too (it may be policy the
    operator fixes); only a plain 5xx (no such mailbox) kills the message at once."""
    c, server, settings = mail_app
    inbox = PickyInbox()
    server.inbox = inbox
    _start(server)
    _user(c, "u", email="u@example.org", notify_mode="immediate")
    _incident(c, _site(c), "cross", "ex-1", t0())
    m = _mailer(c, settings, schedule=(0, 0, 0, 0))
    for reply in ("450 4.2.0 mailbox busy", "550 5.7.1 recipient rejects your mail"):
        inbox.rcpt = reply
        assert m.run_once() == (1, False)
        (row,) = _mail_rows(c)
        assert row.status == "pending" and reply.split()[0] in (row.last_error or "")
    inbox.rcpt = "550 5.1.1 no such mailbox"
    assert m.run_once() == (1, False)
    (row,) = _mail_rows(c)
    assert row.status == "dead" and "550" in (row.last_error or "")


def test_compose_failure_is_retried_a_bad_payload_is_dead(
    mail_app: tuple[TestClient, SmtpServer, Any],
) -> None:
    """A mail that fails to build (here: a damaged detection box) waits for the schedule
    and goes once repaired; a payload no mail can come of is dead at once."""
    c, server, settings = mail_app
    _start(server)
    uid = _user(c, "u", email="u@example.org", notify_mode="immediate")
    _incident(c, _site(c), "cross", "ex-1", t0())
    f = c.app.state.session_factory  # type: ignore[attr-defined]
    with f() as db:
        det = db.query(Detection).order_by(Detection.id.desc()).first()
        assert det is not None
        det_id, good = det.id, list(det.bbox)
        det.bbox = [1.0]  # type: ignore[assignment]
        db.commit()
    m = _mailer(c, settings, schedule=(0, 0.5, 0.5))
    assert m.run_once() == (1, False)
    (row,) = _mail_rows(c)
    assert row.status == "pending" and row.attempts == 1
    assert (row.last_error or "").startswith("compose:")
    with f() as db:
        db.get(Detection, det_id).bbox = good  # type: ignore[union-attr]
        db.commit()
    time.sleep(0.7)
    assert m.run_once() == (1, False)
    assert _mail_rows(c)[0].status == "delivered" and len(server.inbox.mails) == 1
    with f() as db:
        body = outbox.body_of("incident.raised", {"incident": {"id": "not-an-id"}}, t0())
        outbox.channel_message(db, "email", str(uid), "incident.raised", body, f"mail:{uid}")
        db.commit()
    assert m.run_once() == (1, False)
    bad = _mail_rows(c)[-1]
    assert bad.status == "dead" and "bad payload" in (bad.last_error or "")


def test_a_digest_lists_at_most_its_limit() -> None:
    """Beyond MAX_DIGEST_ITEMS a digest says 'and N more' with the dashboard's link, and its
    subject counts them all."""
    payload = {"data": {"incident_ids": list(range(1, MAX_DIGEST_ITEMS + 38))}}
    more = digest_overflow("digest", payload)
    assert more == 37 and digest_overflow("incident.raised", payload) == 0
    items = [
        MailItem(i, "cross_border", "越界开采", "cross-border", "违规", "violation", "open",
                 "Pit", "cam", "2026-12-17 08:00:00 UTC", 3.0, f"https://x.example/#incident-{i}")
        for i in range(1, MAX_DIGEST_ITEMS + 1)
    ]  # fmt: skip
    head = MailHead("msg_1", SENDER, "u@example.org", "https://x.example/u?token=a",
                    "https://x.example/static/index.html", datetime.now(UTC), more)  # fmt: skip
    msg = compose("digest", items, head)
    assert f"{MAX_DIGEST_ITEMS + 37} new incidents" in msg["Subject"]
    text, html, _ = _parts(msg)
    assert "and 37 more: https://x.example/static/index.html" in text
    assert "and 37 more" in html and text.count("#incident-") == MAX_DIGEST_ITEMS


def test_no_login_in_clear_text(tmp_path: Path) -> None:
    """A username without STARTTLS or TLS is refused before any connection is made, unless
    allow_insecure_auth says so."""
    from aiosmtpd.smtp import AuthResult

    inbox = Inbox()
    seen: list[bytes] = []

    def auth(server: Any, session: Any, envelope: Any, mechanism: str, data: Any) -> AuthResult:
        seen.append(data.password)
        return AuthResult(success=True, auth_data=data)

    ctl = Controller(
        inbox, hostname="127.0.0.1", port=free_port(), authenticator=auth, auth_require_tls=False
    )
    ctl.start()
    try:
        cfg = SmtpConfig("127.0.0.1", ctl.port, LOGIN, PASSWORD, starttls=False, timeout_s=5)
        with pytest.raises(InsecureAuthError):
            connect(cfg)
        assert seen == []
        ok = SmtpConfig(
            "127.0.0.1", ctl.port, LOGIN, PASSWORD, starttls=False, timeout_s=5,
            allow_insecure_auth=True,
        )  # fmt: skip
        connect(ok).quit()
        assert seen == [PASSWORD.encode()]
    finally:
        ctl.stop()
    with pytest.raises(smtplib.SMTPException):  # and the worker counts it as unreachable
        connect(cfg)


def test_resubscribing_makes_a_new_unsubscribe_link(
    mail_app: tuple[TestClient, SmtpServer, Any],
) -> None:
    """Off then on again: the old link (perhaps in a forwarded mail) no longer works."""
    c, _, _ = mail_app
    uid = _user(c, "u", email="u@example.org", notify_mode="immediate")
    f = c.app.state.session_factory  # type: ignore[attr-defined]

    def token() -> str:
        with f() as db:
            return db.get(User, uid).unsubscribe_token  # type: ignore[union-attr,return-value]

    old = token()
    assert c.post(f"/api/v1/unsubscribe?token={old}").status_code == 200
    r = c.put(f"/api/v1/users/{uid}/notifications", headers=ADMIN, json={"notify_mode": "digest"})
    assert r.status_code == 200 and token() != old
    assert c.post(f"/api/v1/unsubscribe?token={old}").status_code == 404
    assert c.post(f"/api/v1/unsubscribe?token={token()}").status_code == 200
