"""E-mail notifications end to end on both databases: incidents through the real ingest path,
the outbox worker sending over real SMTP (aiosmtpd on loopback, STARTTLS required with a
certificate made here, AUTH required), and each received message parsed and checked: headers,
text and HTML alternatives, the inline evidence crop, the links, one-click unsubscribe."""

from __future__ import annotations

import html as html_lib
import ipaddress
import re
import smtplib
import ssl
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from email import policy
from email.message import EmailMessage
from email.parser import BytesParser
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from aiosmtpd.controller import Controller
from aiosmtpd.smtp import AuthResult, LoginPassword
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.config import Settings
from app.db.webhook_models import OutboxMessage
from app.main import create_app
from app.services import mail_digest, mail_send
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import Site, batch, box, fast_alarms, make_site, post_frame, t0
from tests.servers import free_port

SENDER = "PitWatch <alerts@pitwatch.example>"
LOGIN, PASSWORD = "pitwatch", "smtp-secret-9"


def _certificate(tmp: Path) -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 / localhost: (cert, key) PEM files."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")])
    now = datetime.now(UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - timedelta(minutes=5))
        .not_valid_after(now + timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
            ),
            critical=False,
        )
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = tmp / "smtp.crt", tmp / "smtp.key"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return cert_path, key_path


@dataclass
class Received:
    """One message as the server got it."""

    mail_from: str
    rcpt_tos: list[str]
    msg: EmailMessage
    tls: bool
    login: bytes | None


class Inbox:
    """An aiosmtpd handler that parses and keeps each message; refuses gone@ with a 550."""

    def __init__(self) -> None:
        self.mails: list[Received] = []
        self.lock = threading.Lock()

    async def handle_RCPT(
        self, server: Any, session: Any, envelope: Any, address: str, rcpt_options: list[str]
    ) -> str:
        """Accept every address but gone@..."""
        if address.startswith("gone@"):
            return "550 5.1.1 no such mailbox"
        envelope.rcpt_tos.append(address)
        return "250 OK"

    async def handle_DATA(self, server: Any, session: Any, envelope: Any) -> str:
        """Parse the message as a mail client would."""
        msg = BytesParser(policy=policy.default).parsebytes(envelope.original_content)
        with self.lock:
            self.mails.append(
                Received(
                    envelope.mail_from,
                    list(envelope.rcpt_tos),
                    msg,  # type: ignore[arg-type]
                    session.ssl is not None,
                    session.auth_data.login if session.authenticated else None,
                )
            )
        return "250 OK"

    def wait(self, n: int, timeout_s: float = 30.0) -> list[Received]:
        """The messages once there are at least n (fails after timeout_s)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.mails) >= n:
                    return list(self.mails)
            time.sleep(0.1)
        raise AssertionError(f"{len(self.mails)} mails after {timeout_s} s, expected {n}")


def _auth(server: Any, session: Any, envelope: Any, mechanism: str, data: Any) -> AuthResult:
    """One account."""
    ok = isinstance(data, LoginPassword) and (data.login, data.password) == (
        LOGIN.encode(),
        PASSWORD.encode(),
    )
    return AuthResult(success=ok, auth_data=data)


class SmtpServer:
    """aiosmtpd on a fixed loopback port, STARTTLS and AUTH required; can stop and restart."""

    def __init__(self, cert: Path, key: Path) -> None:
        self.port = free_port()
        self.inbox = Inbox()
        self.tls = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
        self.tls.load_cert_chain(cert, key)
        self.ctl: Controller | None = None

    def start(self) -> None:
        """Listen."""
        self.ctl = Controller(
            self.inbox,
            hostname="127.0.0.1",
            port=self.port,
            tls_context=self.tls,
            require_starttls=True,
            authenticator=_auth,
            auth_required=True,
        )
        self.ctl.start()

    def stop(self) -> None:
        """Stop listening."""
        if self.ctl is not None:
            self.ctl.stop()
            self.ctl = None


@pytest.fixture
def smtp(tmp_path: Path) -> Iterator[tuple[SmtpServer, Path]]:
    """A running SMTP server and the certificate to trust for it."""
    cert, key = _certificate(tmp_path)
    server = SmtpServer(cert, key)
    server.start()
    try:
        yield server, cert
    finally:
        server.stop()


def mail_settings(db_url: str, tmp_path: Path, port: int, cert: Path, **extra: Any) -> Settings:
    """Settings of a test app that mails through the loopback server on `port`."""
    return make_settings(
        db_url,
        tmp_path,
        smtp_host="127.0.0.1",
        smtp_port=port,
        smtp_username=LOGIN,
        smtp_password=PASSWORD,
        smtp_from=SENDER,
        smtp_ca_file=cert,
        public_url="https://pitwatch.example/site",
        **extra,
    )


@pytest.fixture
def app(db_url: str, tmp_path: Path, smtp: tuple[SmtpServer, Path]) -> Iterator[TestClient]:
    """The app with mail on, its worker running (fast retries)."""
    server, cert = smtp
    settings = mail_settings(
        db_url,
        tmp_path,
        server.port,
        cert,
        smtp_timeout_s=5,
        webhook_retry_schedule_s="1,1,1,1,1,1",
    )
    with TestClient(create_app(settings)) as c:
        yield c


def _user(c: TestClient, name: str, **prefs: Any) -> int:
    """A viewer with these mail settings (set by the admin); their id."""
    r = c.post(
        "/api/v1/users",
        headers=ADMIN,
        json={"username": name, "role": "viewer", "password": "correct-horse-9"},
    )
    assert r.status_code == 201, r.text
    uid = int(r.json()["id"])
    if prefs:
        r = c.put(f"/api/v1/users/{uid}/notifications", headers=ADMIN, json=prefs)
        assert r.status_code == 200, r.text
    return uid


def _prefs(c: TestClient, uid: int) -> dict[str, Any]:
    r = c.get(f"/api/v1/users/{uid}/notifications", headers=ADMIN)
    assert r.status_code == 200, r.text
    return r.json()  # type: ignore[no-any-return]


def _site(c: TestClient) -> Site:
    """The scene, one detection enough for an alarm; the licence's name needs escaping."""
    s = make_site(c)
    fast_alarms(c, s.mine_id)
    fast_alarms(c, s.expired_id)
    r = c.put(f"/api/v1/mines/{s.mine_id}", headers=ADMIN, json={"name": "Pit <A&B>"})
    assert r.status_code == 200, r.text
    return s


def _incident(c: TestClient, s: Site, spot: str, track: str, at: datetime) -> int:
    """An excavator seen at a spot with its frame: the new incident's id."""
    frame = post_frame(c, s, at)
    obj = {"class": "excavator", "bbox": box(s.px[spot]), "track_id": track}
    r = c.post("/api/v1/detections", headers=ADMIN, json=batch(s, [obj], at, frame_id=frame))
    assert r.status_code == 201, r.text
    alarm = r.json()["detections"][0]["alarm_id"]
    assert alarm is not None
    inc = c.get(f"/api/v1/alarms/{alarm}", headers=ADMIN).json()["alarm"]["incident_id"]
    assert inc is not None
    return int(inc)


def _mail_rows(c: TestClient) -> list[OutboxMessage]:
    with c.app.state.session_factory() as db:  # type: ignore[attr-defined]
        rows = list(
            db.scalars(
                select(OutboxMessage)
                .where(OutboxMessage.channel == "email")
                .order_by(OutboxMessage.id)
            )
        )
        db.expunge_all()
    return rows


def _until(check: Callable[[], bool], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


def _parts(msg: EmailMessage) -> tuple[str, str, list[EmailMessage]]:
    """(text body, HTML body, inline images) of a multipart/alternative message whose HTML
    is multipart/related with its images (or plain text/html without any)."""
    assert msg.get_content_type() == "multipart/alternative"
    text_part, related = msg.get_payload()  # type: ignore[misc]
    assert text_part.get_content_type() == "text/plain"
    if related.get_content_type() == "text/html":  # no pictures: no related part
        return text_part.get_content(), related.get_content(), []
    assert related.get_content_type() == "multipart/related"
    html_part, *images = related.get_payload()
    assert html_part.get_content_type() == "text/html"
    return text_part.get_content(), html_part.get_content(), images


def _check_images(html: str, images: list[EmailMessage]) -> None:
    """Each cid: in the HTML is an attached, decodable, small JPEG and vice versa."""
    cids = re.findall(r'src="cid:([^"]+)"', html)
    assert cids and len(cids) == len(images)
    got = {str(p["Content-ID"]).strip("<>"): p for p in images}
    assert set(cids) == set(got)
    for p in got.values():
        assert p.get_content_type() == "image/jpeg"
        img = cv2.imdecode(np.frombuffer(p.get_content(), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and 100 < img.shape[1] <= 480 and img.shape[0] > 50


def test_immediate_mail_per_new_incident(app: TestClient, smtp: tuple[SmtpServer, Path]) -> None:
    c, inbox = app, smtp[0].inbox
    # a viewer sets her own mail up, signed in with the dashboard's cookie
    alice = _user(c, "alice")
    r = c.post("/api/v1/auth/login", json={"username": "alice", "password": "correct-horse-9"})
    assert r.status_code == 200, r.text
    csrf = {"X-CSRF-Token": r.json()["csrf_token"]}
    mine = c.get("/api/v1/me/notifications").json()
    assert (mine["user_id"], mine["notify_mode"], mine["mail_configured"]) == (alice, "off", True)
    for body, field in (
        ({"email": "not an address"}, "email"),
        ({"email": "a@b"}, "email"),
        ({"email": "x@example.org\r\nBcc: y@example.org"}, "email"),
        ({"notify_mode": "immediate"}, "email"),  # no address yet
        ({"digest_minutes": 2}, "digest_minutes"),
        ({"notify_mode": "often"}, "notify_mode"),
    ):
        r = c.put("/api/v1/me/notifications", headers=csrf, json=body)
        assert r.status_code == 422 and field in str(r.json()), (body, r.text)
    r = c.put(
        "/api/v1/me/notifications",
        headers=csrf,
        json={"email": "alice@example.org", "notify_mode": "immediate"},
    )
    assert r.status_code == 200 and r.json()["email"] == "alice@example.org", r.text
    c.cookies.clear()
    bob = _user(c, "bob", email="bob@example.org", notify_mode="off")
    _user(c, "carol", email="carol@example.org", notify_mode="digest")
    s = _site(c)
    inc = _incident(c, s, "cross", "ex-1", t0())
    (got,) = inbox.wait(1)
    rows = _mail_rows(c)
    assert [(m.target, m.event_type, m.order_key) for m in rows] == [
        (str(alice), "incident.raised", f"mail:{alice}")
    ]
    _until(lambda: _mail_rows(c)[0].status == "delivered")
    # the envelope and the session: STARTTLS negotiated, logged in
    assert got.tls and got.login == LOGIN.encode()
    assert got.mail_from == "alerts@pitwatch.example" and got.rcpt_tos == ["alice@example.org"]
    m = got.msg
    assert m["From"] == SENDER and m["To"] == "alice@example.org"
    assert "越界开采" in m["Subject"] and "cross-border" in m["Subject"]
    assert "Pit <A&B>" in m["Subject"] and f"#{inc}" in m["Subject"]
    assert m["Message-ID"] == f"<{rows[0].msg_id}@pitwatch.example>"
    text, html, images = _parts(m)
    link = f"https://pitwatch.example/site/static/index.html#incident-{inc}"
    assert link in text and f'href="{link}"' in html
    # user text is escaped in the HTML
    assert "Pit &lt;A&amp;B&gt;" in html and "<A&B>" not in html
    _check_images(html, images)
    # one-click unsubscribe: the header, the link in both bodies, and it works
    unsub = m["List-Unsubscribe"].strip("<>")
    assert unsub.startswith("https://pitwatch.example/site/api/v1/unsubscribe?token=")
    assert m["List-Unsubscribe-Post"] == "List-Unsubscribe=One-Click"
    assert unsub in text and unsub.replace("&", "&amp;") in html
    path = unsub.removeprefix("https://pitwatch.example/site")
    r = c.get(path)  # the link's page: a button; opening it (a mail scanner) changes nothing
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "alice" in r.text and _prefs(c, alice)["notify_mode"] == "immediate"
    action = re.search(r'<form method="post" action="([^"]+)"', r.text)
    assert action is not None and html_lib.unescape(action.group(1)) == "?" + unsub.split("?")[1]
    r = c.post(path, data={"List-Unsubscribe": "One-Click"})  # RFC 8058 one-click, the button
    assert r.status_code == 200 and _prefs(c, alice)["notify_mode"] == "off"
    assert c.post(path).status_code == 200  # again: harmless
    r = c.get("/api/v1/unsubscribe", params={"token": "no-such-token<script>"})
    assert r.status_code == 404 and "<script>" not in r.text
    # mail off now: the next incident mails nobody (bob was never on, carol takes digests)
    _incident(c, s, "expired", "ex-2", t0() + timedelta(seconds=30))
    time.sleep(1.5)
    assert len(inbox.mails) == 1 and len(_mail_rows(c)) == 1
    assert _prefs(c, bob)["notify_mode"] == "off"
    # a new address means a new unsubscribe link: the old one is dead
    r = c.put(
        f"/api/v1/users/{alice}/notifications",
        headers=ADMIN,
        json={"email": "alice@example.net", "notify_mode": "immediate"},
    )
    assert r.status_code == 200 and r.json()["notify_mode"] == "immediate"
    assert c.get(path).status_code == 404 and _prefs(c, alice)["notify_mode"] == "immediate"


def test_digest_lists_the_period_once(app: TestClient, smtp: tuple[SmtpServer, Path]) -> None:
    c, inbox = app, smtp[0].inbox
    carol = _user(c, "carol", email="carol@example.org", notify_mode="digest", digest_minutes=5)
    start = datetime.fromisoformat(_prefs(c, carol)["digest_sent_at"])
    s = _site(c)
    first = _incident(c, s, "cross", "ex-1", t0())
    second = _incident(c, s, "expired", "ex-2", t0() + timedelta(seconds=30))
    assert first != second
    factory = c.app.state.session_factory  # type: ignore[attr-defined]
    assert mail_send.digest_sweep(factory) == 0  # the period is not over
    assert _mail_rows(c) == [] and inbox.mails == []
    later = start + timedelta(minutes=6)
    assert mail_send.digest_sweep(factory, later) == 1
    assert mail_send.digest_sweep(factory, later) == 0  # swept: not twice
    (got,) = inbox.wait(1)
    assert got.rcpt_tos == ["carol@example.org"] and got.tls
    assert "2" in got.msg["Subject"] and "Digest" in got.msg["Subject"]
    text, html, images = _parts(got.msg)
    for inc in (first, second):
        assert f"#incident-{inc}" in text and f"#incident-{inc}" in html
    assert len(images) == 2
    _check_images(html, images)
    # the period ends DIGEST_LAG_S before the sweep (an incident committed late is not lost)
    lag = timedelta(seconds=mail_digest.DIGEST_LAG_S)
    assert datetime.fromisoformat(_prefs(c, carol)["digest_sent_at"]) == later - lag
    # the next period had no new incident: no mail
    assert mail_send.digest_sweep(factory, later + timedelta(minutes=6)) == 0
    (row,) = _mail_rows(c)
    assert row.event_type == "digest" and row.payload["data"]["incident_ids"] == [first, second]
    _until(lambda: _mail_rows(c)[0].status == "delivered")
    time.sleep(0.5)
    assert len(inbox.mails) == 1


def test_server_down_then_back_and_a_refused_address(
    app: TestClient, smtp: tuple[SmtpServer, Path]
) -> None:
    c, (server, _) = app, smtp
    alice = _user(c, "alice", email="alice@example.org", notify_mode="immediate")
    gone = _user(c, "gone", email="gone@example.org", notify_mode="immediate")
    s = _site(c)
    server.stop()
    inc = _incident(c, s, "cross", "ex-1", t0())
    time.sleep(3)
    rows = _mail_rows(c)
    assert {m.target for m in rows} == {str(alice), str(gone)}
    assert {m.status for m in rows} == {"pending"}
    assert all("unreachable" in (m.last_error or "") and m.attempts == 0 for m in rows)
    server.start()
    (got,) = server.inbox.wait(1)
    assert got.rcpt_tos == ["alice@example.org"] and f"#{inc}" in got.msg["Subject"]
    _until(lambda: {m.status for m in _mail_rows(c)} == {"delivered", "dead"})
    by = {m.target: m for m in _mail_rows(c)}
    assert by[str(alice)].status == "delivered"
    assert by[str(gone)].status == "dead" and "550" in (by[str(gone)].last_error or "")
    # the refused address holds nobody back: the next incident reaches alice
    second = _incident(c, s, "expired", "ex-2", t0() + timedelta(seconds=30))
    mails = server.inbox.wait(2)
    assert f"#{second}" in mails[1].msg["Subject"] and len(mails) == 2


def test_no_plain_text_fallback(smtp: tuple[SmtpServer, Path], tmp_path: Path) -> None:
    """A server that offers no STARTTLS gets nothing (not even the login); a certificate
    not trusted is refused."""
    server, cert = smtp
    plain = Controller(Inbox(), hostname="127.0.0.1", port=free_port())
    plain.start()
    try:
        cfg = mail_send.SmtpConfig("127.0.0.1", plain.port, LOGIN, PASSWORD, timeout_s=5)
        with pytest.raises(smtplib.SMTPNotSupportedError):
            mail_send.connect(cfg)
    finally:
        plain.stop()
    untrusted = mail_send.SmtpConfig("127.0.0.1", server.port, LOGIN, PASSWORD, timeout_s=5)
    with pytest.raises(ssl.SSLCertVerificationError):
        mail_send.connect(untrusted)
    ok = mail_send.SmtpConfig("127.0.0.1", server.port, LOGIN, PASSWORD, timeout_s=5, ca_file=cert)
    mail_send.connect(ok).quit()
    assert PASSWORD not in repr(ok)


def test_user_text_cannot_inject_headers_or_markup() -> None:
    """A mine name with a line break and markup stays inside the Subject and is escaped in
    the HTML; the message survives a round trip through the parser."""
    from app.services.mail_compose import MailHead, MailItem, compose

    evil = "Pit\r\nBcc: thief@example.org <script>alert(1)</script>"
    item = MailItem(
        1, "cross_border", "越界开采", "cross-border", "违规", "violation", "open", evil,
        "cam <1>", "2026-12-17 08:00:00 UTC", 12.3, "https://x.example/#incident-1",
    )  # fmt: skip
    head = MailHead(
        "msg_1", SENDER, "u@example.org", "https://x.example/u?token=a&b", "https://x.example/",
        datetime.now(UTC),
    )  # fmt: skip
    raw = compose("incident.raised", [item], head).as_bytes()
    m = BytesParser(policy=policy.default).parsebytes(raw)
    assert m["Bcc"] is None and "Bcc: thief@example.org" in m["Subject"]
    _, html, images = _parts(m)  # type: ignore[arg-type]
    assert images == [] and "<script>" not in html and "&lt;script&gt;" in html
    assert 'href="https://x.example/u?token=a&amp;b"' in html


def test_escalation_mails_a_warning_does_not(
    app: TestClient, smtp: tuple[SmtpServer, Path]
) -> None:
    """A near-boundary warning is no alert (no mail); the same incident escalating to a
    violation is, once."""
    from tests.test_incidents_api import _site as banded_site

    c, inbox = app, smtp[0].inbox
    alice = _user(c, "alice", email="alice@example.org", notify_mode="immediate")
    s = banded_site(c)
    t = t0()

    def see(spot: str, at: datetime) -> dict[str, Any]:
        frame = post_frame(c, s, at)
        obj = {"class": "excavator", "bbox": box(s.px[spot]), "track_id": "ex-1"}
        body = batch(s, [obj], at, frame_id=frame)
        r = c.post("/api/v1/detections", headers=ADMIN, json=body)
        assert r.status_code == 201, r.text
        return r.json()["detections"][0]  # type: ignore[no-any-return]

    near = see("near", t)
    assert near["relation"] == "near_boundary" and near["alarm_id"]
    time.sleep(1.5)
    assert inbox.mails == [] and _mail_rows(c) == []
    cross = see("cross", t + timedelta(seconds=20))
    assert cross["relation"] == "cross_border"
    (got,) = inbox.wait(1)
    (row,) = _mail_rows(c)
    assert (row.target, row.event_type) == (str(alice), "incident.escalated")
    assert "事件升级" in got.msg["Subject"] and "escalated" in got.msg["Subject"]
    _, html, images = _parts(got.msg)
    _check_images(html, images)


def test_implicit_tls_on_its_own_port(smtp: tuple[SmtpServer, Path]) -> None:
    """PITWATCH_SMTP_TLS: TLS from the first byte (port 465 style), the login inside it."""
    server, cert = smtp
    inbox = Inbox()
    ctl = Controller(
        inbox,
        hostname="127.0.0.1",
        port=free_port(),
        ssl_context=server.tls,
        authenticator=_auth,
        auth_required=True,
        auth_require_tls=False,  # aiosmtpd only counts STARTTLS as TLS; this is TLS throughout
    )
    ctl.start()
    try:
        cfg = mail_send.SmtpConfig(
            "127.0.0.1", ctl.port, LOGIN, PASSWORD, tls=True, timeout_s=5, ca_file=cert
        )
        with mail_send.connect(cfg) as conn:
            assert isinstance(conn.sock, ssl.SSLSocket) and conn.sock.version() in (
                "TLSv1.2",
                "TLSv1.3",
            )
            conn.sendmail("alerts@pitwatch.example", ["a@example.org"], b"Subject: hi\r\n\r\n.")
        (got,) = inbox.wait(1)
        assert got.login == LOGIN.encode() and got.msg["Subject"] == "hi"
    finally:
        ctl.stop()
